"""Small dense linear algebra of the IK and the compensation: fast solves, damped pseudo-inverse.

Shared by :mod:`~orion_daemon.motion.kinematics`, the controller's
feed-forward and the workspace margin, so the one fast path is written once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

# np.linalg.solve spends ~4 µs per call in argument checking; the gufunc under it
# takes ~1.4 µs for a 3×3 system. The IK solves three small systems per
# iteration, so the difference is a noticeable share of the control cycle. The
# gufunc is a numpy internal, hence the fallback. Both return NaN-free results
# for the positive-definite systems built here; NaN inputs are caught by the
# caller's finiteness check.
_solve_vec: Callable[[FloatArray, FloatArray], FloatArray]
_solve_mat: Callable[[FloatArray, FloatArray], FloatArray]
try:
    from numpy.linalg import _umath_linalg as _ul

    _solve_vec = _ul.solve1
    _solve_mat = _ul.solve
except (ImportError, AttributeError):  # pragma: no cover - depends on the numpy build
    _solve_vec = np.linalg.solve  # type: ignore[assignment]
    _solve_mat = np.linalg.solve  # type: ignore[assignment]

_EYE6 = np.eye(6)


def damped_pinv_apply(J: FloatArray, rhs: FloatArray, damping: float) -> FloatArray:
    """``Jᵀ (J Jᵀ + λ² I)⁻¹ rhs``: the damped least-squares map of task rates to joints.

    ``rhs`` is a 6-vector or a 6×k matrix (several right-hand sides at once).
    """
    JJt = J @ J.T + (damping * damping) * _EYE6
    if rhs.ndim == 1:
        return J.T @ _solve_vec(JJt, rhs)
    return J.T @ _solve_mat(JJt, rhs)


def box_qp(H: FloatArray, g: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray | None:
    """``argmin ½·xᵀHx − gᵀx`` subject to ``lo ≤ x ≤ hi``, for a small SPD ``H``.

    Primal active set: bounds are fixed where the free solution crosses them and
    released where the gradient points back inside; exact in at most a few
    rounds for the 6 variables of a joint step. ``lo ≤ 0 ≤ hi`` is assumed
    (the current joint angles lie inside their box). None: non-finite result.
    """
    n = int(g.shape[0])
    at_lo = np.zeros(n, dtype=bool)
    at_hi = np.zeros(n, dtype=bool)
    x = np.zeros(n)
    for _ in range(4 * n):
        fixed = at_lo | at_hi
        x = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
        free = ~fixed
        if not fixed.any():
            x = _solve_vec(H, g)
        elif free.any():
            rhs = g[free] - H[np.ix_(free, fixed)] @ x[fixed]
            x[free] = _solve_vec(H[np.ix_(free, free)], rhs)
        if not np.isfinite(x).all():
            return None
        below = free & (x < lo)
        above = free & (x > hi)
        if below.any() or above.any():
            at_lo |= below
            at_hi |= above
            continue
        # Multipliers of the fixed bounds: release the one holding x back most.
        grad = H @ x - g
        pull = np.where(at_lo, -grad, np.where(at_hi, grad, 0.0))
        k = int(np.argmax(pull))
        if pull[k] <= 1e-15:
            break
        at_lo[k] = at_hi[k] = False
    result: FloatArray = np.minimum(np.maximum(x, lo), hi)
    return result
