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


def test_a_new_step_keeps_the_differences_and_starts_extrapolated():
    """Two fixed points of one Jacobian (x <- M x + b, then + b2): the differences gathered on the first carry
    over to the second, whose iterates are then far closer than those of a mixing started afresh."""
    M, b, _ = _slow_linear_map()
    b2 = b + 0.3 * np.random.default_rng(1).standard_normal(b.size)
    second = np.linalg.solve(np.eye(b.size) - M, b2)
    errors = {}
    for carried in (False, True):
        mix, x = Anderson(5), np.zeros(b.size)
        for _ in range(6):  # the first fixed point, to rounding
            x = mix(x, M @ x + b)
        if carried:
            mix.new_step()
        else:
            mix.reset()
        errors[carried] = []
        for _ in range(5):
            x = mix(x, M @ x + b2)
            errors[carried].append(np.abs(x - second).max())
    assert errors[False][0] > 0.5  # a fresh start is the plain iteration: the 0.95 mode barely moves
    assert all(c < 0.1 * f for c, f in zip(errors[True], errors[False]))
