"""Sampling of the parameter space and campaigns of FE runs: a placeholder for a later stage, not yet implemented."""
