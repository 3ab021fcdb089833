"""Stance foot forces for the crawl: gravity plus damping, least squares, friction-limited.

This is the numpy reference of :func:`locodata.experts.crawl.kernels.stance_forces`,
which the expert runs every control step (tests check both agree).

The crawl's stance is kinematic (stance feet are world anchors reached by IK from the body
reference); on top of it each stance leg gets the torque ``-Jᵀf`` of a foot force ``f``
that, summed over the stance feet, holds the weight and damps the trunk:

- total force ``m·g·ẑ − c_v·m·(v − v_ref)``;
- moment about the CoM ``−c_w·I·ω`` on roll and pitch (yaw left free);
- least squares with a small ridge, then each force clipped to the friction cone
  ``|f_xy| ≤ μ·f_z`` with ``f_z ≥ 0``.

Example:
    >>> import numpy as np
    >>> feet = np.array([[0.2, 0.1, 0], [0.2, -0.1, 0], [-0.2, 0.1, 0], [-0.2, -0.1, 0.0]])
    >>> f = stance_forces(feet, np.ones(4, bool), np.zeros(3), 10.0, np.zeros(3),
    ...                   np.zeros(3), np.zeros(3), np.ones(3))
    >>> round(float(f[:, 2].sum()), 2)
    98.1
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81
#: friction coefficient of the stance forces' cone clip (the crawl's feed-forward)
STANCE_FRICTION = 0.5


def _skew(r: np.ndarray) -> np.ndarray:
    """(n, 3, 3) matrices with skew(r) @ f = r × f."""
    n = r.shape[0]
    out = np.zeros((n, 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -r[:, 2], r[:, 1]
    out[:, 1, 0], out[:, 1, 2] = r[:, 2], -r[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -r[:, 1], r[:, 0]
    return out


def stance_forces(feet: np.ndarray, stance: np.ndarray, com: np.ndarray, mass: float,
                  v: np.ndarray, v_ref: np.ndarray, omega: np.ndarray, inertia: np.ndarray,
                  *, c_v: float = 4.0, c_w: float = 4.0, mu: float = STANCE_FRICTION,
                  ridge: float = 1e-4) -> np.ndarray:
    """World-frame ground reaction forces (4, 3) on the stance feet (zero on the others).

    Args:
        feet: (4, 3) foot positions (world).
        stance: (4,) which feet carry load.
        com: (3,) centre of mass (world).
        mass: total mass (kg).
        v, v_ref: (3,) measured and reference CoM velocity (world).
        omega: (3,) trunk angular velocity (world).
        inertia: (3,) trunk principal inertia (roll, pitch, yaw).
        c_v, c_w: linear and angular damping rates (1/s).
        mu: friction coefficient used for the cone clip.
        ridge: Tikhonov weight (keeps the solve well posed with 1-2 feet).
    """
    out = np.zeros((4, 3))
    idx = np.flatnonzero(stance)
    n = idx.size
    if n == 0:
        return out
    total = np.array([0.0, 0.0, mass * GRAVITY]) - c_v * mass * (v - v_ref)
    moment = -c_w * inertia[:2] * omega[:2]
    r = feet[idx] - com
    a = np.zeros((5, 3 * n))
    a[:3] = np.tile(np.eye(3), n)
    a[3:] = np.concatenate(list(_skew(r)[:, :2, :]), axis=1)
    b = np.concatenate([total, moment])
    f = np.linalg.solve(a.T @ a + ridge * np.eye(3 * n), a.T @ b).reshape(n, 3)
    f[:, 2] = np.maximum(f[:, 2], 0.0)
    horiz = np.hypot(f[:, 0], f[:, 1])
    limit = mu * f[:, 2]
    shrink = np.where(horiz > limit, limit / np.maximum(horiz, 1e-9), 1.0)
    f[:, :2] *= shrink[:, None]
    out[idx] = f
    return out
