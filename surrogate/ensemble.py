"""The trained ensemble's weights and its forward pass in NumPy: prediction needs no PyTorch.

PyTorch trains the ensemble (``surrogate.network``); what a prediction needs is a few batched matrix
products, so the saved weights are read into float32 arrays and evaluated here, which keeps PyTorch's
import (seconds) out of every ``targetmotion plan`` and HTTP worker. The weights file is an ``.npz`` read
with ``allow_pickle=False``: nothing in a model directory can run code.

Layer ``k`` of ``depth`` hidden layers maps (E, B, n_in) to (E, B, n_out) as ``silu(h @ W_k + b_k)`` with
``W_k`` of shape (E, n_in, n_out) and ``b_k`` of shape (E, 1, n_out); the output layer has no activation.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

CONFIG_KEYS = ("n_in", "n_out", "members", "width", "depth")


class WeightsError(ValueError):
    """A weights file that is missing arrays, has the wrong shapes, or holds non-finite numbers."""


def _elements(config: Mapping[str, Any]) -> int:
    """Weights and biases of a network of ``config`` (0 if the configuration is incomplete)."""
    try:
        c = {k: int(config[k]) for k in CONFIG_KEYS}
    except (KeyError, TypeError, ValueError):
        return 0
    dims = [c["n_in"]] + [c["width"]] * c["depth"] + [c["n_out"]]
    return c["members"] * sum((a + 1) * z for a, z in zip(dims[:-1], dims[1:]))


def layer_names(depth: int) -> list[str]:
    """State-dict prefixes in order: ``hidden.0`` ... ``hidden.{depth-1}``, ``out``."""
    return [f"hidden.{k}" for k in range(depth)] + ["out"]


@dataclass(frozen=True)
class EnsembleWeights:
    """The weights of ``members`` MLPs, stacked per layer, with the network's configuration."""

    config: Mapping[str, int]
    layers: tuple[tuple[np.ndarray, np.ndarray], ...]

    def __post_init__(self) -> None:
        missing = [k for k in CONFIG_KEYS if k not in self.config]
        if missing:
            raise WeightsError(f"network configuration: {missing[0]} is missing; expected {', '.join(CONFIG_KEYS)}")
        c = {k: int(self.config[k]) for k in CONFIG_KEYS}
        if c["members"] < 2 or c["depth"] < 1 or min(c["n_in"], c["n_out"], c["width"]) < 1:
            raise WeightsError(f"network configuration {c}: needs members >= 2, depth >= 1 and positive sizes")
        dims = [c["n_in"]] + [c["width"]] * c["depth"] + [c["n_out"]]
        if len(self.layers) != c["depth"] + 1:
            raise WeightsError(f"weights: {len(self.layers)} layers for depth {c['depth']}; expected {c['depth'] + 1}")
        layers = []
        for name, (w, b), a, z in zip(layer_names(c["depth"]), self.layers, dims[:-1], dims[1:]):
            w, b = np.ascontiguousarray(w, dtype=np.float32), np.ascontiguousarray(b, dtype=np.float32)
            if w.shape != (c["members"], a, z) or b.shape != (c["members"], 1, z):
                raise WeightsError(f"weights {name}: shapes {w.shape} and {b.shape}; expected "
                                   f"{(c['members'], a, z)} and {(c['members'], 1, z)}")
            if not (np.isfinite(w).all() and np.isfinite(b).all()):
                raise WeightsError(f"weights {name}: non-finite values")
            layers.append((w, b))
        object.__setattr__(self, "config", c)
        object.__setattr__(self, "layers", tuple(layers))

    @property
    def members(self) -> int:
        return self.config["members"]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """(B, n_in) standardised inputs -> (E, B, n_out) standardised outputs, in float32 as trained.

        A row's last digits can depend on the batch it came in (the BLAS kernel's blocking differs with the
        batch's size): results agree across batches to float32 rounding, about 1e-6 relative."""
        h = np.asarray(x, dtype=np.float32)[None]
        for w, b in self.layers[:-1]:
            h = np.matmul(h, w)
            h += b
            e = np.exp(-h)
            e += 1.0
            h /= e  # SiLU: h * sigmoid(h)
        w, b = self.layers[-1]
        out = np.matmul(h, w)
        out += b
        return out

    # --- state dicts (the PyTorch side) and files ------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """The arrays under PyTorch's state-dict names (``hidden.0.weight``, ..., ``out.bias``)."""
        out = {}
        for name, (w, b) in zip(layer_names(self.config["depth"]), self.layers):
            out[f"{name}.weight"], out[f"{name}.bias"] = w, b
        return out

    @classmethod
    def from_state(cls, config: Mapping[str, Any], state: Mapping[str, Any]) -> EnsembleWeights:
        depth = int(config.get("depth", 0))
        names = layer_names(depth)
        expected = {f"{n}.{k}" for n in names for k in ("weight", "bias")}
        missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
        if missing or extra:
            raise WeightsError(f"weights: {'missing ' + missing[0] if missing else 'unexpected ' + extra[0]}; "
                               f"expected the arrays {', '.join(sorted(expected))}")
        return cls(config, tuple((np.asarray(state[f"{n}.weight"]), np.asarray(state[f"{n}.bias"])) for n in names))

    def save(self, path: str | Path) -> None:
        """Write the arrays to ``path`` (an open ``.npz`` target; the caller makes it atomic)."""
        np.savez(path, **self.state())

    @classmethod
    def load(cls, path: str | Path, config: Mapping[str, Any]) -> EnsembleWeights:
        """Read an ``.npz`` written by ``save`` (no pickles), checking names, shapes and finiteness."""
        from fem.io import load_arrays

        limit = 4 * _elements(config) + 4096 * (2 * int(config.get("depth", 0)) + 2)
        try:
            with zipfile.ZipFile(path) as zf:
                size = sum(info.file_size for info in zf.infolist())
        except (zipfile.BadZipFile, OSError) as exc:
            raise WeightsError(f"{path}: not a weights archive ({type(exc).__name__}: {exc})") from None
        if size > limit:  # refuse before reading
            raise WeightsError(f"{path}: holds {size} bytes of arrays; a network of this configuration needs at most {limit}")
        try:  # each member's header checked before its array is allocated: a forged header could claim any shape
            state = load_arrays(path, max_bytes=limit)
        except ValueError as exc:
            raise WeightsError(str(exc)) from None
        return cls.from_state(config, state)
