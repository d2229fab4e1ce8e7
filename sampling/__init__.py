"""Sampling of the parameter space, designs, campaigns of FE runs through an executor, the result store,
and Sobol and one-at-a-time sensitivity with their report."""
