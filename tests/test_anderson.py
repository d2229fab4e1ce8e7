"""Anderson acceleration of a fixed-point iteration."""

import numpy as np
import pytest

from fem.anderson import Anderson


def _slow_linear_map(n=120, slow=(0.95, 0.9, 0.8, 0.7), seed=0):
    """x <- M x + b with a few slowly contracting modes and the rest fast: a kept tangent's iteration."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    rates = np.full(n, 0.05)
    rates[: len(slow)] = slow
    M = Q @ np.diag(rates) @ Q.T
    b = rng.standard_normal(n)
    return M, b, np.linalg.solve(np.eye(n) - M, b)


def _iterate(depth, M, b, iterations):
    mix, x = Anderson(depth), np.zeros(b.size)
    for _ in range(iterations):
        x = mix(x, M @ x + b)
    return x


def test_mixing_removes_the_slow_modes_in_about_as_many_iterations():
    M, b, fixed_point = _slow_linear_map()
    plain = _iterate(0, M, b, 10)
    mixed = _iterate(5, M, b, 10)
    assert np.abs(plain - fixed_point).max() > 0.1  # the 0.95 mode is far from done
    assert np.abs(mixed - fixed_point).max() < 1e-10


def test_depth_zero_is_the_plain_iteration_and_a_reset_forgets():
    M, b, _ = _slow_linear_map(n=20)
    mix, x = Anderson(0), np.ones(20)
    assert np.array_equal(mix(x, M @ x + b), M @ x + b)
    mix = Anderson(3)
    x1 = mix(x, M @ x + b)
    mix.reset()
    assert np.array_equal(mix(x1, M @ x1 + b), M @ x1 + b)  # the first call after a reset has no history


def test_bad_depth_is_named():
    with pytest.raises(ValueError, match="depth: got -1"):
        Anderson(-1)
