"""The small dense solvers of motion/linalg.py against slow, obvious references."""

from __future__ import annotations

import numpy as np
import pytest

from orion_daemon.motion.linalg import box_qp


def _objective(H: np.ndarray, g: np.ndarray, x: np.ndarray) -> float:
    return float(0.5 * x @ H @ x - g @ x)


def _projected_gradient(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The same box QP by many projected-gradient steps (slow, converges for SPD H)."""
    step = 1.0 / float(np.linalg.eigvalsh(H).max())
    x = np.zeros_like(g)
    for _ in range(20000):
        x = np.clip(x - step * (H @ x - g), lo, hi)
    return x


@pytest.mark.parametrize("seed", range(12))
def test_box_qp_matches_projected_gradient(seed: int) -> None:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(6, 6))
    H = A.T @ A + 1e-3 * np.eye(6)
    g = rng.normal(size=6) * 10.0  # far outside the box: several bounds active
    lo = -rng.uniform(0.01, 1.0, 6)
    hi = rng.uniform(0.01, 1.0, 6)
    x = box_qp(H, g, lo, hi)
    assert x is not None
    assert np.all(x >= lo)
    assert np.all(x <= hi)
    ref = _projected_gradient(H, g, lo, hi)
    assert _objective(H, g, x) <= _objective(H, g, ref) + 1e-9
    np.testing.assert_allclose(x, ref, atol=1e-5)


def test_box_qp_inside_the_box_is_the_plain_solution() -> None:
    H = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    g = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    x = box_qp(H, g, -np.ones(6), np.ones(6))
    assert x is not None
    np.testing.assert_allclose(x, np.linalg.solve(H, g))


def test_box_qp_non_finite_is_none() -> None:
    assert box_qp(np.eye(6), np.full(6, np.nan), -np.ones(6), np.ones(6)) is None
