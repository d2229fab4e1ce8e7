"""Target-motion planner: a placeholder for a later stage, not yet implemented; it holds only the `targetmotion` command-line dispatcher (planner.cli)."""
