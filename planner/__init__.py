"""The planner: target motion in milliseconds and insertion offsets (``from planner import plan``).

The names are imported on first use, so that ``targetmotion`` starts without loading PyTorch.
"""

from typing import Any

__all__ = ["Plan", "Planner", "PhantomEstimate", "plan"]


def __getattr__(name: str) -> Any:
    if name in ("Plan", "Planner", "plan"):
        from planner import plan as module

        return getattr(module, name)
    if name == "PhantomEstimate":
        from planner.estimate import PhantomEstimate

        return PhantomEstimate
    raise AttributeError(f"module 'planner' has no attribute {name!r}")
