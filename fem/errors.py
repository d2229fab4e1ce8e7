"""Domain failures of an FE run. A campaign catches ``FEError``, records the reason and goes on."""


class FEError(RuntimeError):
    """An FE run could not produce a result; the message says why."""


class MeshGenerationError(FEError):
    """gmsh failed, or produced a mesh unfit for the solve (inverted or missing regions)."""


class SolverError(FEError):
    """The linear factorisation failed or the contact iteration did not converge."""
