"""The hereditary integral of a linear body whose gel relaxes by a Prony series.

The body is linear, so the integral can be carried on nodal force vectors instead of quadrature-point
stresses: with ``K_g0`` the gel's stiffness at the instantaneous modulus, each branch's internal force obeys
(Taylor, Pister & Goudreau 1970; Simo & Hughes 1998, section 10.3)

    H_i^{n+1} = a_i H_i^n + b_i K_g0 (u^{n+1} - u^n),  a_i = exp(-dt/tau_i),  b_i = g_i (1 - a_i) / (dt/tau_i),

exact for a displacement linear in time within a step. Equilibrium at step ``n+1`` is then
``(K + sum_i b_i K_g0) u^{n+1} = f_contact - sum_i (a_i H_i^n - b_i K_g0 u^n)``: one constant matrix for a
constant time step (one factorisation, one condensation), and a history load that enters the contact solve
as a displacement offset (``fem.condensed``).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp


class PronyIntegrator:
    """The recursive hereditary integral of a linear body whose ``K_relaxed`` part relaxes (see module)."""

    def __init__(self, K_relaxed: sp.spmatrix, prony: tuple[tuple[float, float], ...], dt: float) -> None:
        if dt <= 0 or not math.isfinite(dt):
            raise ValueError(f"time step: got {dt!r}; expected a positive number of seconds")
        g = np.array([gi for gi, _ in prony])
        tau = np.array([ti for _, ti in prony])
        g_inf = 1.0 - g.sum()
        self.g_inf = float(g_inf)
        self.K0 = sp.csr_matrix(K_relaxed) / g_inf
        x = dt / tau
        self.a = np.exp(-x)
        self.b = g * -np.expm1(-x) / x
        self.c = float(self.b.sum())
        n = K_relaxed.shape[0]
        self.H = np.zeros((g.size, n))
        self.u = np.zeros(n)

    @property
    def extra_stiffness(self) -> sp.csr_matrix:
        """Added to the elastic stiffness for the step's effective matrix."""
        return self.c * self.K0

    def history_force(self) -> np.ndarray:
        """The known internal force of the coming step (move it to the right-hand side with a minus)."""
        return self.a @ self.H - self.c * (self.K0 @ self.u)

    def advance(self, u_new: np.ndarray) -> None:
        du = self.K0 @ (u_new - self.u)
        self.H = self.a[:, None] * self.H + self.b[:, None] * du[None, :]
        self.u = np.array(u_new, dtype=float)

    def relaxing_force(self) -> np.ndarray:
        """Internal force of the relaxing part at the last ``advance``: ``g_inf K0 u + sum_i H_i``."""
        return self.g_inf * (self.K0 @ self.u) + self.H.sum(axis=0)
