"""The built-in ``stairs`` expert: a statically stable crawl with privileged terrain height.

One leg moves at a time, in the order RL, FL, RR, FR (the seed picks which comes first).
Each leg step is plan → shift → settle → swing → load:

- **plan** (:class:`~locodata.experts.crawl.plan.CrawlPlanner`): the foothold is
  ``lead · stride`` ahead of the leg's hip, moved to the nearest safe x of a tread (clear of
  the nosing behind and of the next riser, see
  :class:`~locodata.experts.crawl.geometry.StairGeometry`), at most ``max_reach`` leg
  lengths ahead of the hip and at most one tread up. The body target puts the CoM at the
  centre of the four footholds projected into the other three feet's support triangle inset
  by ``inset``; its pitch is the terrain slope between averaging windows under the front and
  rear hips; its height is ``height_factor · h0`` above the feet's mean height carried along
  that slope to the trunk, shifted so every hip-foot distance (lift-off point included)
  stays within the reach bounds, the CoM moved back along the heading when no height can.
- **shift**: minimum-jerk move of the CoM reference, with a duration that keeps the ZMP
  inside ``zmp_fraction`` of the inset; a slow integral pulls the measured CoM onto it.
- **settle**: lift only once the measured CoM margin, the body speed and the load on the
  three stance feet say the robot stands on them.
- **swing** (world frame, :func:`~locodata.experts.crawl.plan.swing_waypoints`): lift a
  little, climb diagonally to just short of the riser ahead at an apex clearing the ground
  ahead, move across, descend below the foothold until contact. An early contact raises the
  apex and retries; a CoM leaving the support triangle aborts the swing (foot straight down).
- **load**: hold the new foothold for ``load_time`` before the next leg.

Two geometric checks shape each plan (:class:`~locodata.experts.crawl.plan.PlannerSettings`):
a front foothold stays within ``max_spread`` of the rearmost foot plus the hip spacing
(front feet far ahead of lagging rear feet fold the front leg onto the nosing), and of the
foothold alternatives on the treads the one nearest the nominal foothold whose thighs, calves
and trunk clear the terrain by ``min_gap`` in the planned pose is taken.

With ``predict`` (the default) every leg step is checked before it starts by a MuJoCo rollout
of the expert itself from the privileged state (:mod:`~locodata.experts.crawl.predict`):
when the nominal step falls, aborts, rolls over 10° or makes no progress within
``predict_steps`` leg steps, the cheapest of a few alternatives (other footholds, the trunk
pitched up or raised) is taken instead. ``predict=False`` is the rule-only crawl (about 7×
cheaper per call).

Stance is kinematic (fixed world anchors by IK from the body reference) plus the ``-Jᵀf``
feed-forward of least-squares foot forces for gravity and damping
(:mod:`~locodata.experts.crawl.stance`). An ordinary control step (no phase change) is
one compiled call (:mod:`~locodata.experts.crawl.tick`: sense, phase check, action); the
Python phase machine runs where the phase changes, and the planner once per leg step.

Example:
    >>> from locodata.sim import LocoEnv
    >>> from locodata.experts import make_expert
    >>> env = LocoEnv("aliengo", "stairs:0.13", episode_seconds=1.0)
    >>> expert = make_expert("stairs", env.robot, env.terrain)
    >>> obs, info = env.reset(seed=0); expert.reset(env.robot, env.terrain, seed=0)
    >>> action = expert.act(obs, info["privileged"])
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from locodata.experts.base import Expert
from locodata.experts.crawl import kernels as K
from locodata.experts.crawl import tick as T
from locodata.experts.crawl.geometry import (
    MassModel,
    support_margin,
)
from locodata.experts.crawl.params import CrawlParams
from locodata.experts.crawl.plan import (
    CrawlPlanner,
    PlannerSettings,
    StepPlan,
    swing_waypoints,
)
from locodata.experts.crawl.predict import RolloutPredictor, candidate_plans
from locodata.experts.crawl.search import LegStepSearch
from locodata.experts.crawl.stance import GRAVITY, STANCE_FRICTION
from locodata.experts.kinematics import LegKinematics
from locodata.format.models import RobotSpec
from locodata.sim.robot_model import CONTROL_DT
from locodata.sim.terrains import Terrain, make_terrain

if TYPE_CHECKING:
    from locodata.experts.episode_control import EpisodeControl

#: Leg order of the crawl (indices into FL, FR, RL, RR).
CRAWL_ORDER = (2, 0, 3, 1)
SHIFT, SETTLE, SWING, LOAD = "shift", "settle", "swing", "load"
_PHASE_CODE = {"": T.P_NONE, SHIFT: T.P_SHIFT, SETTLE: T.P_SETTLE, SWING: T.P_SWING,
               LOAD: T.P_LOAD}


class StairsExpert(Expert):
    """Statically stable crawl for stairs (and slopes or flat ground) with privileged heights.

    Args:
        robot: the robot to control.
        terrain: the terrain (its true ground height guides footholds, pitch and swing).
        **params: overrides of :class:`CrawlParams` fields.
    """

    name = "stairs"
    # the noise it tolerates, measured: docs/research/2026-12-22-findings.md
    # ("Crawl: tolerance of DART action noise")
    default_noise = 0.02
    #: the crawl walks at 0.03-0.06 m/s whatever it is asked (0.035-0.056 m/s on 13 and 17 cm
    #: stairs for the four training robots): collect and eval give it, and record, 0.05 m/s
    command_range = (0.05, 0.05)

    def __init__(self, robot: RobotSpec, terrain: Terrain | str | None = None,
                 **params: Any) -> None:
        self.params = replace(CrawlParams(), **params)
        self._search: LegStepSearch | None = None
        self.reset(robot, make_terrain(terrain or "flat"))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "gait": "crawl", "order": "RL,FL,RR,FR",
                **{k: v for k, v in asdict(self.params).items()}}

    # ------------------------------------------------------------------------------ reset
    def reset(self, robot: RobotSpec, terrain: Terrain, seed: int | None = None) -> None:
        p = self.params
        self.robot = robot
        self.terrain = make_terrain(terrain)
        self.legs = LegKinematics(robot)
        mm = MassModel(robot, self.legs)
        self._mass_weights = np.array([mm.w_trunk, mm.w_hip, mm.w_thigh, mm.w_calf, mm.w_foot])
        self._action = np.zeros(12)
        self._no_shift = np.zeros(10)
        self._no_swing = (np.zeros(2), np.zeros((2, 3)))
        self.leg = float(robot.leg_length)
        self.mass = float(robot.mass)
        self.radius = float(robot.foot_radius)
        self.h0 = float(robot.nominal_height - robot.foot_radius)
        self.kp = np.asarray(robot.kp, dtype=np.float64).reshape(4, 3)
        self.q_default = np.asarray(robot.default_joint_pos, dtype=np.float64)
        self.inv_scale = 1.0 / float(robot.action_scale)
        settings = {f.name: getattr(p, f.name) for f in fields(PlannerSettings)}
        settings["alternatives"] = p.alternatives or p.predict
        self.planner = CrawlPlanner(robot, self.terrain, PlannerSettings(**settings))
        self.plan: StepPlan | None = None
        self.speed_scale = math.sqrt(self.leg / 0.44)
        bl, bw = float(robot.base_length), float(robot.base_width)
        th = max(0.08, 0.45 * bw + 0.03)
        self.inertia = self.mass / 12.0 * np.array([bw**2 + th**2, bl**2 + th**2, bl**2 + bw**2])
        self.touch_force = 0.10 * self.mass * GRAVITY / 4.0
        self.loaded_force = 0.10 * self.mass * GRAVITY / 4.0
        rng = np.random.default_rng([0 if seed is None else int(seed), 0x57A1])
        self.k = int(rng.integers(0, 4))
        self.t = 0.0
        self.phase = ""
        self.phase_t0 = 0.0
        self.in_swing = np.zeros(4, dtype=bool)
        self._stance = np.ones(4, dtype=bool)
        self.swing_times, self.swing_points = self._no_swing
        self._sensed = np.zeros(T.N_SENSED)
        self._bind_sensed()
        self._tick_constants = T.tick_constants(
            self.legs, self.kp, self.q_default, self._mass_weights, self.inertia,
            self.inv_scale, self.mass, self.radius, self.touch_force, self.loaded_force, p,
            STANCE_FRICTION)
        self.swing_leg = CRAWL_ORDER[self.k]
        self.com_correction = np.zeros(2)
        self.plans_made = 0
        self.aborts = 0
        self.abort_streak = 0
        self._initialized = False
        old = getattr(self, "predictor", None)
        if not p.predict:
            self.predictor = None
        elif old is None or old.key != (robot.id, self.terrain.name):
            self.predictor = RolloutPredictor(robot, self.terrain, p)

    def _initialize(self, base: np.ndarray, rot: np.ndarray, feet: np.ndarray) -> None:
        self.anchor = feet.copy()
        self.ref_pos = base.copy()
        self.ref_vel = np.zeros(3)
        self.yaw = math.atan2(rot[1, 0], rot[0, 0])
        self.ref_pitch = math.asin(max(-1.0, min(1.0, rot[2, 0])))
        self.heading = 0.0 if self.terrain.goal_x is not None else self.yaw
        self._initialized = True
        self._plan(predict=False)

    # -------------------------------------------------------------------------------- act
    def act(self, observation: dict[str, np.ndarray],
            privileged: dict[str, np.ndarray]) -> np.ndarray:
        search = self._search
        if search is not None and search.resume_window is not None:
            w = search.resume_window  # the runner went back to a checkpoint
            self.apply_plan(search.resume(self), w.leg, w.com_now, w.pitch_now)
            return self._command()
        self._last = (observation, privileged)  # the search reads the trunk position from it
        if search is not None:
            search.observe(self, observation)
            if search.control.pending:
                return self._action.copy()  # discarded: the runner rewinds first
        frame = privileged.get("frame")
        if frame is not None and self._initialized:
            if self._tick(frame):  # an ordinary step, done in one compiled call
                self.t += CONTROL_DT
                return self._action.copy()
        else:
            self._sense(observation, privileged)
        self._advance(CONTROL_DT)
        return self._command()

    def _tick(self, frame: np.ndarray) -> bool:
        """Sense ``frame``; when the phase machine has nothing to do, also write the action
        (:func:`~locodata.experts.crawl.tick.crawl_tick`)."""
        return T.crawl_tick(frame, self._tick_constants, self._sensed, self._q_des, self._stance,
                            self.in_swing, self.com_correction, self.ref_vel, self.anchor,
                            self.shift, self.ref_pos, self.swing_times, self.swing_points,
                            self.foothold, self._action, self.t, _PHASE_CODE[self.phase],
                            self.phase_t0, self.swing_leg, self.repeat, self.retries, self.yaw,
                            self.ref_pitch, CONTROL_DT)

    def _bind_sensed(self) -> None:
        """The sensed-state attributes as views of ``_sensed`` (offsets ``crawl_tick.S_*``)."""
        s = self._sensed
        self._q = s[T.S_Q:T.S_Q + 12].reshape(4, 3)
        self._base = s[T.S_BASE:T.S_BASE + 3]
        self._feet = s[T.S_FEET:T.S_FEET + 12].reshape(4, 3)
        self._force = s[T.S_FORCE:T.S_FORCE + 4]
        self._rot = s[T.S_ROT:T.S_ROT + 9].reshape(3, 3)
        self._v = s[T.S_V:T.S_V + 3]
        self._omega = s[T.S_OMEGA:T.S_OMEGA + 3]
        self._com = s[T.S_COM:T.S_COM + 3]
        self._com_offset = s[T.S_COM_OFFSET:T.S_COM_OFFSET + 3]

    @property
    def searches(self) -> bool:
        return bool(self.params.predict and self.params.episode_search)

    def bind_episode(self, control: EpisodeControl | None) -> bool:
        p = self.params
        if control is None or not (p.predict and p.episode_search):
            self._search = None
            return False
        self._search = LegStepSearch(control, p)
        return True

    def episode_ending(self, termination: str | None) -> None:
        if self._search is not None:
            self._search.ending(self, termination)

    def _sense(self, observation: dict[str, np.ndarray],
               privileged: dict[str, np.ndarray]) -> None:
        """Read the state (and plan the first step on the first call)."""
        self._last = (observation, privileged)
        if not self._initialized:
            self._q_des = np.asarray(observation["joint_pos"], np.float64).reshape(4, 3).copy()
        lg = self.legs
        frame = privileged.get("frame")
        if frame is not None:
            K.crawl_sense_frame(frame, self._q_des, lg.hip, lg.lateral, lg.l1, lg.l2,
                                self._mass_weights, self._q, self._base, self._feet,
                                self._force, self._rot, self._v, self._omega, self._com,
                                self._com_offset)
        else:
            self._q[:] = np.asarray(observation["joint_pos"]).reshape(4, 3)
            self._base[:] = privileged["base_pos"]
            self._feet[:] = np.asarray(privileged["foot_pos"]).reshape(4, 3)
            self._force[:] = privileged["foot_force"]
            K.crawl_sense(privileged["base_quat"], privileged["base_lin_vel"],
                          observation["base_ang_vel"], self._base, self._q, self._q_des, lg.hip,
                          lg.lateral, lg.l1, lg.l2, self._mass_weights, self._rot, self._v,
                          self._omega, self._com, self._com_offset)
        if not self._initialized:
            self._initialize(self._base, self._rot, self._feet)
        # the stance force feed-forward uses the legs in stance when the step began
        np.logical_not(self.in_swing, out=self._stance)

    def _command(self) -> np.ndarray:
        """The action of this control step from the current phase and references."""
        dt = CONTROL_DT
        p = self.params
        lg = self.legs
        self.t += dt
        shifting = bool(self.phase)
        swinging = bool(self.in_swing[self.swing_leg])
        K.crawl_command(self.t, dt, shifting, self.shift if shifting else self._no_shift,
                        p.com_gain, p.com_correction, self.com_correction, self._com,
                        self._com_offset, self.yaw, self.ref_pos, self.ref_pitch, swinging,
                        self.swing_times if swinging else self._no_swing[0],
                        self.swing_points if swinging else self._no_swing[1], self._q,
                        self._rot, self._base, self._v, self._omega, self._feet, self.ref_vel,
                        self.anchor, self.in_swing, self._stance, lg.hip, lg.lateral, lg.l1,
                        lg.l2, lg.reach_min, lg.reach_max, self.kp, self.q_default,
                        self.inv_scale, self.mass, self.inertia, p.damping_v, p.damping_w,
                        STANCE_FRICTION, self._action, self._q_des)
        return self._action.copy()

    def clone(self) -> StairsExpert:
        """An independent copy of the expert mid-episode (for predictive rollouts)."""
        other = copy.copy(self)
        for key, value in self.__dict__.items():
            if isinstance(value, np.ndarray):
                setattr(other, key, value.copy())
        other._bind_sensed()  # views of the copied buffer, not copies of its views
        other.predictor = None
        other._search = None
        return other

    def restore_from(self, state: StairsExpert) -> None:
        """Become a copy of ``state`` (a :meth:`clone`), keeping this expert's predictor and
        episode search."""
        keep = {"predictor": self.predictor, "_search": self._search}
        self.__dict__.update(state.clone().__dict__)
        self.__dict__.update(keep)

    # -------------------------------------------------------------------------- phases
    def _advance(self, dt: float) -> None:
        p = self.params
        t = self.t + dt
        if self.phase == SHIFT and t >= self.shift[8] + self.shift[9]:
            self.phase, self.phase_t0 = SETTLE, t
        if self.phase == SETTLE and (self._settled() or t - self.phase_t0 > p.settle_timeout):
            self._start_swing(t)
        if self.phase == SWING:
            self._check_swing(t)
        if self.phase == LOAD and t - self.phase_t0 >= p.load_time:
            if not self.repeat:
                self.k = (self.k + 1) % 4
            elif p.restep_after and self.abort_streak >= p.restep_after:
                # the same leg could not lift twice: re-place the least loaded other foot
                others = [i for i in range(4) if i != self.swing_leg]
                self.k = CRAWL_ORDER.index(min(others, key=lambda i: self._force[i]))
                self.abort_streak = 0
                self.repeat = False
            self._plan()

    def _settled(self) -> bool:
        p = self.params
        leg = self.swing_leg
        if support_margin(self._com, self._feet, leg) < p.settle_margin * p.inset:
            return False
        if math.hypot(self._v[0], self._v[1]) >= p.settle_speed:
            return False
        force = self._force
        return all(force[i] > self.loaded_force for i in range(4) if i != leg)

    # ---------------------------------------------------------------------------- plan
    def _plan(self, predict: bool = True) -> None:
        p_now, pitch_now = self._reference(self.t)
        offset = self._com_offset
        com_now = np.array([p_now[0] + offset[0] - self.com_correction[0],
                            p_now[1] + offset[1] - self.com_correction[1], p_now[2]])
        across = np.array([-math.sin(self.heading), math.cos(self.heading)])
        centre_line = float(self.anchor[:, :2].mean(0) @ across)
        plan, leg = self._choose_leg(p_now, pitch_now, offset, centre_line)
        if predict and self._search is not None:
            options = candidate_plans(plan, self.planner.options, self.params, self.leg)
            plan = self._search.start(self, options, leg, com_now, pitch_now) or plan
        elif predict and self.predictor is not None:
            options = candidate_plans(plan, self.planner.options, self.params, self.leg)
            plan = self.predictor.choose(self, options, leg, com_now, pitch_now)
        self.apply_plan(plan, leg, com_now, pitch_now)

    def apply_plan(self, plan: StepPlan, leg: int, com_now: np.ndarray,
                   pitch_now: float) -> None:
        """Start the leg step ``plan`` of ``leg`` (its shift from ``com_now``)."""
        self.swing_leg = leg
        self.plan = plan
        self.foothold = plan.foothold
        self.foothold_apex = plan.apex
        target = np.array([plan.com[0], plan.com[1], plan.z])
        distance = float(np.hypot(*(plan.com - self._com[:2])))
        self._start_shift(target, plan.pitch, com_now, pitch_now, distance)
        self.retries = 0
        self.repeat = False
        self.plans_made += 1

    def _choose_leg(self, p_now: np.ndarray, pitch_now: float, offset: np.ndarray,
                    centre_line: float) -> tuple[StepPlan, int]:
        """The next leg of the crawl order whose step plan is feasible (score at least
        ``feasible_score``; with ``skip_infeasible`` the order may skip up to two legs), else
        the best-scoring one of those tried."""
        best = None
        tries = 3 if self.params.skip_infeasible else 1
        for skip in range(tries):
            k = (self.k + skip) % 4
            leg = CRAWL_ORDER[k]
            plan = self.planner.plan(self.anchor, leg, self.heading, p_now, offset,
                                     centre_line, pitch_now)
            if best is None or plan.score > best[0].score:
                best = (plan, leg, k)
            if plan.score >= self.params.feasible_score:
                break
        plan, leg, self.k = best
        return plan, leg

    def _start_shift(self, target: np.ndarray, pitch: float, p_now: np.ndarray,
                     pitch_now: float, distance: float) -> None:
        p = self.params
        h = max(float(target[2] - self.foothold[2]), 0.5 * self.h0)
        zmp = max(p.zmp_fraction * p.inset, 1e-3)
        duration = math.sqrt(5.77 * max(distance, 1e-3) * h / (GRAVITY * zmp))
        duration = max(duration, p.min_shift_time, abs(pitch - pitch_now) / 0.5,
                       float(abs(target[2] - p_now[2])) / 0.15)
        # CoM from, pitch from, CoM to, pitch to, start, duration (K.shift_reference)
        self.shift = np.array([*p_now, pitch_now, *target, pitch, self.t, duration],
                              dtype=np.float64)
        self.phase = SHIFT

    def _reference(self, t: float) -> tuple[np.ndarray, float]:
        """Trunk reference (position, pitch) at time t: the shift interpolates the CoM."""
        if self.phase == "":
            return self.ref_pos, self.ref_pitch
        ref, self.ref_vel = np.empty(3), np.empty(3)
        pitch = K.shift_reference(t, self.shift, self.com_correction, self._com_offset, ref,
                                  self.ref_vel)
        return ref, pitch

    # --------------------------------------------------------------------------- swing
    def _start_swing(self, t: float, extra: float = 0.0) -> None:
        p = self.params
        leg = self.swing_leg
        start = self._feet[leg].copy()
        pts = swing_waypoints(self.terrain, self.planner.stairs, start, self.foothold,
                              self.radius, p.clearance, p.lift, p.overshoot, extra)
        v_up = p.lift_speed * self.speed_scale
        v_move = p.move_speed * self.speed_scale
        seg = np.diff(pts, axis=0)
        horizontal = np.hypot(seg[:, 0], seg[:, 1])
        durations = np.maximum(np.maximum(horizontal / v_move, np.abs(seg[:, 2]) / v_up), 0.06)
        self.swing_points = np.ascontiguousarray(pts, dtype=np.float64)
        self.swing_times = t + np.concatenate([[0.0], np.cumsum(durations)])
        self.swing_extra = extra
        self.in_swing[:] = False
        self.in_swing[leg] = True
        self.phase, self.phase_t0 = SWING, t

    def _swing_point(self, t: float) -> np.ndarray:
        out = np.empty(3)
        K.swing_point(t, self.swing_times, self.swing_points, out)
        return out

    def _check_swing(self, t: float) -> None:
        p = self.params
        leg = self.swing_leg
        times = self.swing_times
        above = times[-2]
        mid_move = 0.5 * (times[1] + above)
        foot = self._feet[leg]
        touching = self._force[leg] > self.touch_force
        if touching and (t >= above or (
                math.hypot(foot[0] - self.foothold[0], foot[1] - self.foothold[1])
                < p.touch_radius and foot[2] < self.foothold[2] + 0.5 * self.radius)):
            self._touchdown(t)
            return
        if not self.repeat and t < mid_move:
            if support_margin(self._com, self._feet, leg) < p.abort_margin:
                self._abort_swing(t)
                return
        lifted = foot[2] > self.swing_points[0, 2] + 0.01
        if touching and lifted and t < above and self.retries < p.max_retries:
            self.retries += 1
            self._start_swing(t, self.swing_extra + p.retry_raise)
            return
        if t >= times[-1] + 0.3:
            self._touchdown(t)

    def _abort_swing(self, t: float) -> None:
        """The CoM left the support triangle: put the foot straight down, then replan it."""
        p = self.params
        leg = self.swing_leg
        here = self._swing_point(t)
        ground = float(self.terrain.ground_height(here[0], here[1])) + self.radius
        bottom = ground - p.overshoot
        self.swing_points = np.array([here, here, here, [here[0], here[1], bottom]],
                                     dtype=np.float64)
        duration = max(0.08, (here[2] - bottom) / (p.lift_speed * self.speed_scale))
        self.swing_times = np.array([t - 2e-3, t - 1e-3, t, t + duration])
        self.foothold = np.array([here[0], here[1], ground])
        self.repeat = True
        self.swing_leg = leg
        self.aborts += 1
        self.abort_streak += 1

    def _touchdown(self, t: float) -> None:
        if not self.repeat:
            self.abort_streak = 0
        self.in_swing[:] = False
        self.anchor[self.swing_leg] = self._feet[self.swing_leg]

        self.phase, self.phase_t0 = LOAD, t

