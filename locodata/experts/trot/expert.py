"""The built-in flat-ground trot: a model-based expert for any generated quadruped.

Everything is planned for the END of the 20 ms hold (the target is held for 4 physics steps):
the gait phase, the body reference and the swing points use the base position predicted with
a filtered velocity. The recipe (which walked Go1, Aliengo, Stoch3 and B2 in feasibility
experiments) is:

- trot, diagonal pairs (FL+RR, FR+RL), duty 0.5, period ``0.30·√(L/0.44)`` s (L = thigh+calf);
- kinematic stance: stance feet stay at their touchdown points (world anchors); joint targets
  come from IK with the trunk at the body reference (predicted x, y; height = mean foothold
  + h0 filtered over 0.3 s; level, or pitched with the terrain under the hips; commanded yaw);
- gravity feed-forward ``m·g/n`` per stance foot through ``-Jᵀf``, added to the target as
  ``τ/kp``; no velocity feed-forward;
- touchdown from contact: after 60 % of swing a foot force above ``0.15·m·g/4`` ends the
  swing; without contact the target keeps descending up to ``0.10·L``, then stance is forced;
  the gait clock pauses while a leg due in stance is still swinging;
- Raibert placement ``hip + v·t_left + v_cmd·T_stance/2 + √(h0/g)(v − v_cmd)``, the offset
  clipped to ±0.3·L fore-aft and ±0.15·L lateral, updated until 70 % of swing;
- swing rises to ``0.16·L`` over the first 35 %, moves across from 15 % to 85 %, drops from 70 %.

On stairs (the stairs mode, on by default on ``stairs:<h>``; parameters in
:class:`~locodata.experts.trot.stairs_mode.StairGait`): each swing's foothold moves to the
nearest x where the ground is level from ``foot radius + tread_margins[0]`` behind it to
``foot radius + tread_margins[1]`` ahead and stays in that level band for the rest of the
swing; a swing rises to ``clearance`` above the higher level before it moves across; the trunk
pitch and height follow the ground averaged under the front and rear hips; stance anchors are
held at their touchdown points; the heading and the line through the start point are held;
and the forward command is followed up to 0.5 m/s. Measured in docs/experts.md.

The per-step work for all four legs is one compiled kernel
(:mod:`locodata.experts.trot.kernel`); this class holds the parameters and state.

Example:
    >>> from locodata.sim import LocoEnv
    >>> env = LocoEnv("go1", "flat", command=(1.0, 0, 0), episode_seconds=1.0)
    >>> expert = TrotExpert(env.robot)
    >>> obs, info = env.reset(seed=0); expert.reset(env.robot, env.terrain, seed=0)
    >>> action = expert.act(obs, info["privileged"])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from locodata.experts.base import Expert
from locodata.experts.kinematics import LegKinematics
from locodata.experts.trot import kernel as K
from locodata.experts.trot.stairs_mode import (
    STAIRS_COMMAND_RANGE,
    STAIRS_DEFAULT_NOISE,
    StairGait,
    stairs_mode_default,
)
from locodata.format.models import RobotSpec
from locodata.sim.robot_model import CONTROL_DT
from locodata.sim.terrains import Terrain, make_terrain

GRAVITY = 9.81
#: Options that the stairs mode's StairGait replaces (left out of ``describe()`` there).
STAIRS_REPLACES = ("period_scale", "swing_height", "heading_gain", "yaw_kp", "yaw_kd",
                   "anchor_follow")


class TrotExpert(Expert):
    """Periodic trot for flat ground (and, pitched with the terrain, slopes).

    Args:
        robot: the robot to control (its RobotSpec geometry drives the kinematics).
        terrain: the terrain (for the true ground height under footholds and hips).
        period_scale: gait period at L = 0.44 m (s); the period scales with √(L/0.44).
        swing_height: apex height as a fraction of L.
        velocity_filter: time constant of the base velocity filter (s).
        ref_lead: how far (fraction of L) the stance reference may run ahead of the trunk
            while it advances at the commanded velocity.
        extra_u: swing-time fraction over which an unlanded foot keeps descending (0.10·L).
        yaw_clip: stance yaw twist allowed towards the commanded heading (rad).
        heading_gain: heading error → yaw rate used in foot placement (1/s).
        yaw_kp, yaw_kd: heading PD through tangential stance-foot forces (1/s², 1/s).
        anchor_follow: how much a stance anchor follows its foot each step (1 = re-anchor).
        balance: weight shares of the stance feet from equal (0) to balancing the CoM (1).
        speed_ki: integral gain (1/s) on the speed error, added to the command the gait uses
            (bounded to 30 % of the command + 0.05 m/s).
        stairs: stairs mode; None: on stairs and on ramps of 10° or more
            (:func:`~locodata.experts.trot.stairs_mode.stairs_mode_default`). In stairs mode
            ``stair_gait`` replaces ``period_scale``, ``swing_height`` (its ``clearance``),
            ``heading_gain``, ``yaw_kp``, ``yaw_kd``, ``anchor_follow`` and the 0.3 s height
            filter.
        stair_gait: the stairs-mode parameters (a StairGait or a dict of its fields).
    """

    name = "trot"
    default_noise = 0.2  # the reference pipeline's DART sigma

    def __init__(self, robot: RobotSpec, terrain: Terrain | str | None = None, *,
                 period_scale: float = 0.30, swing_height: float = 0.16,
                 velocity_filter: float = 0.1, ref_lead: float = 0.1, extra_u: float = 0.2,
                 yaw_clip: float = 0.0, heading_gain: float = 1.0, yaw_kp: float = 25.0,
                 yaw_kd: float = 10.0, anchor_follow: float = 1.0, balance: float = 1.0,
                 speed_ki: float = 1.0, stairs: bool | None = None,
                 stair_gait: StairGait | dict[str, Any] | None = None) -> None:
        self.stair_gait = StairGait.from_options(stair_gait)
        self.options = dict(period_scale=period_scale, swing_height=swing_height,
                            velocity_filter=velocity_filter, ref_lead=ref_lead, extra_u=extra_u,
                            yaw_clip=yaw_clip, heading_gain=heading_gain, yaw_kp=yaw_kp,
                            yaw_kd=yaw_kd, anchor_follow=anchor_follow, balance=balance,
                            speed_ki=speed_ki, stairs=stairs)
        self.reset(robot, make_terrain(terrain or "flat"))

    def describe(self) -> dict[str, Any]:
        out = {"name": self.name, "period": round(self.period, 4), "duty": 0.5,
               **{k: v for k, v in self.options.items() if k != "stairs"}}
        if self.stairs_mode:
            for key in STAIRS_REPLACES:
                out.pop(key)
            out["stairs"] = True
            out["stair_gait"] = self.stair_gait.as_dict()
        return out

    @property
    def in_swing(self) -> np.ndarray:
        """Which legs are swinging (FL, FR, RL, RR)."""
        return self.legs[:, K.L_SWING] > 0.0

    @property
    def phase(self) -> float:
        """Gait clock (cycles, unwrapped)."""
        return float(self.scalars[K.S_PHI])

    # ------------------------------------------------------------------------------ reset
    def reset(self, robot: RobotSpec, terrain: Terrain, seed: int | None = None) -> None:
        o = self.options
        self.robot = robot
        self.terrain = make_terrain(terrain)
        kin = LegKinematics(robot)
        leg = robot.leg_length
        stairs = o["stairs"]
        self.stairs_mode = bool(stairs_mode_default(self.terrain) if stairs is None else stairs)
        self.mode = "stairs" if self.stairs_mode else ""
        scale = self.stair_gait.period_scale if self.stairs_mode else o["period_scale"]
        self.period = scale * math.sqrt(leg / 0.44)
        mass = float(robot.mass)
        h0 = float(robot.nominal_height - robot.foot_radius)
        p = np.zeros(K.N_PARAMS)
        p[K.P_DT] = CONTROL_DT
        p[K.P_PERIOD] = self.period
        p[K.P_T_SWING] = p[K.P_T_STANCE] = 0.5 * self.period
        p[K.P_H0] = h0
        p[K.P_RAIBERT] = math.sqrt(h0 / GRAVITY)
        p[K.P_APEX] = o["swing_height"] * leg
        p[K.P_MAX_DESCENT] = 0.10 * leg
        p[K.P_EXTRA_U] = o["extra_u"]
        p[K.P_TOUCH_FORCE] = 0.15 * mass * GRAVITY / 4.0
        p[K.P_INV_SCALE] = 1.0 / float(robot.action_scale)
        p[K.P_CLIP_FORE] = 0.3 * leg
        p[K.P_CLIP_LAT] = 0.15 * leg
        p[K.P_MASS] = mass
        p[K.P_V_FILTER] = o["velocity_filter"]
        p[K.P_REF_LEAD] = o["ref_lead"] * leg
        p[K.P_YAW_CLIP] = o["yaw_clip"]
        p[K.P_HEADING_GAIN] = o["heading_gain"]
        p[K.P_YAW_KP] = o["yaw_kp"]
        p[K.P_YAW_KD] = o["yaw_kd"]
        p[K.P_YAW_INERTIA] = mass * (robot.base_length**2 + robot.base_width**2) / 12.0
        p[K.P_ANCHOR_FOLLOW] = o["anchor_follow"]
        p[K.P_L1], p[K.P_L2] = kin.l1, kin.l2
        p[K.P_FOOT_RADIUS] = robot.foot_radius
        p[K.P_HIP_DX] = float(np.mean(kin.nominal_xy[:2, 0]) - np.mean(kin.nominal_xy[2:, 0]))
        p[K.P_REACH_MIN], p[K.P_REACH_MAX] = kin.reach_min, kin.reach_max
        p[K.P_HEIGHT_FILTER] = 0.3
        p[K.P_BALANCE] = o["balance"]
        p[K.P_SPEED_KI] = o["speed_ki"]
        # on stairs σ 0.05; on ramps the stairs mode keeps the trot's σ 0.2
        on_stairs = self.stairs_mode and self.terrain.kind == "stairs"
        self.default_noise = STAIRS_DEFAULT_NOISE if on_stairs else type(self).default_noise
        self.command_range = STAIRS_COMMAND_RANGE if self.stairs_mode else None
        if self.stairs_mode:
            self._set_stairs(p, robot)
        self.params = p
        self._geometry = (kin.hip, kin.lateral, np.ascontiguousarray(kin.nominal_xy),
                          np.asarray(robot.kp, dtype=np.float64),
                          np.asarray(robot.default_joint_pos, dtype=np.float64))
        self._terrain_args = self.terrain.kernel_args()
        rng = np.random.default_rng([0 if seed is None else int(seed), 0x7207])
        phi = float(rng.uniform(0.0, 1.0))
        self.scalars = np.zeros(K.N_SCALARS)
        self.scalars[K.S_PHI] = phi
        self.legs = np.zeros((4, K.LEG_STATE))
        self.legs[:, K.L_BAND_LO] = K.NO_BAND
        cycle = np.floor(phi - K.PAIR_OFFSETS)
        psi = phi - K.PAIR_OFFSETS - cycle
        # legs whose swing window is open at the start wait for their next cycle
        self.legs[:, K.L_LAST_LIFT] = np.where(psi < 0.5, cycle, cycle - 1.0)
        self._action = np.zeros(12)

    def _set_stairs(self, p: np.ndarray, robot: RobotSpec) -> None:
        gait = self.stair_gait
        p[K.P_STAIRS] = 1.0
        p[K.P_MARGIN_BACK] = robot.foot_radius + gait.tread_margins[0]
        p[K.P_MARGIN_FRONT] = robot.foot_radius + gait.tread_margins[1]
        p[K.P_LIFT_FIRST] = gait.lift_first
        p[K.P_STAIR_CLEARANCE] = gait.clearance
        p[K.P_REAR_CLEARANCE] = gait.rear_clearance
        p[K.P_PITCH_WINDOW] = gait.pitch_window
        p[K.P_HEIGHT_FILTER] = gait.height_filter
        p[K.P_ANCHOR_FOLLOW] = gait.anchor_follow
        p[K.P_LATERAL_GAIN] = gait.lateral_gain
        p[K.P_YAW_KP] = gait.yaw_kp
        p[K.P_YAW_KD] = gait.yaw_kd
        p[K.P_HEADING_GAIN] = gait.heading_gain
        p[K.P_MAX_SPEED] = STAIRS_COMMAND_RANGE[1]

    # -------------------------------------------------------------------------------- act
    def act(self, observation: dict[str, np.ndarray],
            privileged: dict[str, np.ndarray]) -> np.ndarray:
        action = np.empty(12)
        frame = privileged.get("frame")
        if frame is not None:
            K.trot_step_frame(self.params, *self._geometry, *self._terrain_args, frame,
                              self.scalars, self.legs, action)
            return action
        K.trot_step(self.params, *self._geometry, *self._terrain_args,
                    observation["joint_pos"], observation["command"], privileged["base_quat"],
                    privileged["base_pos"], privileged["base_lin_vel"],
                    observation["base_ang_vel"], privileged["foot_pos"],
                    privileged["foot_force"], privileged.get("com_pos", privileged["base_pos"]),
                    self.scalars, self.legs, action)
        return action
