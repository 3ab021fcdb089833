"""Vectorised leg kinematics of the generated quadruped (all four legs at once).

Shapes: joint angles ``(4, 3)`` (abduction, hip, knee per leg, legs FL, FR, RL, RR), foot
positions ``(4, 3)`` in the trunk frame. The geometry is the RobotSpec's (hip offsets,
abduction offset, thigh and calf lengths); see :mod:`locodata.sim.robot_model` for the convention.

Example:
    >>> import numpy as np
    >>> from locodata import robots
    >>> legs = LegKinematics(robots.get("go1"))
    >>> q = np.asarray(robots.get("go1").default_joint_pos).reshape(4, 3)
    >>> bool(np.allclose(legs.inverse(legs.forward(q)), q, atol=1e-9))
    True
"""

from __future__ import annotations

import numpy as np

from locodata.format.models import RobotSpec

SIDES = np.array([1.0, -1.0, 1.0, -1.0])


class LegKinematics:
    """Forward/inverse kinematics and foot Jacobians for the four legs of a RobotSpec."""

    def __init__(self, robot: RobotSpec) -> None:
        self.hip = np.asarray(robot.hip_offsets, dtype=np.float64)
        self.l1 = float(robot.thigh_length)
        self.l2 = float(robot.calf_length)
        self.lateral = SIDES * float(robot.abduction_offset)
        self.reach_max = 0.98 * (self.l1 + self.l2)
        self.reach_min = 0.25 * (self.l1 + self.l2)
        #: Foot position under each thigh in the trunk frame (x, y of hip + lateral offset).
        self.nominal_xy = self.hip[:, :2] + np.stack([np.zeros(4), self.lateral], 1)

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Foot positions (4, 3) in the trunk frame for joint angles (4, 3)."""
        q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
        q12 = q1 + q2
        x = -self.l1 * np.sin(q1) - self.l2 * np.sin(q12)
        z = -self.l1 * np.cos(q1) - self.l2 * np.cos(q12)
        c0, s0 = np.cos(q0), np.sin(q0)
        y = self.lateral
        return self.hip + np.stack([x, y * c0 - z * s0, y * s0 + z * c0], 1)

    def inverse(self, feet: np.ndarray) -> np.ndarray:
        """Joint angles (4, 3) that put the feet at ``feet`` (trunk frame), clamped to reach."""
        p = feet - self.hip
        py, pz = p[:, 1], p[:, 2]
        d = self.lateral
        r2 = py * py + pz * pz
        zp = -np.sqrt(np.maximum(r2 - d * d, self.reach_min**2))
        q0 = np.arctan2(pz, py) - np.arctan2(zp, d)
        q0 = (q0 + np.pi) % (2 * np.pi) - np.pi
        x = p[:, 0]
        dist = np.sqrt(x * x + zp * zp)
        scale = np.clip(dist, self.reach_min, self.reach_max) / np.maximum(dist, 1e-9)
        x, zp = x * scale, zp * scale
        cos_knee = (x * x + zp * zp - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2)
        q2 = -np.arccos(np.clip(cos_knee, -1.0, 1.0))
        a = self.l1 + self.l2 * np.cos(q2)
        b = self.l2 * np.sin(q2)
        q1 = np.arctan2(-x, -zp) - np.arctan2(b, a)
        return np.stack([q0, q1, q2], 1)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Foot Jacobians (4, 3, 3): d foot (trunk frame) / d (q0, q1, q2)."""
        q0, q1, q2 = q[:, 0], q[:, 1], q[:, 2]
        q12 = q1 + q2
        s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q12), np.cos(q12)
        x = -self.l1 * s1 - self.l2 * s12
        z = -self.l1 * c1 - self.l2 * c12
        c0, s0 = np.cos(q0), np.sin(q0)
        y = self.lateral
        jac = np.empty((4, 3, 3))
        jac[:, 0, 0] = 0.0
        jac[:, 1, 0] = -y * s0 - z * c0
        jac[:, 2, 0] = y * c0 - z * s0
        jac[:, 0, 1] = z
        jac[:, 1, 1] = x * s0
        jac[:, 2, 1] = -x * c0
        jac[:, 0, 2] = -self.l2 * c12
        jac[:, 1, 2] = -self.l2 * s12 * s0
        jac[:, 2, 2] = self.l2 * s12 * c0
        return jac
