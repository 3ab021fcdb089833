"""Compiled rule pose of a crawl step: CoM, height and pitch for given footholds (numba).

The loop of :meth:`~locodata.experts.crawl.plan.CrawlPlanner._rule_pose` (CoM backed off
along the heading until every hip-foot distance can be kept in reach at some height) with the
terrain pitch and nominal height of ``_nominal_pose``; the planner calls it once per candidate
foothold, so it runs a few hundred times per leg step in the predictive crawl's rollouts.
"""

from __future__ import annotations

import math

import numpy as np

from locodata.experts.crawl.clearance import pose_gaps
from locodata.experts.crawl.geometry import project_into_triangle_into
from locodata.experts.crawl.kernels import yaw_pitch
from locodata.sim.kernels import ground_height_at, njit

PITCH_WINDOW_SAMPLES = 7


@njit
def window_mean(code, tparams, hf, x, y, half, samples):
    """Mean ground height over ``samples`` evenly spaced points of ``[x − half, x + half]``."""
    acc = 0.0
    step = 2.0 * half / (samples - 1)
    for i in range(samples):
        offset = half if i == samples - 1 else -half + i * step
        acc += ground_height_at(code, tparams, hf, x + offset, y)
    return acc / samples


@njit
def terrain_pitch(code, tparams, hf, hip, base_x, base_y, heading, window, fraction):
    """Nose-up slope between ground windows under the front and rear hips (0 on flat)."""
    if code == 0:
        return 0.0
    c, s = math.cos(heading), math.sin(heading)
    front = 0.5 * (hip[0, 0] + hip[1, 0])
    rear = 0.5 * (hip[2, 0] + hip[3, 0])
    g_front = window_mean(code, tparams, hf, base_x + c * front, base_y + s * front,
                          0.5 * window, PITCH_WINDOW_SAMPLES)
    g_rear = window_mean(code, tparams, hf, base_x + c * rear, base_y + s * rear,
                         0.5 * window, PITCH_WINDOW_SAMPLES)
    return fraction * math.atan2(g_front - g_rear, front - rear)


@njit
def nominal_pose(code, tparams, hf, hip, base_x, base_y, after, heading, window, fraction,
                 from_feet, height):
    """(pitch, height) of the trunk over the feet ``after`` (4, 3): the terrain slope (blended
    with the feet's front-rear slope by ``from_feet``) and ``height`` above the feet's mean
    height carried along that slope to the trunk's position."""
    pitch = terrain_pitch(code, tparams, hf, hip, base_x, base_y, heading, window, fraction)
    if from_feet > 0.0:
        rise = 0.5 * (after[0, 2] + after[1, 2]) - 0.5 * (after[2, 2] + after[3, 2])
        spacing = 0.5 * (hip[0, 0] + hip[1, 0]) - 0.5 * (hip[2, 0] + hip[3, 0])
        pitch = (1.0 - from_feet) * pitch + from_feet * math.atan2(rise, spacing)
    mx = 0.25 * (after[0, 0] + after[1, 0] + after[2, 0] + after[3, 0])
    my = 0.25 * (after[0, 1] + after[1, 1] + after[2, 1] + after[3, 1])
    mz = 0.25 * (after[0, 2] + after[1, 2] + after[2, 2] + after[3, 2])
    behind = (base_x - mx) * math.cos(heading) + (base_y - my) * math.sin(heading)
    return pitch, mz + height + math.tan(pitch) * behind


@njit
def reach_interval(thigh_body, base_x, base_y, z, pitch, heading, feet, legs, lo, hi):
    """Range (dz_min, dz_max) of vertical shifts keeping every hip-foot distance in [lo, hi]
    (empty when dz_min > dz_max)."""
    cy, sy = math.cos(heading), math.sin(heading)
    cp, sp = math.cos(pitch), math.sin(pitch)
    bottom, top = -math.inf, math.inf
    for k in range(feet.shape[0]):
        bx, by, bz = thigh_body[legs[k], 0], thigh_body[legs[k], 1], thigh_body[legs[k], 2]
        hx = base_x + cy * cp * bx - sy * by - cy * sp * bz
        hy = base_y + sy * cp * bx + cy * by - sy * sp * bz
        hz = z + sp * bx + cp * bz
        dx, dy, dz = hx - feet[k, 0], hy - feet[k, 1], hz - feet[k, 2]
        horiz2 = dx * dx + dy * dy
        top = min(top, math.sqrt(max(hi * hi - horiz2, 0.0)) - dz)
        bottom = max(bottom, math.sqrt(max(lo * lo - horiz2, 0.0)) - dz)
    return bottom, top


@njit
def rule_pose(code, tparams, hf, hip, thigh_body, centre, support, inset, com_offset, after,
              current, leg, heading, pitch_tries, reach_backoff, window, fraction, from_feet,
              height, reach_lo, reach_hi, out):
    """The rule pose; writes ``out`` = (CoM x, CoM y, height, pitch, back-off).

    The footholds' centre ``centre`` is projected into the inset support triangle, moved back
    along the heading in 2 cm steps (up to ``reach_backoff``) until every foot of ``after``
    and the lift-off point ``current`` of ``leg`` can be within reach at some height; each
    back-off tries the pitch offsets ``pitch_tries`` (deg). Without a feasible pose, the one
    with the widest (least negative) height interval, at its middle, with ``reach_backoff``.
    """
    c, s = math.cos(heading), math.sin(heading)
    feet = np.empty((5, 3))
    legs = np.empty(5, np.int64)
    for k in range(4):
        feet[k] = after[k]
        legs[k] = k
    feet[4] = current
    legs[4] = leg
    point = np.empty(2)
    com = np.empty(2)
    mx = 0.25 * (after[0, 0] + after[1, 0] + after[2, 0] + after[3, 0])
    my = 0.25 * (after[0, 1] + after[1, 1] + after[2, 1] + after[3, 1])
    best_gap = -math.inf
    n_back = int(math.ceil((reach_backoff + 1e-9) / 0.02))
    for i in range(n_back):
        back = i * 0.02
        point[0] = centre[0] - back * c
        point[1] = centre[1] - back * s
        project_into_triangle_into(point, support, inset, com)
        bx, by = com[0] - com_offset[0], com[1] - com_offset[1]
        pitch0, z0 = nominal_pose(code, tparams, hf, hip, bx, by, after, heading, window,
                                  fraction, from_feet, height)
        behind = (bx - mx) * c + (by - my) * s
        for dp in pitch_tries:
            pitch = pitch0 + math.radians(dp)
            z = z0 + (math.tan(pitch) - math.tan(pitch0)) * behind
            lo, hi = reach_interval(thigh_body, bx, by, z, pitch, heading, feet, legs,
                                    reach_lo, reach_hi)
            if lo <= hi:
                out[0], out[1], out[2], out[3], out[4] = com[0], com[1], z + min(max(0.0, lo),
                                                                                  hi), pitch, back
                return
            if hi - lo > best_gap:
                best_gap = hi - lo
                out[0], out[1], out[2], out[3] = com[0], com[1], z + 0.5 * (lo + hi), pitch
    out[4] = reach_backoff


@njit
def rule_candidate(code, tparams, hf, thigh_body, com, com_offset, z, pitch, heading, after,
                   path, leg, l1, l2, r_thigh, r_calf, reach_lo, reach_swing, reach_hi,
                   trunk_points, thigh_samples, calf_samples, max_ahead, out):
    """Clearance terms of one foothold candidate in its rule pose; writes ``out`` = (gap,
    reach violation, overreach).

    The pose (trunk at the CoM ``com`` minus ``com_offset``, height ``z``, ``pitch``) is
    checked by :func:`~locodata.experts.crawl.clearance.pose_gaps` against the feet
    ``after`` (4, 3) and the swing path's points but its last (the lift-off point keeps the
    stance bound ``reach_lo``, the later points ``reach_swing``); the overreach sums how far
    each foot lies more than ``max_ahead`` ahead of its hip along the heading.
    """
    c, s = math.cos(heading), math.sin(heading)
    base = np.empty((1, 3))
    base[0, 0] = com[0] - com_offset[0]
    base[0, 1] = com[1] - com_offset[1]
    base[0, 2] = z
    rot = np.empty((1, 3, 3))
    yaw_pitch(heading, pitch, rot[0])
    n = 4 + path.shape[0] - 1
    feet = np.empty((n, 3))
    legs = np.empty(n, np.int64)
    lows = np.empty(n)
    for k in range(n):
        for i in range(3):
            feet[k, i] = after[k, i] if k < 4 else path[k - 4, i]
        legs[k] = k if k < 4 else leg
        lows[k] = reach_lo if k < 5 else reach_swing
    gap = np.empty(1)
    violation = np.empty(1)
    pose_gaps(code, tparams, hf, thigh_body, base, rot, feet, legs, heading, l1, l2, r_thigh,
              r_calf, lows, reach_hi, trunk_points, thigh_samples, calf_samples, gap, violation)
    overreach = 0.0
    for k in range(4):
        hx = base[0, 0]
        hy = base[0, 1]
        for j in range(3):
            hx += rot[0, 0, j] * thigh_body[k, j]
            hy += rot[0, 1, j] * thigh_body[k, j]
        ahead = (after[k, 0] - hx) * c + (after[k, 1] - hy) * s
        overreach += max(ahead - max_ahead, 0.0)
    out[0], out[1], out[2] = gap[0], violation[0], overreach
