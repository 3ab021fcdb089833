"""Compiled leg inverse kinematics shared by the trot and crawl kernels (same convention and
clamps as :meth:`locodata.experts.kinematics.LegKinematics.inverse`)."""

from __future__ import annotations

import math

from locodata.sim.kernels import njit


@njit
def foot_to_joints(px: float, py: float, pz: float, lateral: float, l1: float, l2: float,
                   reach_min: float, reach_max: float) -> tuple[float, float, float]:
    """(abduction, hip, knee) placing the foot at ``(px, py, pz)`` from the hip (trunk frame),
    the hip-foot distance clamped to ``[reach_min, reach_max]``."""
    r2 = py * py + pz * pz
    zp = -math.sqrt(max(r2 - lateral * lateral, reach_min * reach_min))
    q0 = math.atan2(pz, py) - math.atan2(zp, lateral)
    q0 = (q0 + math.pi) % (2.0 * math.pi) - math.pi
    dist = math.sqrt(px * px + zp * zp)
    scale = min(max(dist, reach_min), reach_max) / max(dist, 1e-9)
    x = px * scale
    zp = zp * scale
    cos_knee = (x * x + zp * zp - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    q2 = -math.acos(min(max(cos_knee, -1.0), 1.0))
    a = l1 + l2 * math.cos(q2)
    b = l2 * math.sin(q2)
    return q0, math.atan2(-x, -zp) - math.atan2(b, a), q2
