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

All per-leg work is vectorised numpy over the four legs.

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

from locodata.models import RobotSpec
from locodata.sim.experts.base import Expert
from locodata.sim.experts.kinematics import LegKinematics
from locodata.sim.model import CONTROL_DT
from locodata.sim.terrains import Terrain, make_terrain

GRAVITY = 9.81
PAIR_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (world ← body) of a (w, x, y, z) quaternion."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array([
        [1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
        [s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)],
        [s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)],
    ])


def _yaw_pitch_matrix(yaw: float, pitch_up: float) -> np.ndarray:
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch_up), math.sin(pitch_up)
    # Rz(yaw) @ Ry(-pitch_up): nose up for a positive pitch_up.
    return np.array([[cy * cp, -sy, cy * sp], [sy * cp, cy, sy * sp], [-sp, 0.0, cp]])


class TrotExpert(Expert):
    """Periodic trot for flat ground (and, pitched with the terrain, slopes).

    Args:
        robot: the robot to control (its RobotSpec geometry drives the kinematics).
        terrain: the terrain (for the true ground height under footholds and hips).
        period_scale: gait period at L = 0.44 m (s); the period scales with √(L/0.44).
        swing_height: apex height as a fraction of L.
        velocity_filter: time constant of the base velocity filter (s).
    """

    name = "trot"

    def __init__(self, robot: RobotSpec, terrain: Terrain | str | None = None, *,
                 period_scale: float = 0.30, swing_height: float = 0.16,
                 velocity_filter: float = 0.1, ref_lead: float = 0.1,
                 extra_u: float = 0.2, yaw_clip: float = 0.0, heading_gain: float = 1.0,
                 yaw_kp: float = 25.0, yaw_kd: float = 10.0,
                 anchor_follow: float = 1.0) -> None:
        self.anchor_follow = anchor_follow
        self.yaw_kp = yaw_kp
        self.yaw_kd = yaw_kd
        self.heading_gain = heading_gain
        self.ref_lead = ref_lead
        self.yaw_clip = yaw_clip
        self._extra_u = extra_u
        self.period_scale = period_scale
        self.swing_height = swing_height
        self.velocity_filter = velocity_filter
        self.reset(robot, make_terrain(terrain or "flat"))

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "period": round(self.period, 4), "duty": 0.5,
                "swing_height": self.swing_height, "velocity_filter": self.velocity_filter}

    # ------------------------------------------------------------------------------ reset
    def reset(self, robot: RobotSpec, terrain: Terrain, seed: int | None = None) -> None:
        self.robot = robot
        self.terrain = make_terrain(terrain)
        self.legs = LegKinematics(robot)
        leg = robot.leg_length
        self.leg = leg
        self.mass = float(robot.mass)
        self.period = self.period_scale * math.sqrt(leg / 0.44)
        self.t_swing = 0.5 * self.period
        self.t_stance = 0.5 * self.period
        self.h0 = float(robot.nominal_height - robot.foot_radius)
        self.raibert_gain = math.sqrt(self.h0 / GRAVITY)
        self.apex = self.swing_height * leg
        self.max_descent = 0.10 * leg
        self.extra_u = self._extra_u
        self.touch_force = 0.15 * self.mass * GRAVITY / 4.0
        self.kp = np.asarray(robot.kp, dtype=np.float64).reshape(4, 3)
        self.q_default = np.asarray(robot.default_joint_pos, dtype=np.float64)
        self.inv_scale = 1.0 / float(robot.action_scale)
        self.clip_fore = 0.3 * leg
        self.clip_lat = 0.15 * leg
        self.hip_xy = self.legs.nominal_xy
        self.yaw_inertia = self.mass * (robot.base_length**2 + robot.base_width**2) / 12.0
        self.hip_dx = float(np.mean(self.hip_xy[:2, 0]) - np.mean(self.hip_xy[2:, 0]))
        rng = np.random.default_rng([0 if seed is None else int(seed), 0x7207])
        self.phi = float(rng.uniform(0.0, 1.0))
        cycle = np.floor(self.phi - PAIR_OFFSETS)
        psi = self.phi - PAIR_OFFSETS - cycle
        self.last_lift = np.where(psi < 0.5, cycle, cycle - 1.0)
        self.in_swing = np.zeros(4, dtype=bool)
        self.swing_t = np.zeros(4)
        self._initialized = False

    def _initialize(self, feet: np.ndarray, v_world: np.ndarray, yaw: float) -> None:
        self.anchor = feet.copy()
        self.liftoff = feet.copy()
        self.foothold = feet.copy()
        self.v_filt = v_world.copy()
        self.z_ref = float(np.mean(feet[:, 2])) + self.h0
        self.yaw_ref = yaw
        self.heading = yaw
        self.xy_ref = feet[:, :2].mean(0) * 0.0 + np.asarray(self._base0[:2])
        self._initialized = True

    # -------------------------------------------------------------------------------- act
    def act(self, observation: dict[str, np.ndarray],
            privileged: dict[str, np.ndarray]) -> np.ndarray:
        dt = CONTROL_DT
        q = np.asarray(observation["joint_pos"], dtype=np.float64).reshape(4, 3)
        cmd = np.asarray(observation["command"], dtype=np.float64)
        rot = quat_to_matrix(privileged["base_quat"])
        base = np.asarray(privileged["base_pos"], dtype=np.float64)
        v_world = rot @ np.asarray(privileged["base_lin_vel"], dtype=np.float64)
        feet = np.asarray(privileged["foot_pos"], dtype=np.float64).reshape(4, 3)
        force = np.asarray(privileged["foot_force"], dtype=np.float64)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        if not self._initialized:
            self._base0 = base
            self._initialize(feet, v_world, yaw)

        alpha = dt / (self.velocity_filter + dt)
        self.v_filt += alpha * (v_world - self.v_filt)
        p_pred = base + self.v_filt * dt
        yaw_rate = float(rot[2] @ np.asarray(observation["base_ang_vel"], dtype=np.float64))
        yaw_pred = yaw + yaw_rate * dt

        self.heading += cmd[2] * dt
        self._touchdown(feet, force)
        if self.anchor_follow > 0:
            follow = np.where(self.in_swing, 0.0, self.anchor_follow)[:, None]
            self.anchor += follow * (feet - self.anchor)
        self._advance_clock(feet)
        u_end = (self.swing_t + dt) / self.t_swing
        self._plan_footholds(p_pred, yaw_pred, cmd, u_end)
        swing_world = self._swing_points(u_end)

        support_z = np.where(self.in_swing, self.foothold[:, 2], self.anchor[:, 2])
        z_target = float(np.mean(support_z)) + self.h0
        self.z_ref += dt / (0.3 + dt) * (z_target - self.z_ref)
        heading_err = self._heading_error(yaw_pred)
        self.yaw_ref = yaw_pred + float(np.clip(heading_err, -self.yaw_clip, self.yaw_clip))
        rot_ref = _yaw_pitch_matrix(self.yaw_ref, self._terrain_pitch(p_pred, yaw_pred))
        cy, sy = math.cos(self.yaw_ref), math.sin(self.yaw_ref)
        v_cmd = np.array([cy * cmd[0] - sy * cmd[1], sy * cmd[0] + cy * cmd[1]])
        lim = self.ref_lead * self.leg
        self.xy_ref = np.clip(self.xy_ref + v_cmd * dt, p_pred[:2] - lim, p_pred[:2] + lim)
        p_ref = np.array([self.xy_ref[0], self.xy_ref[1], self.z_ref])

        stance_body = (self.anchor - p_ref) @ rot_ref
        swing_body = (swing_world - p_pred) @ rot
        feet_body = np.where(self.in_swing[:, None], swing_body, stance_body)
        q_target = self.legs.inverse(feet_body)

        stance = ~self.in_swing
        n_stance = int(np.count_nonzero(stance))
        if n_stance:
            f_world = np.zeros((4, 3))
            f_world[:, 2] = self.mass * GRAVITY / n_stance
            if n_stance >= 2 and self.yaw_kp > 0:
                r = feet[:, :2] - base[:2]
                r = np.where(stance[:, None], r, 0.0)
                err = self._heading_error(yaw)
                torque = self.yaw_inertia * (self.yaw_kp * err
                                             - self.yaw_kd * (yaw_rate - cmd[2]))
                scale = torque / max(float(np.sum(r * r)), 1e-6)
                f_world[:, 0] = -scale * r[:, 1]
                f_world[:, 1] = scale * r[:, 0]
            f_body = f_world @ rot
            tau = -np.einsum("lij,li->lj", self.legs.jacobian(q), f_body)
            q_target += np.where(stance[:, None], tau / self.kp, 0.0)
        self.swing_t = np.where(self.in_swing, self.swing_t + dt, 0.0)
        return (q_target.reshape(12) - self.q_default) * self.inv_scale

    # ------------------------------------------------------------------------------ gait
    def _touchdown(self, feet: np.ndarray, force: np.ndarray) -> None:
        u = self.swing_t / self.t_swing
        landed = self.in_swing & (((u >= 0.6) & (force > self.touch_force))
                                  | (u >= 1.0 + self.extra_u))
        if landed.any():
            self.in_swing = self.in_swing & ~landed
            self.anchor = np.where(landed[:, None], feet, self.anchor)

    def _advance_clock(self, feet: np.ndarray) -> None:
        phi = self.phi + CONTROL_DT / self.period
        if self.in_swing.any():
            due = self.last_lift + PAIR_OFFSETS + 0.5
            phi = min(phi, float(np.min(due[self.in_swing])) - 1e-6)
        self.phi = max(phi, self.phi)
        cycle = np.floor(self.phi - PAIR_OFFSETS)
        psi = self.phi - PAIR_OFFSETS - cycle
        lift = ~self.in_swing & (psi < 0.5) & (self.last_lift != cycle)
        if lift.any():
            self.in_swing = self.in_swing | lift
            self.last_lift = np.where(lift, cycle, self.last_lift)
            self.swing_t = np.where(lift, psi * self.period, self.swing_t)
            self.liftoff = np.where(lift[:, None], feet, self.liftoff)
            self.foothold = np.where(lift[:, None], feet, self.foothold)

    def _plan_footholds(self, p_pred: np.ndarray, yaw: float, cmd: np.ndarray,
                        u_end: np.ndarray) -> None:
        update = self.in_swing & (u_end < 0.7)
        if not update.any():
            return
        c, s = math.cos(yaw), math.sin(yaw)
        hx, hy = self.hip_xy[:, 0], self.hip_xy[:, 1]
        hip_w = np.stack([p_pred[0] + c * hx - s * hy, p_pred[1] + s * hx + c * hy], 1)
        wz = cmd[2] + float(np.clip(self.heading_gain * self._heading_error(yaw), -0.5, 0.5))
        vx_cmd = cmd[0] - wz * hy
        vy_cmd = cmd[1] + wz * hx
        v_cmd = np.stack([c * vx_cmd - s * vy_cmd, s * vx_cmd + c * vy_cmd], 1)
        v = self.v_filt[:2]
        offset = v_cmd * (0.5 * self.t_stance) + self.raibert_gain * (v - v_cmd)
        fore = np.clip(c * offset[:, 0] + s * offset[:, 1], -self.clip_fore, self.clip_fore)
        lat = np.clip(-s * offset[:, 0] + c * offset[:, 1], -self.clip_lat, self.clip_lat)
        t_left = np.maximum(1.0 - u_end, 0.0)[:, None] * self.t_swing
        target = hip_w + v * t_left + np.stack([c * fore - s * lat, s * fore + c * lat], 1)
        ground = self.terrain.ground_height(target[:, 0], target[:, 1])
        new = np.concatenate([target, (ground + self.robot.foot_radius)[:, None]], 1)
        self.foothold = np.where(update[:, None], new, self.foothold)

    def _heading_error(self, yaw: float) -> float:
        err = (self.heading - yaw + math.pi) % (2 * math.pi) - math.pi
        if abs(err) > 0.3:
            self.heading = yaw + math.copysign(0.3, err)
            err = math.copysign(0.3, err)
        return err

    def _swing_points(self, u: np.ndarray) -> np.ndarray:
        w = _smoothstep((u - 0.15) / 0.7)[:, None]
        xy = self.liftoff[:, :2] + w * (self.foothold[:, :2] - self.liftoff[:, :2])
        z0, z1 = self.liftoff[:, 2], self.foothold[:, 2]
        top = np.maximum(z0, z1) + self.apex
        rise = z0 + (top - z0) * _smoothstep(u / 0.35)
        drop = top + (z1 - top) * _smoothstep((u - 0.7) / 0.3)
        drop = drop - np.clip(u - 1.0, 0.0, self.extra_u) / self.extra_u * self.max_descent
        z = np.where(u < 0.7, rise, drop)
        return np.concatenate([xy, z[:, None]], 1)

    def _terrain_pitch(self, p: np.ndarray, yaw: float) -> float:
        if self.terrain.kind == "flat":
            return 0.0
        c, s = math.cos(yaw), math.sin(yaw)
        half = 0.5 * self.hip_dx
        xs = np.array([p[0] + c * half, p[0] - c * half])
        ys = np.array([p[1] + s * half, p[1] - s * half])
        g = self.terrain.ground_height(xs, ys)
        return math.atan2(float(g[0] - g[1]), self.hip_dx)
