"""Neural surrogate of the FE model: a placeholder for a later stage, not yet implemented."""
