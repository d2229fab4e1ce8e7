"""Forward FE models of skin-surface indentation of soft-tissue phantoms.

>>> from fem import PhantomParams, ModelConfig, simulate
>>> PhantomParams(geometry="hemisphere").target_depth_mm
25.0
"""

from fem.errors import FEError, MeshGenerationError, SolverError
from fem.params import EffectSpec, ModelConfig, PhantomParams
from fem.result import MODEL_VERSION, FEResult, StepResult


def simulate(params: PhantomParams, config: ModelConfig | None = None) -> FEResult:
    """One FE run (see ``fem.model.simulate``)."""
    from fem.model import simulate as _simulate

    return _simulate(params, config)


__all__ = [
    "EffectSpec",
    "FEError",
    "FEResult",
    "MODEL_VERSION",
    "MeshGenerationError",
    "ModelConfig",
    "PhantomParams",
    "SolverError",
    "StepResult",
    "simulate",
]
