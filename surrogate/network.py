"""A deep ensemble of MLPs with its members' weights stacked, so the whole ensemble is a few batched matmuls.

Deep ensembles (Lakshminarayanan, Pritzel & Blundell 2017, arXiv:1612.01474): members differ by their random
initialisation and the order they see the data in; their spread is the epistemic part of the uncertainty,
calibrated afterwards by split-conformal prediction (``surrogate.train.calibrate``). Prediction runs in NumPy
(``surrogate.ensemble``) from the weights ``to_weights`` takes out of the trained network.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from surrogate.ensemble import EnsembleWeights


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers applied at once: (E, B, n_in) -> (E, B, n_out)."""

    def __init__(self, members: int, n_in: int, n_out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)
        self.weight = nn.Parameter(torch.empty(members, n_in, n_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, n_out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleMLP(nn.Module):
    """``members`` MLPs of ``depth`` hidden layers of ``width`` SiLU units."""

    def __init__(self, n_in: int, n_out: int, members: int = 5, width: int = 128, depth: int = 3) -> None:
        super().__init__()
        if members < 2:
            raise ValueError(f"members: got {members}; an ensemble needs at least 2")
        dims = [n_in] + [width] * depth
        self.hidden = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(members, width, n_out)
        self.members = members
        self.config = {"n_in": n_in, "n_out": n_out, "members": members, "width": width, "depth": depth}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, n_in) or (E, B, n_in) -> (E, B, n_out)."""
        h = x.expand(self.members, *x.shape) if x.dim() == 2 else x
        for layer in self.hidden:
            h = nn.functional.silu(layer(h))
        return self.out(h)


def to_weights(net: EnsembleMLP) -> EnsembleWeights:
    """The trained network's weights as NumPy arrays (what a saved model holds and predicts with)."""
    state = {k: v.detach().cpu().numpy().astype("float32") for k, v in net.state_dict().items()}
    return EnsembleWeights.from_state(net.config, state)


def from_weights(weights: EnsembleWeights) -> EnsembleMLP:
    """A PyTorch network holding ``weights`` (to train further, or to check the NumPy forward pass)."""
    net = EnsembleMLP(**weights.config)
    net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in weights.state().items()})
    return net.eval()


def torch_evaluated(model: Any) -> Any:
    """A copy of a ``Surrogate`` whose ensemble runs in PyTorch instead of NumPy, every other step the same
    (the benchmark and the tests check the NumPy forward pass against it)."""
    from surrogate.model import Surrogate

    net = from_weights(model.weights)
    x_mean = torch.tensor(model.meta["x_mean"], dtype=torch.float32)
    x_std = torch.tensor(model.meta["x_std"], dtype=torch.float32)

    class TorchSurrogate(Surrogate):
        def members(self, X: np.ndarray, chunk: int = 2048) -> np.ndarray:
            with torch.inference_mode():
                x = (torch.as_tensor(X, dtype=torch.float32) - x_mean) / x_std
                z = torch.cat([net(x[i : i + chunk]) for i in range(0, max(x.shape[0], 1), chunk)], dim=1).numpy()
            return z * self._y_std + self._y_mean

    return TorchSurrogate(model.weights, model.meta)
