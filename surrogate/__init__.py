"""The neural surrogate of the FE model: datasets from campaigns, a deep ensemble with split-conformal
intervals, evaluation, and MLflow tracking and registry."""
