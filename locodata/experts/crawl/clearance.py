"""Leg and trunk clearance from the terrain, for choosing the crawl's footholds and body pose.

With knees bent backwards, a foot far ahead of its hip lays the calf almost flat (it drags
on the tread or catches the nosing), a foot far behind brings the knee forward onto the riser
ahead, and a body pitched too little or too low puts thighs or the trunk on the steps.
:func:`pose_gaps` scores candidate body poses by the smallest distance between the terrain
and the capsules of every thigh and calf (knee from planar IK in the leg's sagittal plane)
and points of the trunk box, using the privileged ground height widened by each capsule's
radius (so risers count), plus the reach violation of every hip-foot distance. It is
compiled (numba) because a plan evaluates hundreds of poses for several footholds.

Example:
    >>> import numpy as np
    >>> from locodata import robots
    >>> from locodata.sim.terrains import make_terrain
    >>> model = ClearanceModel(robots.get("go1"), make_terrain("flat"))
    >>> base = np.array([[0.0, 0.0, 0.30]] * 2); rot = np.eye(3)[None].repeat(2, 0)
    >>> under_hip, far_ahead = [0.15, 0.12, 0.02], [0.45, 0.12, 0.02]
    >>> gap, violation = model.evaluate(base[:1], rot[:1], np.array([under_hip]), np.array([0]))
    >>> gap2, violation2 = model.evaluate(base[:1], rot[:1], np.array([far_ahead]), np.array([0]))
    >>> bool(gap[0] > gap2[0]), float(violation[0]), bool(violation2[0] > 0)
    (True, 0.0, True)
"""

from __future__ import annotations

import math

import numpy as np

from locodata.format.models import RobotSpec
from locodata.sim.kernels import ground_height_at, njit
from locodata.sim.robot_model import trunk_height_of
from locodata.sim.terrains import Terrain

THIGH_SAMPLES = np.linspace(0.15, 1.0, 5)
CALF_SAMPLES = np.linspace(0.0, 0.75, 6)


@njit
def _ground_max(code, tp, hf, x, y, pad):
    g = ground_height_at(code, tp, hf, x, y)
    g = max(g, ground_height_at(code, tp, hf, x - pad, y))
    return max(g, ground_height_at(code, tp, hf, x + pad, y))


@njit
def _apply(base, rot, c, v):
    out = np.empty(3)
    for i in range(3):
        out[i] = base[c, i] + rot[c, i, 0] * v[0] + rot[c, i, 1] * v[1] + rot[c, i, 2] * v[2]
    return out


@njit
def pose_gaps(code, tp, hf, thigh_body, base, rot, feet, leg_of, heading, l1, l2, r_thigh,
              r_calf, reach_lo, reach_hi, trunk_points, thigh_s, calf_s, gap, violation):
    """Smallest leg/trunk clearance (``gap``) and summed reach violation per candidate pose.

    Args:
        code, tp, hf: terrain kernel arguments (:meth:`Terrain.kernel_args`).
        thigh_body: (4, 3) thigh joints in the trunk frame.
        base: (C, 3) trunk centres; rot: (C, 3, 3) world ← trunk rotations.
        feet: (n, 3) foot positions; leg_of: (n,) the leg of each.
        heading: trunk yaw (the legs' sagittal direction).
        l1, l2: thigh and calf length; r_thigh, r_calf: capsule radii.
        reach_lo: (n,) smallest hip-foot distance of each foot; reach_hi: the largest.
        trunk_points: (P, 3) trunk-frame points whose height above ground counts as gap.
        thigh_s, calf_s: sample fractions along thigh (hip→knee) and calf (knee→foot).
        gap, violation: (C,) outputs.
    """
    ch, sh = math.cos(heading), math.sin(heading)
    lo = 0.2 * (l1 + l2)
    hi = 0.999 * (l1 + l2)
    for c in range(base.shape[0]):
        best = 1e9
        viol = 0.0
        for k in range(feet.shape[0]):
            leg = leg_of[k]
            hip = _apply(base, rot, c, thigh_body[leg])
            rx = feet[k, 0] - hip[0]
            ry = feet[k, 1] - hip[1]
            rz = feet[k, 2] - hip[2]
            full = math.sqrt(rx * rx + ry * ry + rz * rz)
            viol += max(full - reach_hi, 0.0) + max(reach_lo[k] - full, 0.0)
            along = rx * ch + ry * sh
            lat_x = rx - along * ch
            lat_y = ry - along * sh
            dist = math.sqrt(along * along + rz * rz)
            d = min(max(dist, lo), hi)
            ua = along / max(dist, 1e-9)
            uz = rz / max(dist, 1e-9)
            a = (d * d + l1 * l1 - l2 * l2) / (2.0 * d)
            kk = math.sqrt(max(l1 * l1 - a * a, 0.0))
            ka = a * ua + kk * uz
            kz = a * uz - kk * ua
            frac = min(max(a / d, 0.0), 1.0)
            knee_x = hip[0] + ka * ch + frac * lat_x
            knee_y = hip[1] + ka * sh + frac * lat_y
            knee_z = hip[2] + kz
            for s in thigh_s:
                px = hip[0] + s * (knee_x - hip[0])
                py = hip[1] + s * (knee_y - hip[1])
                pz = hip[2] + s * (knee_z - hip[2])
                best = min(best, pz - r_thigh - _ground_max(code, tp, hf, px, py, r_thigh))
            for s in calf_s:
                px = knee_x + s * (feet[k, 0] - knee_x)
                py = knee_y + s * (feet[k, 1] - knee_y)
                pz = knee_z + s * (feet[k, 2] - knee_z)
                best = min(best, pz - r_calf - _ground_max(code, tp, hf, px, py, r_calf))
        for p in range(trunk_points.shape[0]):
            w = _apply(base, rot, c, trunk_points[p])
            best = min(best, w[2] - _ground_max(code, tp, hf, w[0], w[1], 0.01))
        gap[c] = best
        violation[c] = viol


class ClearanceModel:
    """The clearance geometry of one robot on one terrain (see :func:`pose_gaps`).

    Args:
        robot: the robot (capsule radii follow :mod:`locodata.sim.robot_model`).
        terrain: the terrain.
        trunk_margin: clearance the trunk points keep (subtracted from their heights).
        reach: hip-foot distance bounds as fractions of leg length.
    """

    def __init__(self, robot: RobotSpec, terrain: Terrain, trunk_margin: float = 0.03,
                 reach: tuple[float, float] = (0.45, 0.90)) -> None:
        self.terrain = terrain
        leg = float(robot.leg_length)
        self.l1 = float(robot.thigh_length)
        self.l2 = float(robot.calf_length)
        self.r_thigh = 0.05 * leg
        self.r_calf = min(0.04 * leg, 0.85 * float(robot.foot_radius))
        self.reach = (reach[0] * leg, reach[1] * leg)
        half = np.array([robot.base_length / 2, robot.base_width / 2, trunk_height_of(robot) / 2])
        pts = [[x, y, -half[2] - trunk_margin] for x in np.linspace(-half[0], half[0], 5)
               for y in (-half[1], half[1])]
        pts += [[half[0], y, z - trunk_margin] for y in (-half[1], half[1]) for z in (-half[2],
                                                                                     0.0)]
        self.trunk_points = np.array(pts)
        hip = np.asarray(robot.hip_offsets, dtype=np.float64)
        lateral = np.array([1.0, -1.0, 1.0, -1.0]) * float(robot.abduction_offset)
        self.thigh_body = hip + np.stack([np.zeros(4), lateral, np.zeros(4)], 1)

    def evaluate(self, base: np.ndarray, rot: np.ndarray, feet: np.ndarray, legs: np.ndarray,
                 heading: float = 0.0, reach_lo: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(gap, reach violation) per candidate pose for feet (n, 3) of legs (n,).

        ``reach_lo`` (n,) overrides the smallest hip-foot distance per foot (swing points may
        fold the leg more than stance feet).
        """
        n = base.shape[0]
        if reach_lo is None:
            reach_lo = np.full(len(feet), self.reach[0])
        gap, violation = np.empty(n), np.empty(n)
        pose_gaps(*self.terrain.kernel_args(), self.thigh_body, np.ascontiguousarray(base),
                  np.ascontiguousarray(rot), np.ascontiguousarray(feet, dtype=np.float64),
                  np.asarray(legs, dtype=np.int64), float(heading), self.l1, self.l2,
                  self.r_thigh, self.r_calf, np.asarray(reach_lo, dtype=np.float64),
                  self.reach[1], self.trunk_points,
                  THIGH_SAMPLES, CALF_SAMPLES, gap, violation)
        return gap, violation


def yaw_pitch_matrices(yaw: float, pitch_up: np.ndarray) -> np.ndarray:
    """(n, 3, 3) world ← body rotations for one heading and n nose-up pitches."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = np.cos(pitch_up), np.sin(pitch_up)
    rot = np.zeros((pitch_up.size, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 0, 2] = cy * cp, -sy, -cy * sp
    rot[:, 1, 0], rot[:, 1, 1], rot[:, 1, 2] = sy * cp, cy, -sy * sp
    rot[:, 2, 0], rot[:, 2, 2] = sp, cp
    return rot
