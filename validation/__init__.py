"""Model-vs-measurement comparison and diagnosis of missing effects: a placeholder for a later stage, not yet implemented."""
