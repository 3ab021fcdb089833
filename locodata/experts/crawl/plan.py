"""One crawl step's plan: foothold, CoM target, body height and pitch, swing apex.

For the swinging leg the planner tries footholds on the safe part of the treads ahead (or
around the nominal foothold off the stairs) and, for each, a grid of body poses around the
nominal one: the CoM slid along the heading (then projected into the three stance feet's
inset support triangle), the height and the pitch. Each pose is scored by

``min(clearance, cap) − 20·reach violation − 5·missing CoM margin − small costs for leaving
the nominal pose + a bonus for progress``

where clearance covers every thigh, calf and the trunk for the stance legs, the lift-off
point, the swing apexes and the new foothold (:mod:`locodata.experts.crawl.clearance`).

Example:
    >>> import numpy as np
    >>> from locodata import robots
    >>> from locodata.sim.terrains import make_terrain
    >>> robot = robots.get("aliengo")
    >>> planner = CrawlPlanner(robot, make_terrain("stairs:0.13"), PlannerSettings())
    >>> feet = np.array([[0.3, 0.13, 0.02], [0.3, -0.13, 0.02], [-0.2, 0.13, 0.02],
    ...                  [-0.2, -0.13, 0.02]])
    >>> plan = planner.plan(feet, 2, 0.0, np.array([0.05, 0.0, 0.38]), np.zeros(3), 0.0)
    >>> bool(plan.foothold[0] > -0.2)
    True
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from locodata.experts.crawl.clearance import (
    CALF_SAMPLES,
    THIGH_SAMPLES,
    ClearanceModel,
    yaw_pitch_matrices,
)
from locodata.experts.crawl.geometry import (
    StairGeometry,
    max_ground_along,
    project_into_triangle,
    triangle_margin,
)
from locodata.experts.crawl.pose_kernel import nominal_pose, rule_candidate, rule_pose
from locodata.format.models import RobotSpec
from locodata.sim.terrains import Terrain

_DEBUG = bool(os.environ.get("CRAWL_DEBUG"))


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's share of the crawl parameters (see :class:`CrawlParams`).

    Among them: ``min_gap`` (None: off) — of the foothold alternatives on the treads (up to
    ``gap_choices`` per tread band) take the rule foothold if its thighs, calves and trunk
    clear the terrain by ``min_gap`` m in the planned pose (reach kept, CoM margin ≥ 0.8 of
    the inset, CoM back-off ≤ ``max_backoff``), else the clear one nearest the nominal
    foothold, else the clearest; a pose that does not clear is first raised/pitched over the
    grid ``repair_height`` (leg lengths) × ``repair_pitch`` (deg). ``max_spread`` (None: off)
    — a front foothold at most this far ahead of the rearmost foot plus the hip spacing
    (along the pitched trunk). ``alternatives`` — keep the alternatives in ``options`` (for
    the predictive layer) even without ``min_gap``; ``pitch_from_feet`` blends the terrain
    pitch with the feet's front-rear slope; ``pitch_tries`` are pitch offsets (deg) the rule
    pose tries before backing the CoM off.
    """

    stride: float = 0.30
    lead: float = 0.625
    front_margin: float = 0.04
    back_margin: float = 0.08
    rear_front_margin: float | None = None
    rear_back_margin: float | None = None
    inset: float = 0.05
    forward_bias: float = 0.0
    height_factor: float = 0.92
    reach_min: float = 0.45
    reach_max: float = 0.90
    clearance: float = 0.05
    min_progress: float = 0.05
    max_step: float = 1.6
    pitch_window: float = 0.30
    pitch_fraction: float = 1.0
    search_shift: float = 0.2
    search_height: float = 0.16
    search_pitch: float = 15.0
    clearance_cap: float = 0.02
    progress_bonus: float = 0.01
    search: bool = False
    max_reach: float = 0.55
    max_ahead: float = 0.3
    max_treads: int = 1
    snap_forward: bool = False
    lift: float = 0.03
    reach_backoff: float = 0.2
    calf_slope: float = 0.0
    reach_swing: float = 0.28
    min_gap: float | None = 0.0
    gap_choices: int = 3
    alternatives: bool = False
    max_spread: float | None = 0.57
    repair_height: tuple[float, ...] = (0.0,)
    repair_pitch: tuple[float, ...] = (0.0,)
    max_backoff: float = 0.04
    pitch_from_feet: float = 0.0
    pitch_tries: tuple[float, ...] = (0.0,)


@dataclass
class StepPlan:
    """The plan of one leg step (world frame)."""

    foothold: np.ndarray
    com: np.ndarray
    z: float
    pitch: float
    apex: float
    score: float
    terms: dict[str, float] | None = None


def swing_waypoints(terrain: Terrain, stairs: StairGeometry, start: np.ndarray,
                    end: np.ndarray, radius: float, clearance: float, lift: float,
                    overshoot: float, extra: float = 0.0) -> np.ndarray:
    """World waypoints of a swing: lift-off, lifted, [before the riser], above the foothold,
    below the foothold (the descent continues until contact).

    The foot first rises by ``lift``; if a riser stands between lift-off and foothold it then
    climbs diagonally to a point just short of that riser at the apex, so it never has to fold
    the leg right under the hip; the apex clears the highest ground ahead of the foot by
    ``clearance`` (+ ``extra`` after early contacts).
    """
    lifted = np.array([start[0], start[1], start[2] + lift + extra])
    riser = stairs.riser_ahead(float(start[0]) + radius) if stairs.is_stairs else math.inf
    points = [start, lifted]
    if riser < end[0]:
        x_pre = max(riser - radius - 0.02, float(start[0]))
        t = (x_pre - start[0]) / max(end[0] - start[0], 1e-9)
        pre = start[:2] + t * (end[:2] - start[:2])
        ground = max_ground_along(terrain, np.array([x_pre, pre[1]]), end, radius + 0.01)
        apex = max(ground + radius + clearance + extra, lifted[2])
        points.append(np.array([pre[0], pre[1], apex]))
    else:
        ground = max_ground_along(terrain, start, end, radius + 0.01)
        apex = max(ground + radius + clearance + extra, lifted[2])
    points.append(np.array([end[0], end[1], apex]))
    points.append(np.array([end[0], end[1], end[2] - overshoot]))
    return np.array(points)


class CrawlPlanner:
    """Plans crawl steps for one robot on one terrain (see the module docstring)."""

    def __init__(self, robot: RobotSpec, terrain: Terrain, settings: PlannerSettings) -> None:
        s = settings
        self.s = s
        self.terrain = terrain
        self.leg = float(robot.leg_length)
        self.radius = float(robot.foot_radius)
        self.h0 = float(robot.nominal_height - robot.foot_radius)
        self.model = ClearanceModel(robot, terrain, reach=(s.reach_min, s.reach_max))
        self.stairs = StairGeometry(terrain, self.radius, s.front_margin, s.back_margin)
        rear = (s.front_margin if s.rear_front_margin is None else s.rear_front_margin,
                s.back_margin if s.rear_back_margin is None else s.rear_back_margin)
        self.rear_stairs = StairGeometry(terrain, self.radius, *rear)
        self.hip = np.asarray(robot.hip_offsets, dtype=np.float64)
        self.nominal_y = self.model.thigh_body[:, 1]
        k = 1.0 if s.search else 0.0
        n = (5, 7, 5) if s.search else (1, 1, 1)
        self.dx = k * self.leg * np.linspace(-s.search_shift, s.search_shift, n[0])
        self.dz = k * self.leg * np.linspace(-s.search_height, s.search_height, n[1])
        self.dpitch = k * np.radians(np.linspace(-s.search_pitch, s.search_pitch, n[2]))
        self._pitch_tries = np.asarray(s.pitch_tries, dtype=np.float64)
        # a repair grid of only (0, 0) re-evaluates the same pose: skip it
        self._repairs = any(v != 0.0 for v in (*s.repair_height, *s.repair_pitch))
        zz, pp = np.meshgrid(self.dz, self.dpitch, indexing="ij")
        self._zz, self._pp = zz.ravel(), pp.ravel()

    # ------------------------------------------------------------------------- footholds
    def foothold_candidates(self, nominal: float, current: float, hip: float,
                            leg: int = 0, hip_z: float | None = None,
                            y: float = 0.0, limit: float = math.inf) -> np.ndarray:
        """Foothold x candidates for a foot at ``current`` whose nominal target is ``nominal``.

        Without the search, the single safe x nearest to the nominal one, at most
        ``max_reach`` leg lengths ahead of the hip and, given the hip height ``hip_z``, at
        most ``calf_slope`` times the hip's height above that foothold ahead of the hip
        (further ahead the backward-bent knee lays the calf flat onto the nosing behind).
        """
        s = self.s
        stairs = self.stairs if leg < 2 else self.rear_stairs
        one_tread = min(stairs.next_tread_limit(current, s.max_treads), limit)
        if not s.search:
            lo = current + s.min_progress
            hi = min(hip + s.max_reach * self.leg, one_tread)
            if s.snap_forward:
                lo, hi = max(lo, nominal), one_tread
            if hip_z is not None and s.calf_slope > 0 and stairs.is_stairs and hi > lo:
                xs = np.arange(lo, hi + 1e-9, 0.005)
                ground = self.terrain.ground_height(xs, np.full(xs.shape, y)) + self.radius
                ok = xs - hip <= s.calf_slope * (hip_z - ground)
                if ok.any() and not ok.all():
                    hi = float(xs[ok].max())
            first = stairs.choose(nominal, lo, hi)
            if (s.min_gap is None and not s.alternatives) or not stairs.is_stairs:
                return np.array([first])
            return np.array([first] + self._band_choices(stairs, nominal, lo, hi))
        lo = current + s.min_progress
        hi = min(current + s.max_step * s.stride, one_tread)
        nominal = min(max(nominal, lo), hi)
        if not stairs.is_stairs:
            return np.unique(np.clip(nominal + np.array([-0.1, 0.0, 0.1]) * s.stride, lo, hi))
        out = []
        for a, b in stairs.bands():
            a, b = max(a, lo), min(b, hi)
            if a > b:
                continue
            out += [a, b, 0.5 * (a + b), min(max(nominal, a), b)]
        if not out:
            bands = stairs.bands()
            behind = bands[bands[:, 0] <= hi]
            out = [min(behind[-1, 1], hi)] if len(behind) else [nominal]
        return np.unique(np.round(out, 4))

    def _band_choices(self, stairs: StairGeometry, nominal: float, lo: float,
                      hi: float) -> list[float]:
        """Alternatives to the nominal foothold: on each tread band within [lo, hi], the
        point nearest the nominal one and the band's ends."""
        out = []
        for a, b in stairs.bands():
            a, b = max(a, lo), min(b, hi)
            if a <= b:
                out += [min(max(nominal, a), b), a, b][: self.s.gap_choices]
        return out

    def _nominal_pose(self, base_xy: np.ndarray, feet: np.ndarray,
                      heading: float) -> tuple[float, float]:
        """(pitch, height): the terrain slope, and ``height_factor · h0`` above the feet's
        mean height carried along that slope to the trunk's position
        (:func:`~locodata.experts.crawl.pose_kernel.nominal_pose`)."""
        s = self.s
        return nominal_pose(*self.terrain.kernel_args(), self.hip, float(base_xy[0]),
                            float(base_xy[1]), feet, heading, s.pitch_window, s.pitch_fraction,
                            s.pitch_from_feet, s.height_factor * self.h0)

    def _rule_pose(self, centre: np.ndarray, after: np.ndarray, current: np.ndarray, leg: int,
                   support: np.ndarray, com_offset: np.ndarray,
                   heading: float) -> tuple[np.ndarray, float, float]:
        """CoM, height and pitch without the search: the footholds' centre projected into the
        support triangle, moved back along the heading (up to ``reach_backoff``) until every
        foot, the lift-off point included, can be within reach at some height
        (:func:`~locodata.experts.crawl.pose_kernel.rule_pose`)."""
        s = self.s
        out = np.empty(5)
        rule_pose(*self.terrain.kernel_args(), self.hip, self.model.thigh_body,
                  np.ascontiguousarray(centre, dtype=np.float64), support, s.inset,
                  np.asarray(com_offset, dtype=np.float64), after,
                  np.asarray(current, dtype=np.float64), leg, heading, self._pitch_tries,
                  s.reach_backoff, s.pitch_window, s.pitch_fraction, s.pitch_from_feet,
                  s.height_factor * self.h0, *self.model.reach, out)
        self._backoff = float(out[4])
        return out[:2].copy(), float(out[2]), float(out[3])

    # ------------------------------------------------------------------------------ plan
    def plan(self, anchors: np.ndarray, leg: int, heading: float, base_now: np.ndarray,
             com_offset: np.ndarray, centre_line: float, pitch_now: float = 0.0) -> StepPlan:
        """Plan the step of ``leg`` with the others standing on ``anchors`` (4, 3).

        Args:
            anchors: (4, 3) current foot positions (the swing leg's is its lift-off).
            leg: the swinging leg.
            heading: walking direction (yaw).
            base_now: current trunk reference (the nominal foothold is relative to its hip).
            com_offset: CoM minus trunk centre (world).
            centre_line: lateral coordinate (across the heading) of the feet's centre line.
            pitch_now: current trunk reference pitch (for the hip height).
        """
        s = self.s
        h = np.array([math.cos(heading), math.sin(heading)])
        across = np.array([-h[1], h[0]])
        others = [i for i in range(4) if i != leg]
        support = anchors[others, :2]
        current = anchors[leg]
        hip_x = float(base_now[:2] @ h) + float(self.hip[leg, 0])
        nominal = hip_x + s.lead * s.stride
        along_now = float(current[:2] @ h)
        y_foot = centre_line + float(self.nominal_y[leg])
        best: StepPlan | None = None
        options: list[tuple[float, StepPlan]] = []
        hip_z = float(base_now[2]) + math.sin(pitch_now) * float(self.hip[leg, 0])
        limit = math.inf
        if s.max_spread is not None and leg < 2 and self.stairs.is_stairs:
            rear = float((anchors[2:, :2] @ h).min())
            spacing = float(self.hip[:2, 0].mean() - self.hip[2:, 0].mean())
            limit = max(rear + spacing * math.cos(pitch_now) + s.max_spread * self.leg,
                        along_now + s.min_progress)
        for x in self.foothold_candidates(nominal, along_now, hip_x, leg, hip_z, y_foot,
                                          limit):
            xy = x * h + y_foot * across
            ground = float(self.terrain.ground_height(xy[0], xy[1]))
            foothold = np.array([xy[0], xy[1], ground + self.radius])
            after = anchors.copy()
            after[leg] = foothold
            centre = after[:, :2].mean(0) + s.forward_bias * h
            path = swing_waypoints(self.terrain, self.stairs, current, foothold, self.radius,
                                   s.clearance, s.lift, 0.0)
            if s.search:
                cand = self._searched_candidate(x, along_now, foothold, after, support,
                                                centre, com_offset, heading, path, leg)
            else:
                cand = self._rule_candidate(x, along_now, foothold, after, current, leg, centre,
                                            support, com_offset, heading, path)
            options.append((float(x), cand))
            if best is None or cand.score > best.score:
                best = cand
        assert best is not None
        self.options = [p for _, p in options]
        if s.search:
            return best
        if s.min_gap is not None:
            return self._pick_clear(options, nominal)
        return options[0][1]

    def _searched_candidate(self, x: float, along_now: float, foothold: np.ndarray,
                            after: np.ndarray, support: np.ndarray, centre: np.ndarray,
                            com_offset: np.ndarray, heading: float, path: np.ndarray,
                            leg: int) -> StepPlan:
        """The best pose of the search grid (CoM slid along the heading × height × pitch)
        for one foothold candidate."""
        s = self.s
        h = np.array([math.cos(heading), math.sin(heading)])
        pitch0, z0 = self._nominal_pose(centre - com_offset[:2], after, heading)
        coms = np.array([project_into_triangle(centre + d * h, support, s.inset)
                         for d in self.dx])
        margins = np.array([triangle_margin(c, support) for c in coms])
        n_pose = self._zz.size
        base = np.empty((self.dx.size * n_pose, 3))
        base[:, :2] = np.repeat(coms - com_offset[:2], n_pose, 0)
        base[:, 2] = z0 + np.tile(self._zz, self.dx.size)
        pitch = pitch0 + np.tile(self._pp, self.dx.size)
        rot = yaw_pitch_matrices(heading, pitch)
        feet = np.concatenate([after, path[:-1]])
        legs = np.array([0, 1, 2, 3] + [leg] * (len(path) - 1))
        lows = np.full(len(feet), self.model.reach[0])
        lows[5:] = s.reach_swing * self.leg
        gap, violation = self.model.evaluate(base, rot, feet, legs, heading, lows)
        shift = np.linalg.norm(coms - centre, axis=1)
        hips = base[:, None, :] + np.einsum("cij,lj->cli", rot, self.model.thigh_body)
        ahead = (after[None, :, :2] - hips[:, :, :2]) @ h
        overreach = np.maximum(ahead - s.max_ahead * self.leg, 0.0).sum(1)
        score = (np.minimum(gap, s.clearance_cap) - 20.0 * violation - overreach
                 - 5.0 * np.maximum(0.8 * s.inset - np.repeat(margins, n_pose), 0.0)
                 - 0.01 * np.repeat(shift, n_pose) / 0.1
                 - 0.02 * np.abs(base[:, 2] - z0) / 0.1
                 - 0.02 * np.abs(pitch - pitch0) / 0.1
                 + s.progress_bonus * min(x - along_now, s.stride) / 0.1)
        i = int(np.argmax(score))
        terms = {"gap": float(gap[i]), "reach": float(violation[i]),
                 "margin": float(margins[i // n_pose]), "ahead": float(overreach[i]),
                 "back": 0.0}
        return StepPlan(foothold=foothold, com=coms[i // n_pose], z=float(base[i, 2]),
                        pitch=float(pitch[i]), apex=float(path[-2, 2]), score=float(score[i]),
                        terms=terms)

    def _rule_candidate(self, x: float, along_now: float, foothold: np.ndarray,
                        after: np.ndarray, current: np.ndarray, leg: int, centre: np.ndarray,
                        support: np.ndarray, com_offset: np.ndarray, heading: float,
                        path: np.ndarray) -> StepPlan:
        """The plan of one foothold candidate in its rule pose (no pose search)."""
        s, model = self.s, self.model
        com, z, pitch = self._rule_pose(centre, after, current, leg, support, com_offset,
                                        heading)
        margin = triangle_margin(com, support)
        terms = np.empty(3)
        rule_candidate(*self.terrain.kernel_args(), model.thigh_body, com,
                       np.ascontiguousarray(com_offset, dtype=np.float64), z, pitch, heading,
                       after, path, leg, model.l1, model.l2, model.r_thigh, model.r_calf,
                       model.reach[0], s.reach_swing * self.leg, model.reach[1],
                       model.trunk_points, THIGH_SAMPLES, CALF_SAMPLES, s.max_ahead * self.leg,
                       terms)
        gap, violation, overreach = (float(v) for v in terms)
        shift = math.hypot(com[0] - centre[0], com[1] - centre[1])
        score = (min(gap, s.clearance_cap) - 20.0 * violation - overreach
                 - 5.0 * max(0.8 * s.inset - margin, 0.0) - 0.01 * shift / 0.1
                 + s.progress_bonus * min(x - along_now, s.stride) / 0.1)
        if s.min_gap is not None and gap < s.min_gap and self._repairs:
            feet = np.concatenate([after, path[:-1]])
            legs = np.array([0, 1, 2, 3] + [leg] * (len(path) - 1))
            lows = np.full(len(feet), model.reach[0])
            lows[5:] = s.reach_swing * self.leg
            base = np.array([com[0] - com_offset[0], com[1] - com_offset[1], z])
            z_fix, p_fix, g_fix, v_fix = self._repair_pose(base, pitch, heading, feet, legs,
                                                           lows)
            if g_fix - 20.0 * v_fix > gap - 20.0 * violation:
                z, pitch, gap, violation = z_fix, p_fix, g_fix, v_fix
        terms_out = {"gap": gap, "reach": violation, "margin": margin, "ahead": overreach,
                     "back": self._backoff}
        return StepPlan(foothold=foothold, com=com, z=float(z), pitch=float(pitch),
                        apex=float(path[-2, 2]), score=float(score), terms=terms_out)

    def _repair_pose(self, base: np.ndarray, pitch: float, heading: float, feet: np.ndarray,
                     legs: np.ndarray, lows: np.ndarray) -> tuple[float, float, float, float]:
        """Raise and pitch up the trunk (CoM fixed) to clear the legs by ``min_gap``:
        (z, pitch, gap, reach violation) of the best pose of a small grid."""
        s = self.s
        dz = self.leg * np.asarray(s.repair_height)
        dp = np.radians(np.asarray(s.repair_pitch))
        zz, pp = (a.ravel() for a in np.meshgrid(dz, dp, indexing="ij"))
        bases = np.repeat(base[None], zz.size, 0)
        bases[:, 2] += zz
        pitches = pitch + pp
        gap, violation = self.model.evaluate(bases, yaw_pitch_matrices(heading, pitches), feet,
                                             legs, heading, lows)
        score = (np.minimum(gap, s.min_gap + 0.01) - 20.0 * violation
                 - 1e-3 * (np.abs(zz) / self.leg + np.abs(pp)))
        i = int(np.argmax(score))
        return float(bases[i, 2]), float(pitches[i]), float(gap[i]), float(violation[i])

    def _pick_clear(self, options: list[tuple[float, StepPlan]], nominal: float) -> StepPlan:
        """The first rule foothold if its legs clear the terrain by ``min_gap`` within
        reach, else the clear option nearest the nominal foothold, else the clearest."""
        def clear(p: StepPlan) -> bool:
            t = p.terms or {}
            return (t["gap"] >= self.s.min_gap and t["reach"] <= 1e-6
                    and t["margin"] >= 0.8 * self.s.inset and t["back"] <= self.s.max_backoff)

        if _DEBUG:
            for x, p in options:
                print("   option", round(x, 3), {k: round(v, 3) for k, v in p.terms.items()},
                      "clear" if clear(p) else "")
        if clear(options[0][1]):
            return options[0][1]
        ok = [(abs(x - nominal), i) for i, (x, p) in enumerate(options) if clear(p)]
        if ok:
            return options[min(ok)[1]][1]
        return max(options, key=lambda o: o[1].terms["gap"] - 20.0 * o[1].terms["reach"]
                   - o[1].terms["ahead"])[1]
