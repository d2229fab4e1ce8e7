"""Model against measurements: the measurement-file schema and I/O (:mod:`validation.measurements`).

Comparison and the diagnosis of missing effects are a later stage, not yet implemented.
"""
