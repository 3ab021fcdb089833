"""Geometry for the statically stable crawl: centre of mass, support triangles, footholds.

Everything here is small vectorised numpy over the four legs (FL, FR, RL, RR) and works in
the world frame unless a name says ``body``.

Example:
    >>> import numpy as np
    >>> tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> round(float(triangle_margin(np.array([0.2, 0.2]), tri)), 3)
    0.2
    >>> project_into_triangle(np.array([2.0, 2.0]), tri, inset=0.1).round(3).tolist()
    [0.429, 0.429]
"""

from __future__ import annotations

import math

import numpy as np

from locodata.experts.kinematics import LegKinematics
from locodata.format.models import RobotSpec
from locodata.sim.kernels import ground_height_at, njit
from locodata.sim.robot_model import LEG_MASS_FRACTION, LEG_PART_FRACTIONS, TRUNK_MASS_FRACTION
from locodata.sim.terrains import START_X, Terrain


class MassModel:
    """Centre of mass of the generated robot (56 % trunk, 11 % per leg) from joint angles.

    The generated model's mass split is known exactly (:mod:`locodata.sim.robot_model`); an MJCF
    robot gets the same approximation.
    """

    def __init__(self, robot: RobotSpec, legs: LegKinematics) -> None:
        self.legs = legs
        leg_mass = LEG_MASS_FRACTION
        self.w_hip = leg_mass * LEG_PART_FRACTIONS["hip"]
        self.w_thigh = leg_mass * LEG_PART_FRACTIONS["thigh"]
        self.w_calf = leg_mass * LEG_PART_FRACTIONS["calf"]
        self.w_foot = leg_mass * LEG_PART_FRACTIONS["foot"]
        self.w_trunk = TRUNK_MASS_FRACTION
        self.total = self.w_trunk + 4 * leg_mass

    def body_offset(self, q: np.ndarray) -> np.ndarray:
        """CoM relative to the trunk centre, in the trunk frame, for joint angles (4, 3)."""
        lg = self.legs
        q0, q1 = q[:, 0], q[:, 1]
        c0, s0 = np.cos(q0), np.sin(q0)
        lat = lg.lateral
        kx = -lg.l1 * np.sin(q1)
        kz = -lg.l1 * np.cos(q1)
        foot = lg.forward(q) - lg.hip
        knee = np.stack([kx, lat * c0 - kz * s0, lat * s0 + kz * c0], 1)
        thigh0 = np.stack([np.zeros(4), lat * c0, lat * s0], 1)
        hip_link = 0.5 * thigh0
        legs = (self.w_hip * hip_link + self.w_thigh * 0.5 * (thigh0 + knee)
                + self.w_calf * 0.5 * (knee + foot) + self.w_foot * foot)
        leg_total = self.w_hip + self.w_thigh + self.w_calf + self.w_foot
        weighted = legs.sum(0) + leg_total * lg.hip.sum(0)
        return weighted / self.total


@njit
def _margin3(px: float, py: float, ax: float, ay: float, bx: float, by: float, cx: float,
             cy: float) -> float:
    area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if area2 < 0:
        bx, by, cx, cy = cx, cy, bx, by
    best = math.inf
    for x0, y0, x1, y1 in ((ax, ay, bx, by), (bx, by, cx, cy), (cx, cy, ax, ay)):
        ex, ey = x1 - x0, y1 - y0
        cross = ex * (py - y0) - ey * (px - x0)
        best = min(best, cross / max(math.hypot(ex, ey), 1e-9))
    return best


@njit
def triangle_margin(point: np.ndarray, tri: np.ndarray) -> float:
    """Signed distance (m) from ``point`` (2,) to the nearest edge of ``tri`` (3, 2); > 0 inside."""
    return _margin3(point[0], point[1], tri[0, 0], tri[0, 1], tri[1, 0], tri[1, 1], tri[2, 0],
                    tri[2, 1])


@njit
def support_margin(point: np.ndarray, feet: np.ndarray, lifted: int) -> float:
    """:func:`triangle_margin` of ``point`` in the triangle of the feet (4, ≥2) other than
    ``lifted`` (in leg order)."""
    xy = np.empty((3, 2))
    k = 0
    for leg in range(4):
        if leg != lifted:
            xy[k, 0] = feet[leg, 0]
            xy[k, 1] = feet[leg, 1]
            k += 1
    return _margin3(point[0], point[1], xy[0, 0], xy[0, 1], xy[1, 0], xy[1, 1], xy[2, 0],
                    xy[2, 1])


@njit
def inset_triangle_into(tri: np.ndarray, inset: float, out: np.ndarray) -> None:
    """:func:`inset_triangle` into ``out`` (3, 2) (compiled callers)."""
    ax, ay, bx, by, cx, cy = tri[0, 0], tri[0, 1], tri[1, 0], tri[1, 1], tri[2, 0], tri[2, 1]
    la = math.hypot(bx - cx, by - cy)
    lb = math.hypot(cx - ax, cy - ay)
    lc = math.hypot(ax - bx, ay - by)
    perimeter = max(la + lb + lc, 1e-9)
    ix = (la * ax + lb * bx + lc * cx) / perimeter
    iy = (la * ay + lb * by + lc * cy) / perimeter
    area = abs((bx - ax) * (cy - ay) - (by - ay) * (cx - ax)) * 0.5
    radius = area / (0.5 * perimeter)
    scale = 0.0 if radius <= inset else (radius - inset) / radius
    for i in range(3):
        out[i, 0] = ix + (tri[i, 0] - ix) * scale
        out[i, 1] = iy + (tri[i, 1] - iy) * scale


@njit
def project_into_triangle_into(point: np.ndarray, tri: np.ndarray, inset: float,
                               out: np.ndarray) -> None:
    """:func:`project_into_triangle` into ``out`` (2,) (compiled callers)."""
    shrunk = np.empty((3, 2))
    inset_triangle_into(tri, inset, shrunk)
    px, py = point[0], point[1]
    if triangle_margin(point, shrunk) >= 0:
        out[0], out[1] = px, py
        return
    same = True
    for k in range(2):
        if abs(shrunk[0, k] - shrunk[1, k]) > 1e-8 + 1e-5 * abs(shrunk[1, k]):
            same = False
    if same:
        out[0], out[1] = shrunk[0, 0], shrunk[0, 1]
        return
    out[0], out[1] = px, py
    best_d = math.inf
    for i in range(3):
        j = (i + 1) % 3
        ex, ey = shrunk[j, 0] - shrunk[i, 0], shrunk[j, 1] - shrunk[i, 1]
        t = ((px - shrunk[i, 0]) * ex + (py - shrunk[i, 1]) * ey) / max(ex * ex + ey * ey,
                                                                      1e-12)
        t = min(max(t, 0.0), 1.0)
        qx, qy = shrunk[i, 0] + t * ex, shrunk[i, 1] + t * ey
        d = math.hypot(qx - px, qy - py)
        if d < best_d:
            out[0], out[1], best_d = qx, qy, d


# Compiled functions called from Python write into arrays they are given: a cached numba
# function that returns a new array can fail to box it ("'descr' is NULL") after a cache load.
def inset_triangle(tri: np.ndarray, inset: float) -> np.ndarray:
    """The triangle shrunk towards its incentre so every edge moves in by ``inset``."""
    out = np.empty((3, 2))
    inset_triangle_into(np.asarray(tri, dtype=np.float64), float(inset), out)
    return out


def project_into_triangle(point: np.ndarray, tri: np.ndarray, inset: float) -> np.ndarray:
    """The point of the inset triangle closest to ``point`` (the point itself if inside)."""
    out = np.empty(2)
    project_into_triangle_into(np.asarray(point, dtype=np.float64),
                               np.asarray(tri, dtype=np.float64), float(inset), out)
    return out


class StairGeometry:
    """Tread bands of a staircase (or none, on other terrains) for foothold selection.

    A foothold is safe on a tread when the foot centre is at least ``front`` + foot radius
    past the nosing it stands behind and ``back`` + foot radius short of the next riser.
    """

    def __init__(self, terrain: Terrain, foot_radius: float, front: float, back: float) -> None:
        self.terrain = terrain
        self.is_stairs = terrain.kind == "stairs"
        self.foot_radius = foot_radius
        self.front = front
        self.back = back
        if self.is_stairs:
            p = terrain.spec.params
            self.n = int(p["num_steps"])
            self.tread = float(p["tread"])
            self.step = float(p["step_height"])
            self.risers = START_X + self.tread * np.arange(self.n)
        else:
            self.n, self.tread, self.step = 0, 0.0, 0.0
            self.risers = np.zeros(0)

    def bands(self) -> np.ndarray:
        """Safe x intervals (k, 2) in increasing x, the last one open-ended."""
        r = self.foot_radius
        lo = np.concatenate([[-np.inf], self.risers + r + self.front])
        hi = np.concatenate([self.risers - r - self.back, [np.inf]])
        return np.stack([lo, hi], 1)

    def choose(self, nominal: float, lo: float, hi: float) -> float:
        """The safe x nearest to ``nominal`` within [lo, hi].

        Without a safe x in [lo, hi], the safe x nearest to [lo, hi] at or below ``hi`` (a
        shorter step on a safe spot beats a long one onto a nosing).

        Args:
            nominal: preferred foothold x.
            lo: smallest acceptable x (e.g. the current foot plus a minimum progress).
            hi: largest acceptable x (e.g. the hip plus the forward reach).
        """
        if not self.is_stairs:
            return min(max(nominal, lo), hi)
        bands = self.bands()
        a = np.maximum(bands[:, 0], lo)
        b = np.minimum(bands[:, 1], hi)
        ok = a <= b
        if ok.any():
            cand = np.clip(nominal, a[ok], b[ok])
            return float(cand[np.argmin(np.abs(cand - nominal))])
        below = bands[:, 0] <= hi
        if not below.any():
            return min(max(nominal, lo), hi)
        return float(min(bands[below][-1, 1], hi))

    def next_tread_limit(self, x: float, treads: int = 1) -> float:
        """Largest safe x at most ``treads`` treads above the one under x (inf off stairs).

        On the top landing the limit is ``treads`` tread lengths ahead of x.
        """
        if not self.is_stairs:
            return math.inf
        bands = self.bands()
        k = int(np.searchsorted(self.risers, x, side="right"))
        if k + treads >= len(bands) - 1:
            # onto or along the top landing: no further than ``treads`` tread lengths
            return float(max(bands[-1, 0], x + treads * self.tread))
        return float(bands[k + treads, 1])

    def riser_ahead(self, x: float) -> float:
        """x of the first riser strictly ahead of x (inf past the last one)."""
        ahead = self.risers[self.risers > x]
        return float(ahead[0]) if ahead.size else math.inf


def max_ground_along(terrain: Terrain, start: np.ndarray, end: np.ndarray, pad: float,
                     samples: int = 12) -> float:
    """Highest ground under the segment start→end (xy), widened by ``pad`` in x."""
    return _max_ground_along(*terrain.kernel_args(), float(start[0]), float(start[1]),
                             float(end[0]), float(end[1]), float(pad), samples)


@njit
def _max_ground_along(code, tparams, hf, x0, y0, x1, y1, pad, samples):
    top = -math.inf
    for i in range(samples):
        t = i / (samples - 1)
        x = x0 + t * (x1 - x0)
        y = y0 + t * (y1 - y0)
        for dx in (0.0, pad, -pad):
            top = max(top, ground_height_at(code, tparams, hf, x + dx, y))
    return top
