"""Predictive choice of the crawl's next leg step: MuJoCo rollouts from the privileged state.

The rule planner (:mod:`~locodata.experts.crawl.plan`) proposes one leg step; around it
:func:`candidate_plans` lists a few alternatives (the other footholds the planner scored,
the nominal step with the trunk pitched up or raised). :class:`RolloutPredictor` simulates
the expert itself (a :meth:`~locodata.experts.crawl.expert.StairsExpert.clone`, planning its
later steps by the rule) from the current state, reconstructed from the observation and the
privileged signals, for ``predict_steps`` leg steps in a private copy of the model. The
nominal step is kept when its rollout neither falls, nor touches the terrain with a thigh,
calf or hip, nor rolls more than ``MAX_ROLL_DEG``; otherwise every candidate is rolled out
and the cheapest is taken (a fall costs most, then leg-terrain contact time, roll and
missing progress). Everything is deterministic: the same state gives the same rollouts.

Example:
    >>> from locodata.sim import LocoEnv
    >>> from locodata.experts import make_expert
    >>> env = LocoEnv("go1", "stairs:0.17", episode_seconds=1.0)
    >>> expert = make_expert("stairs", env.robot, env.terrain, predict=True)
    >>> obs, info = env.reset(seed=0); expert.reset(env.robot, env.terrain, seed=0)
    >>> action = expert.act(obs, info["privileged"])
"""

from __future__ import annotations

import math
import os
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from locodata.experts.crawl.plan import StepPlan
from locodata.format.models import RobotSpec
from locodata.sim.env import LocoEnv
from locodata.sim.kernels import njit
from locodata.sim.terrains import Terrain

if TYPE_CHECKING:
    from locodata.experts.crawl.expert import StairsExpert

_DEBUG = bool(os.environ.get("CRAWL_DEBUG"))
MAX_ROLL_DEG = 10.0
FALL_COST = 1000.0


def candidate_plans(nominal: StepPlan, options: list[StepPlan], params: Any,
                    leg_length: float) -> list[StepPlan]:
    """The nominal step first, then the planner's other footholds, then the nominal step
    pitched up by each of ``params.predict_pitch`` (deg) and raised by each of
    ``params.predict_height`` (leg lengths)."""
    out = [nominal]
    for p in options:
        if all(float(np.abs(p.foothold - q.foothold).max()) > 1e-3 for q in out):
            out.append(p)
    for dp in params.predict_pitch:
        out.append(replace(nominal, pitch=nominal.pitch + math.radians(dp)))
    for dz in params.predict_height:
        out.append(replace(nominal, z=nominal.z + dz * leg_length))
    return out


class LegContact:
    """Whether a thigh, calf or hip of the robot touches the terrain in an env's current
    contacts (feet and trunk excluded)."""

    def __init__(self, env: Any) -> None:
        m = env.model
        robot_geoms = np.asarray(m.geom_contype) == 2
        robot_geoms[env.info.foot_geoms] = False
        robot_geoms[np.flatnonzero(np.asarray(m.geom_bodyid) == env.info.trunk_body)] = False
        self.leg_geom = robot_geoms
        self.ground_geom = np.asarray(m.geom_bodyid) == 0

    def touching(self, data: Any) -> bool:
        if not data.ncon:
            return False
        return _leg_touches_ground(data.contact.geom, self.leg_geom, self.ground_geom)


@njit
def _leg_touches_ground(pairs: np.ndarray, leg: np.ndarray, ground: np.ndarray) -> bool:
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        if (leg[a] and ground[b]) or (leg[b] and ground[a]):
            return True
    return False


class RolloutPredictor:
    """Rolls out candidate leg steps of a crawl expert in a private copy of its world.

    Args:
        robot: the robot.
        terrain: the terrain.
        params: the expert's :class:`~locodata.experts.crawl.params.CrawlParams`.
    """

    def __init__(self, robot: RobotSpec, terrain: Terrain, params: Any) -> None:
        import mujoco  # noqa: PLC0415 - mujoco (the sim extra)


        self._mj = mujoco
        self.params = params
        self.key = (robot.id, terrain.name)
        self.env = LocoEnv(robot, terrain, episode_seconds=1e5, randomize_start=False,
                           terminate_on_success=True)
        self.env.reset(seed=0)
        self.contact = LegContact(self.env)
        self.rollouts = 0
        self.rollout_steps = 0

    # ------------------------------------------------------------------------------ state
    def _set_state(self, observation: dict[str, np.ndarray],
                   privileged: dict[str, np.ndarray]) -> None:
        """Restart the private env from the state the signals describe (trunk pose and
        velocity from the privileged signals, joints from the observation)."""
        env, info = self.env, self.env.info
        qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
        quat = np.asarray(privileged["base_quat"], dtype=np.float64)
        qpos[info.root_qpos : info.root_qpos + 3] = privileged["base_pos"]
        qpos[info.root_qpos + 3 : info.root_qpos + 7] = quat / np.linalg.norm(quat)
        qpos[info.qpos_adr] = observation["joint_pos"]
        rot = np.empty(9)
        self._mj.mju_quat2Mat(rot, qpos[info.root_qpos + 3 : info.root_qpos + 7])
        qvel[info.root_dof : info.root_dof + 3] = rot.reshape(3, 3) @ privileged["base_lin_vel"]
        qvel[info.root_dof + 3 : info.root_dof + 6] = observation["base_ang_vel"]
        qvel[info.dof_adr] = observation["joint_vel"]
        env.reset_to_state(qpos, qvel)

    # ---------------------------------------------------------------------------- rollout
    def rollout(self, expert: StairsExpert, plan: StepPlan, leg: int, com_now: np.ndarray,
                pitch_now: float) -> tuple[float, bool]:
        """(cost, acceptable) of starting leg step ``plan`` now."""
        p = self.params
        sim = expert.clone()
        sim.apply_plan(plan, leg, com_now, pitch_now)
        stop_at = sim.plans_made + p.predict_steps - 1
        aborts = sim.aborts
        observation, privileged = expert._last
        self._set_state(observation, privileged)
        d = self.env.data
        x0 = float(privileged["base_pos"][0])
        action = sim._command()
        horizon = int(round(p.predict_seconds / self.env.dt))
        contact_steps, max_roll, fell, steps = 0, 0.0, False, 0
        while steps < horizon:
            steps += 1
            observation, _, terminated, _, info = self.env.step(action)
            privileged = info["privileged"]
            contact_steps += self.contact.touching(d)
            max_roll = max(max_roll, abs(float(observation["projected_gravity"][1])))
            if terminated:
                fell = self.env.termination in ("fall", "off_course")
                break
            action = sim.act(observation, privileged)
            if sim.plans_made > stop_at:
                break
        self.rollouts += 1
        self.rollout_steps += steps
        roll = math.degrees(math.asin(min(max_roll, 1.0)))
        progress = float(privileged["base_pos"][0]) - x0
        aborts = sim.aborts - aborts
        cost = (FALL_COST * fell + 10.0 * (horizon - steps) * fell / horizon
                + 5.0 * contact_steps * self.env.dt + 5.0 * aborts + roll / 10.0
                - progress / max(expert.leg, 1e-9))
        ok = (not fell and aborts == 0 and roll < MAX_ROLL_DEG
              and progress > 0.0)
        if _DEBUG:
            print(f"    rollout x={plan.foothold[0]:.3f} pitch={math.degrees(plan.pitch):.1f} "
                  f"z={plan.z:.3f} fell={fell} contact={contact_steps} roll={roll:.1f} "
                  f"aborts={aborts} progress={progress:.3f} steps={steps}")
        return cost, ok

    def choose(self, expert: StairsExpert, options: list[StepPlan], leg: int,
               com_now: np.ndarray, pitch_now: float) -> StepPlan:
        """The nominal option if its rollout is acceptable, else the cheapest option."""
        costs = []
        for i, plan in enumerate(options):
            cost, ok = self.rollout(expert, plan, leg, com_now, pitch_now)
            if i == 0 and ok:
                return plan
            costs.append(cost)
        if _DEBUG:
            print(f"  predict t={expert.t:.2f} leg={leg} costs", np.round(costs, 2),
                  "x", [round(float(o.foothold[0]), 3) for o in options])
        return options[int(np.argmin(costs))]
