"""LocoEnv: one gymnasium env for collection, evaluation and RL on any robot and terrain.

Control runs at 50 Hz: each :meth:`LocoEnv.step` holds the joint target for 4 physics steps of
5 ms. The action follows the format's convention, ``q_target = q_default + action_scale ·
action``, and the observation is a dict of the format's raw signals (``joint_pos``,
``joint_vel``, ``projected_gravity``, ``base_ang_vel``, ``command``), float32, so any layout
(e.g. groq57) can be built from it. Privileged signals (the dataset's optional privileged
features plus ``foot_force``, ``com_pos``, and ``frame``: everything in one float32 vector) are
in ``info["privileged"]``; ``info["action_applied"]`` is the action actually applied (the given
one plus DART noise when ``action_noise > 0``). :meth:`LocoEnv.snapshot` / :meth:`LocoEnv.restore`
save and rewind the whole state (physics and episode bookkeeping) bit-exactly;
:meth:`LocoEnv.reset_to_state` starts the episode's bookkeeping afresh from a given physical state
(e.g. one reconstructed from privileged signals, for model-predictive rollouts).

Example:
    >>> from locodata.sim import LocoEnv
    >>> env = LocoEnv("go1", "flat", command=(0.5, 0.0, 0.0), episode_seconds=2.0)
    >>> obs, info = env.reset(seed=0)
    >>> obs["joint_pos"].shape, env.dt
    ((12,), 0.02)
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(12))
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from locodata import robots as registry
from locodata.errors import LocoDataError, require
from locodata.format.features import ACTION_CLIP, resolve_scan_grid
from locodata.format.models import RobotSpec, ScanGrid
from locodata.format.terrain import TerrainSpec
from locodata.sim.height_scan import HeightScanner
from locodata.sim.kernels import (
    A_HEIGHT,
    A_N,
    A_REWARD,
    A_SUM_VX,
    A_SUM_WZ,
    A_TRUNK_TOUCH,
    A_UPRIGHT,
    AUX_WIDTH,
    FRAME_WIDTH,
    O_BASE_POS,
    O_BASE_QUAT,
    apply_action,
    observe,
)
from locodata.sim.pushes import PushConfig
from locodata.sim.robot_model import CONTROL_DT, DECIMATION, build_model, standing_qpos
from locodata.sim.terrains import WIDTH as COURSE_WIDTH
from locodata.sim.terrains import Terrain, check_feasible, make_terrain

OBS_KEYS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")
PRIVILEGED_KEYS = ("base_lin_vel", "base_pos", "base_quat", "foot_contact",
                   "foot_ground_height", "foot_pos", "joint_torque")
ACTION_BOUND = ACTION_CLIP
MAX_TILT_DEG = 60.0
MIN_HEIGHT_FRACTION = 0.4
SPEED_WARMUP_S = 1.0


@dataclass(frozen=True)
class EnvSnapshot:
    """A :class:`LocoEnv`'s full state, taken by :meth:`LocoEnv.snapshot`.

    ``physics`` is MuJoCo's whole integration state (``mj_getState`` with
    ``mjSTATE_INTEGRATION``: time, qpos, qvel, ctrl, applied forces, solver warm start...); the
    other fields are the env's episode bookkeeping. Arrays are private copies.
    """

    robot_id: str
    terrain: str
    physics: np.ndarray
    steps: int
    aux: np.ndarray
    last_frame: np.ndarray
    success: bool
    termination: str | None
    command: np.ndarray
    episode_seed: int
    perturbation: dict[str, Any]
    pushes: tuple[tuple[int, int, np.ndarray], ...]
    noise: np.ndarray
    noise_rng_state: dict[str, Any]


class LocoEnv(gym.Env):
    """A quadruped on a terrain, controlled at 50 Hz with PD joint targets.

    Args:
        robot: a RobotSpec or registered id.
        terrain: terrain string (``flat``, ``stairs:0.13``, ``slope:25``, ``rough-slope:40``),
            TerrainSpec or :class:`~locodata.sim.terrains.Terrain`.
        command: velocity command (vx, vy, wz) in the trunk's heading frame.
        episode_seconds: time limit (the episode is truncated after it).
        action_noise: DART noise std added to every action before it is applied.
        pushes: False, True (default :class:`PushConfig`) or a PushConfig.
        terminate_on_success: end the episode once the goal is reached (default: True on
            stairs and slopes; flat ground has no goal).
        randomize_start: draw the start offset (x up to one tread / 0.3 m, y ±5 cm, yaw ±0.05
            rad) from the episode seed; False starts at the origin.
        speed_tolerance: flat success needs the mean forward speed within this fraction of
            the command (or 0.1 m/s for slow commands).
        height_scan: add a ``height_scan`` observation (terrain heights around the robot, see
            :mod:`locodata.sim.height_scan`): True for the default grid, or a ScanGrid.

    After :meth:`reset`, ``episode_seed``, ``perturbation`` (noise and the push schedule,
    stored with each collected episode), ``success`` and ``termination`` describe the episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        robot: RobotSpec | str = "go1",
        terrain: Terrain | TerrainSpec | str = "flat",
        *,
        command: Sequence[float] = (1.0, 0.0, 0.0),
        episode_seconds: float = 20.0,
        action_noise: float = 0.0,
        pushes: bool | PushConfig = False,
        terminate_on_success: bool | None = None,
        randomize_start: bool = True,
        speed_tolerance: float = 0.25,
        height_scan: bool | ScanGrid | None = None,
        render_mode: str | None = None,
    ) -> None:
        self._mj = require("mujoco", "sim")
        self.robot = robot if isinstance(robot, RobotSpec) else registry.get(robot)
        self.terrain = make_terrain(terrain)
        check_feasible(self.terrain, self.robot)
        self.model, self.info = build_model(self.robot, self.terrain)
        self.data = self._mj.MjData(self.model)
        self.command = np.asarray(command, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(self.command)):
            raise LocoDataError(f"LocoEnv: command must be 3 finite numbers, got {command}")
        if episode_seconds <= 0:
            raise LocoDataError(f"LocoEnv: episode_seconds must be positive, got {episode_seconds}")
        self.episode_seconds = float(episode_seconds)
        self.max_steps = int(round(self.episode_seconds / CONTROL_DT))
        self.action_noise = float(action_noise)
        self.push_config = PushConfig() if pushes is True else (pushes or None)
        self.terminate_on_success = (self.terrain.goal_x is not None
                                     if terminate_on_success is None else terminate_on_success)
        self.randomize_start = randomize_start
        self.speed_tolerance = speed_tolerance
        self.render_mode = render_mode
        self._renderer = None

        r = self.robot
        self.q_default = np.asarray(r.default_joint_pos, dtype=np.float64)
        self.action_scale = float(r.action_scale)
        self.total_mass = float(np.sum(self.model.body_mass))
        self.contact_threshold = 0.02 * self.total_mass * 9.81
        self.dt = CONTROL_DT
        self.decimation = DECIMATION
        box = gym.spaces.Box
        self.observation_space = gym.spaces.Dict({
            "joint_pos": box(-np.inf, np.inf, (12,), np.float32),
            "joint_vel": box(-np.inf, np.inf, (12,), np.float32),
            "projected_gravity": box(-1.0, 1.0, (3,), np.float32),
            "base_ang_vel": box(-np.inf, np.inf, (3,), np.float32),
            "command": box(-np.inf, np.inf, (3,), np.float32),
        })
        grid = resolve_scan_grid(height_scan)
        self.scanner = HeightScanner(grid, self.terrain) if grid is not None else None
        if self.scanner is not None:
            self.observation_space["height_scan"] = box(-np.inf, np.inf, (grid.count,),
                                                        np.float32)
        self.action_space = box(-ACTION_BOUND, ACTION_BOUND, (12,), np.float32)
        self._cos_tilt = math.cos(math.radians(MAX_TILT_DEG))
        self._aux = np.zeros(AUX_WIDTH)
        self._zero_noise = np.zeros(12)
        self._min_height = MIN_HEIGHT_FRACTION * self.robot.nominal_height
        d, i = self.data, self.info
        # MjData arrays are views of buffers that stay in place: fetch them once.
        self._views = (d.qpos, d.qvel, d.xmat, d.geom_xpos, d.sensordata, d.actuator_force,
                       d.subtree_com)
        self._indices = (i.qpos_adr, i.dof_adr, i.root_qpos, i.root_dof, i.trunk_body,
                         i.foot_geoms, i.foot_touch_adr, i.trunk_touch_adr, i.actuator_ids)
        self._ctrl = d.ctrl
        self._terrain_args = self.terrain.kernel_args()
        self.last_frame = np.zeros(FRAME_WIDTH, np.float32)
        self.last_scan = np.zeros(grid.count if grid is not None else 0, np.float32)
        self.episode_seed: int | None = None
        self.perturbation: dict[str, Any] = {}
        self._pushes: list[tuple[int, int, np.ndarray]] = []
        self._steps = 0
        self.success = False
        self.termination: str | None = None

    # ------------------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; the same seed gives the same start state, pushes and noise.

        ``options`` may hold ``start_x``, ``start_y``, ``start_yaw`` (override the draw) and
        ``command`` (a new (vx, vy, wz)).
        """
        super().reset(seed=seed)
        options = options or {}
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self.episode_seed = int(seed)
        init_ss, noise_ss, push_ss = np.random.SeedSequence([self.episode_seed, 0x10C0]).spawn(3)
        init_rng = np.random.default_rng(init_ss)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._noise = np.zeros((0, 12))
        if "command" in options:
            self.command = np.asarray(options["command"], dtype=np.float64).reshape(3)
        span = float(self.terrain.spec.params.get("tread", 0.3))
        draw = init_rng.uniform([0.0, -0.05, -0.05], [span, 0.05, 0.05])
        if not self.randomize_start:
            draw[:] = 0.0
        x = float(options.get("start_x", draw[0]))
        y = float(options.get("start_y", draw[1]))
        yaw = float(options.get("start_yaw", draw[2]))

        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        d.qpos[:] = standing_qpos(m, self.info, x=x, y=y, yaw=yaw)
        d.ctrl[self.info.actuator_ids] = self.q_default
        mj.mj_forward(m, d)
        self._steps = 0
        self.success = False
        self.termination = None
        self._aux[:] = 0.0
        self._pushes = self._draw_pushes(np.random.default_rng(push_ss))
        self.perturbation = {
            "action_noise_std": self.action_noise,
            "pushes": [{"step": s, "steps": n, "force": f.round(4).tolist()}
                       for s, n, f in self._pushes],
            "start": {"x": round(x, 6), "y": round(y, 6), "yaw": round(yaw, 6)},
        }
        obs, priv = self._observe()
        return obs, {"privileged": priv, "seed": self.episode_seed,
                     "perturbation": self.perturbation}

    def _draw_pushes(self, rng: np.random.Generator) -> list[tuple[int, int, np.ndarray]]:
        if self.push_config is None:
            return []
        return self.push_config.schedule(rng, episode_seconds=self.episode_seconds,
                                         mass=self.total_mass, control_dt=CONTROL_DT)

    # ------------------------------------------------------------------------------- step
    def step(self, action):
        """Apply an action for 20 ms; returns (obs, reward, terminated, truncated, info)."""
        if self.episode_seed is None:
            raise LocoDataError("LocoEnv.step called before reset")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (12,):
            a = a.reshape(12)
        noise = self._zero_noise if self.action_noise <= 0 else self._noise_at(self._steps)
        # Applied exactly as stored (float32), so replaying a dataset reproduces the episode.
        applied = np.empty(12, np.float32)
        d = self.data
        if not apply_action(a, noise, ACTION_BOUND, self.q_default, self.action_scale,
                            self.info.actuator_ids, self._ctrl, applied):
            raise LocoDataError(f"LocoEnv.step: action has non-finite values at step {self._steps}")
        self._apply_push()
        self._mj.mj_step(self.model, d, nstep=DECIMATION)
        self._mj.mj_kinematics(self.model, d)
        self._mj.mj_comPos(self.model, d)
        self._steps += 1
        obs, priv = self._observe()
        terminated, reason = self._check_termination(priv)
        truncated = not terminated and self._steps >= self.max_steps
        if truncated:
            reason = "time_limit"
            if self.terrain.goal_x is None:
                self.success = self._speed_tracked()
        if terminated or truncated:
            self.termination = reason
        reward = float(self._aux[A_REWARD])
        if terminated and reason == "fall":
            reward -= 10.0
        info = {"privileged": priv, "action_applied": applied,
                "time": self._steps * CONTROL_DT, "success": self.success,
                "termination": self.termination}
        return obs, reward, terminated, truncated, info

    def _noise_at(self, step: int) -> np.ndarray:
        # drawn in blocks of an episode's length: the same seed gives the same noise sequence
        if step >= self._noise.shape[0]:
            block = self._noise_rng.normal(0.0, self.action_noise, (self.max_steps, 12))
            self._noise = np.concatenate([self._noise, block])
        return self._noise[step]

    def _apply_push(self) -> None:
        if not self._pushes:
            return
        force = np.zeros(3)
        for start, n, f in self._pushes:
            if start <= self._steps < start + n:
                force = f
        self.data.xfrc_applied[self.info.trunk_body, :3] = force

    # ------------------------------------------------------------------------ observation
    @property
    def steps(self) -> int:
        """Control steps taken since the reset (or since the restored snapshot's reset)."""
        return self._steps

    def observation(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(observation, privileged) of the current step, as the last ``reset``/``step`` (or the
        restored snapshot) returned them."""
        obs, priv = self._split(self.last_frame.copy())
        if self.scanner is not None:
            obs["height_scan"] = self.last_scan.copy()
        return obs, priv

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        f = np.empty(FRAME_WIDTH, np.float32)
        observe(*self._views, *self._indices, self.command, self.contact_threshold,
                self._steps * CONTROL_DT >= SPEED_WARMUP_S, *self._terrain_args, f, self._aux)
        self.last_frame = f
        obs, priv = self._split(f)
        if self.scanner is not None:
            self.last_scan = self._scan(f)
            obs["height_scan"] = self.last_scan
        return obs, priv

    def _scan(self, f: np.ndarray) -> np.ndarray:
        return self.scanner.scan(f[O_BASE_POS:O_BASE_POS + 3], f[O_BASE_QUAT:O_BASE_QUAT + 4])

    @staticmethod
    def _split(f: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        obs = {"joint_pos": f[0:12], "joint_vel": f[12:24], "projected_gravity": f[24:27],
               "base_ang_vel": f[27:30], "command": f[30:33]}
        priv = {"base_lin_vel": f[33:36], "base_pos": f[36:39], "base_quat": f[39:43],
                "foot_contact": f[43:47], "foot_ground_height": f[47:51], "foot_pos": f[51:63],
                "joint_torque": f[63:75], "foot_force": f[75:79], "com_pos": f[79:82],
                "frame": f}
        return obs, priv

    # ------------------------------------------------------------------------ termination
    def _check_termination(self, priv: dict[str, np.ndarray]) -> tuple[bool, str | None]:
        aux = self._aux
        if (aux[A_TRUNK_TOUCH] > 0.0 or aux[A_UPRIGHT] < self._cos_tilt
                or aux[A_HEIGHT] < self._min_height):
            self.success = False
            return True, "fall"
        if self.terrain.goal_x is not None:
            if abs(float(priv["base_pos"][1])) > 0.5 * COURSE_WIDTH:
                # the trunk left the staircase or ramp: walking past it is not climbing it
                self.success = False
                return True, "off_course"
            feet = priv["foot_pos"]
            if self.terrain.reached_goal(feet[0::3], feet[2::3], self.robot.foot_radius):
                self.success = True
                if self.terminate_on_success:
                    return True, "success"
        return False, None

    @property
    def mean_velocity(self) -> np.ndarray:
        """Mean (vx, vy, wz) in the heading frame since the 1 s warm-up (zeros before)."""
        aux = self._aux
        return aux[A_SUM_VX : A_SUM_WZ + 1] / max(aux[A_N], 1.0)

    def _speed_tracked(self) -> bool:
        if self._aux[A_N] == 0:
            return False
        target = float(self.command[0])
        err = abs(float(self.mean_velocity[0]) - target)
        return err <= max(0.1, self.speed_tolerance * abs(target))

    # ------------------------------------------------------------------------------ state
    def snapshot(self) -> EnvSnapshot:
        """The env's full state, so that :meth:`restore` continues exactly from here.

        Example:
            >>> env = LocoEnv("go1", "flat", episode_seconds=2.0)
            >>> _ = env.reset(seed=0)
            >>> snap = env.snapshot()
            >>> first = env.step(np.zeros(12))[0]["joint_pos"]
            >>> env.restore(snap)
            >>> bool(np.array_equal(env.step(np.zeros(12))[0]["joint_pos"], first))
            True
        """
        if self.episode_seed is None:
            raise LocoDataError("LocoEnv.snapshot called before reset")
        mj = self._mj
        physics = np.empty(mj.mj_stateSize(self.model, mj.mjtState.mjSTATE_INTEGRATION))
        mj.mj_getState(self.model, self.data, physics, mj.mjtState.mjSTATE_INTEGRATION)
        return EnvSnapshot(
            robot_id=self.robot.id, terrain=self.terrain.name, physics=physics,
            steps=self._steps, aux=self._aux.copy(), last_frame=self.last_frame.copy(),
            success=self.success, termination=self.termination, command=self.command.copy(),
            episode_seed=self.episode_seed, perturbation=copy.deepcopy(self.perturbation),
            pushes=tuple((s, n, f.copy()) for s, n, f in self._pushes),
            noise=self._noise.copy(),
            noise_rng_state=copy.deepcopy(self._noise_rng.bit_generator.state))

    def restore(self, snapshot: EnvSnapshot) -> None:
        """Return to a :meth:`snapshot` of this env (or of one with the same robot and terrain):
        the following steps reproduce, bit for bit, the ones that followed the snapshot.

        ``data``'s derived quantities (positions, contacts, sensors) are recomputed for the
        restored state by ``mj_forward``.
        """
        mj = self._mj
        size = mj.mj_stateSize(self.model, mj.mjtState.mjSTATE_INTEGRATION)
        if (snapshot.robot_id, snapshot.terrain) != (self.robot.id, self.terrain.name) \
                or snapshot.physics.shape != (size,):
            raise LocoDataError(
                f"LocoEnv.restore: snapshot of {snapshot.robot_id} on {snapshot.terrain} does "
                f"not fit this env ({self.robot.id} on {self.terrain.name})")
        mj.mj_setState(self.model, self.data, snapshot.physics, mj.mjtState.mjSTATE_INTEGRATION)
        mj.mj_forward(self.model, self.data)
        self._steps = snapshot.steps
        self._aux[:] = snapshot.aux
        self.last_frame = snapshot.last_frame.copy()
        if self.scanner is not None:
            self.last_scan = self._scan(self.last_frame)
        self.success = snapshot.success
        self.termination = snapshot.termination
        self.command = snapshot.command.copy()
        self.episode_seed = snapshot.episode_seed
        self.perturbation = copy.deepcopy(snapshot.perturbation)
        self._pushes = [(s, n, f.copy()) for s, n, f in snapshot.pushes]
        self._noise = snapshot.noise.copy()
        self._noise_rng = np.random.default_rng()
        self._noise_rng.bit_generator.state = copy.deepcopy(snapshot.noise_rng_state)

    def reset_to_state(self, qpos: np.ndarray, qvel: np.ndarray):
        """Put the model in the physical state (qpos, qvel) and restart the episode there.

        The solver warm start and applied forces are cleared, the step counter, velocity
        means and reward start from zero and ``success`` / ``termination`` are cleared; the
        episode's seed, command, noise sequence and push schedule are kept (and replay from
        step 0). Unlike :meth:`restore`, this needs only a physical state, e.g. one rebuilt
        from an observation and the privileged signals. Returns (obs, info) like :meth:`reset`.

        Example:
            >>> env = LocoEnv("go1", "flat", episode_seconds=2.0)
            >>> _ = env.reset(seed=0)
            >>> qpos, qvel = env.data.qpos.copy(), np.zeros(env.model.nv)
            >>> qpos[2] += 0.05
            >>> obs, info = env.reset_to_state(qpos, qvel)
        """
        if self.episode_seed is None:
            raise LocoDataError("LocoEnv.reset_to_state called before reset")
        m, d = self.model, self.data
        qpos = np.asarray(qpos, dtype=np.float64)
        qvel = np.asarray(qvel, dtype=np.float64)
        if qpos.shape != (m.nq,) or qvel.shape != (m.nv,):
            raise LocoDataError(f"LocoEnv.reset_to_state: need qpos ({m.nq},) and qvel "
                                f"({m.nv},), got {qpos.shape} and {qvel.shape}")
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
            raise LocoDataError("LocoEnv.reset_to_state: qpos/qvel have non-finite values")
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        d.qacc_warmstart[:] = 0.0
        d.xfrc_applied[:] = 0.0
        self._mj.mj_forward(m, d)
        self._steps = 0
        self._aux[:] = 0.0
        self.success = False
        self.termination = None
        obs, priv = self._observe()
        return obs, {"privileged": priv, "seed": self.episode_seed,
                     "perturbation": self.perturbation}

    # ---------------------------------------------------------------------------- render
    def render(self):
        """An RGB frame (needs an OpenGL context; ``MUJOCO_GL=egl`` or ``osmesa`` headless)."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = self._mj.Renderer(self.model, 240, 320)
        cam = self._mj.MjvCamera()
        cam.lookat[:] = self.data.qpos[self.info.root_qpos : self.info.root_qpos + 3]
        cam.distance, cam.azimuth, cam.elevation = 2.5 * self.robot.leg_length / 0.44, 90, -20
        self._renderer.update_scene(self.data, cam)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
