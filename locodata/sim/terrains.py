"""Terrain geometry for the simulator, with the true ground height for privileged experts.

Every terrain runs along +x. The robot starts near x = 0 on flat ground; stairs and slopes
begin at ``x = START_X`` (1 m) and are ``WIDTH`` (3 m) wide, centred on y = 0.

- ``flat``: an infinite plane.
- ``stairs:<h>``: 8 risers of height h, treads of 0.30 m (riser k at ``START_X + k·tread``),
  then a top landing of ``LANDING`` (3 m) at height 8·h; the plane is the bottom landing.
- ``slope:<deg>``: a ramp rising over ``RAMP_LENGTH`` (3 m, horizontal) then a top landing.
- ``rough-slope:<deg>``: the same profile as a heightfield with seeded uniform bumps
  (``roughness``, 0.02 m by default; ``seed`` parameter, 0 by default).

Example:
    >>> t = make_terrain("stairs:0.1")
    >>> float(t.ground_height(1.35, 0.0)), t.goal_x
    (0.2, 3.1)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from locodata.errors import TerrainError, require
from locodata.format.models import RobotSpec
from locodata.format.terrain import TerrainSpec
from locodata.sim import kernels as K
from locodata.sim.kernels import ground_height_at, ground_height_many

START_X = 1.0
WIDTH = 3.0
LANDING = 3.0
RAMP_LENGTH = 3.0
HFIELD_CELL = 0.04
GROUND_CONTYPE = 1
GROUND_CONAFFINITY = 3
GROUND_FRICTION = 1.0


def _mj():

    return require("mujoco", "sim")


@dataclass
class Terrain:
    """A terrain instance: geometry for MuJoCo plus the analytic ground height.

    Attributes:
        spec: the parsed terrain.
        goal_x: the x every foot must pass for success (None on flat ground).
        top_height: the ground height past ``goal_x``.
    """

    spec: TerrainSpec
    goal_x: float | None = None
    top_height: float = 0.0
    _hfield: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def name(self) -> str:
        return str(self.spec)

    # ------------------------------------------------------------------------- heights
    def kernel_args(self) -> tuple[int, np.ndarray, np.ndarray]:
        """``(code, params, heights)`` for the compiled kernels of :mod:`locodata.sim.kernels`."""
        if "kernel" not in self._hfield:

            p = np.zeros(K.TERRAIN_PARAMS)
            p[K.T_START], p[K.T_WIDTH], p[K.T_LANDING] = START_X, WIDTH, LANDING
            p[K.T_RAMP] = RAMP_LENGTH
            params = self.spec.params
            if self.kind == "stairs":
                p[K.T_STEPS] = int(params["num_steps"])
                p[K.T_TREAD] = float(params["tread"])
                p[K.T_STEP_H] = float(params["step_height"])
            if self.kind in ("slope", "rough-slope"):
                p[K.T_TAN] = math.tan(math.radians(float(params["degrees"])))
            heights = np.zeros((2, 2))
            if self.kind == "rough-slope":
                hf = self._hfield
                p[K.T_HF_X0], p[K.T_HF_Y0], p[K.T_HF_CELL] = hf["x0"], hf["y0"], hf["cell"]
                p[K.T_HF_NCOL], p[K.T_HF_NROW] = hf["ncol"], hf["nrow"]
                heights = np.ascontiguousarray(hf["heights"], dtype=np.float64)
            self._hfield["kernel"] = (K.TERRAIN_CODES[self.kind], p, heights)
        return self._hfield["kernel"]

    def ground_height(self, x, y):
        """True ground height (m) at world (x, y); numpy arrays or floats broadcast."""

        if np.ndim(x) == 0 and np.ndim(y) == 0:  # one point: no arrays (planners call this a lot)
            return np.float64(ground_height_at(*self.kernel_args(), float(x), float(y)))
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        xs, ys = np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel()
        out = np.empty(xs.shape[0])
        ground_height_many(*self.kernel_args(), xs, ys, out)
        return out.reshape(x.shape)

    def pitch_at(self, x) -> float:
        """Slope angle (rad, positive uphill in +x) of the nominal profile at x."""
        if self.spec.kind in ("slope", "rough-slope"):
            on_ramp = START_X <= float(x) < START_X + RAMP_LENGTH
            return math.radians(float(self.spec.params["degrees"])) if on_ramp else 0.0
        return 0.0

    # ------------------------------------------------------------------------- success
    def reached_goal(self, foot_x: np.ndarray, foot_z: np.ndarray, foot_radius: float) -> bool:
        """Every foot past ``goal_x`` and on the top level (stairs, slopes)."""
        if self.goal_x is None:
            return False
        # a plain-float test first: it ends almost every call (numpy on 4 floats costs ~25 µs
        # per control step, more than the stair expert)
        line = self.goal_x + foot_radius
        for x in foot_x:
            if not x > line:  # (NaN too)
                return False
        on_top = foot_z > self.top_height + 0.5 * foot_radius - 0.02
        return bool(np.all(on_top))

    # ------------------------------------------------------------------------- geometry
    def add_to(self, spec) -> None:
        """Add this terrain's geoms (and heightfield) to an MjSpec's worldbody."""
        mj = _mj()
        world = spec.worldbody
        common = dict(contype=GROUND_CONTYPE, conaffinity=GROUND_CONAFFINITY,
                      friction=[GROUND_FRICTION, 0.005, 0.0001])
        world.add_geom(name="floor", type=mj.mjtGeom.mjGEOM_PLANE, size=[60, 60, 0.1],
                       rgba=[0.55, 0.6, 0.55, 1], **common)
        kind = self.spec.kind
        if kind == "stairs":
            p = self.spec.params
            n, tread, h = int(p["num_steps"]), float(p["tread"]), float(p["step_height"])
            for k in range(1, n + 1):
                x_lo = START_X + (k - 1) * tread
                length = tread if k < n else LANDING
                top = k * h
                shade = 0.45 + 0.05 * (k % 2)
                world.add_geom(name=f"step_{k}", type=mj.mjtGeom.mjGEOM_BOX,
                               size=[length / 2, WIDTH / 2, top / 2],
                               pos=[x_lo + length / 2, 0, top / 2],
                               rgba=[shade, shade, 0.6, 1], **common)
        elif kind == "slope":
            theta = math.radians(float(self.spec.params["degrees"]))
            height = RAMP_LENGTH * math.tan(theta)
            if theta > 0:
                thick = 0.2
                half = RAMP_LENGTH / math.cos(theta) / 2
                mid = np.array([START_X + RAMP_LENGTH / 2, 0.0, height / 2])
                normal = np.array([-math.sin(theta), 0.0, math.cos(theta)])
                centre = mid - normal * thick / 2
                world.add_geom(name="ramp", type=mj.mjtGeom.mjGEOM_BOX,
                               size=[half, WIDTH / 2, thick / 2], pos=centre.tolist(),
                               quat=[math.cos(-theta / 2), 0, math.sin(-theta / 2), 0],
                               rgba=[0.5, 0.5, 0.65, 1], **common)
                world.add_geom(name="top_landing", type=mj.mjtGeom.mjGEOM_BOX,
                               size=[LANDING / 2, WIDTH / 2, height / 2],
                               pos=[START_X + RAMP_LENGTH + LANDING / 2, 0, height / 2],
                               rgba=[0.5, 0.5, 0.65, 1], **common)
        elif kind == "rough-slope":
            hf = self._hfield
            spec.add_hfield(name="rough", size=[hf["half_x"], hf["half_y"], hf["z_top"], 0.1],
                            nrow=hf["nrow"], ncol=hf["ncol"],
                            userdata=(hf["heights"] / hf["z_top"]).ravel().tolist())
            world.add_geom(name="rough", type=mj.mjtGeom.mjGEOM_HFIELD, hfieldname="rough",
                           pos=[hf["x0"] + hf["half_x"], 0, 0], rgba=[0.5, 0.55, 0.6, 1],
                           **common)


def _build_hfield(terrain: Terrain) -> None:
    p = terrain.spec.params
    x0 = START_X - 2.0
    x1 = START_X + RAMP_LENGTH + LANDING
    ncol = int(round((x1 - x0) / HFIELD_CELL)) + 1
    nrow = int(round(WIDTH / HFIELD_CELL)) + 1
    xs = x0 + HFIELD_CELL * np.arange(ncol)
    tan = math.tan(math.radians(float(p["degrees"])))
    base = np.clip(xs - START_X, 0.0, RAMP_LENGTH) * tan
    rng = np.random.default_rng([int(p.get("seed", 0)), 7411])
    bumps = rng.uniform(0.0, float(p["roughness"]), size=(nrow, ncol))
    heights = base[None, :] + bumps
    heights[:, 0] = base[0]
    z_top = float(heights.max()) if heights.max() > 0 else 1e-3
    terrain._hfield = dict(x0=x0, y0=-WIDTH / 2, cell=HFIELD_CELL, ncol=ncol, nrow=nrow,
                           half_x=(ncol - 1) * HFIELD_CELL / 2, half_y=(nrow - 1) * HFIELD_CELL / 2,
                           heights=heights, z_top=z_top)


def make_terrain(terrain: TerrainSpec | str | Terrain) -> Terrain:
    """A :class:`Terrain` from a terrain string or spec (raises TerrainError on bad input)."""
    if isinstance(terrain, Terrain):
        return terrain
    spec = terrain if isinstance(terrain, TerrainSpec) else TerrainSpec.parse(terrain)
    t = Terrain(spec)
    if spec.kind == "stairs":
        p = spec.params
        t.goal_x = START_X + (int(p["num_steps"]) - 1) * float(p["tread"])
        t.top_height = int(p["num_steps"]) * float(p["step_height"])
    elif spec.kind in ("slope", "rough-slope"):
        t.goal_x = START_X + RAMP_LENGTH
        t.top_height = RAMP_LENGTH * math.tan(math.radians(float(spec.params["degrees"])))
        if spec.kind == "rough-slope":
            _build_hfield(t)
    return t


def max_step_height(robot: RobotSpec) -> float:
    """The highest stair riser a robot can be asked to climb: its nominal trunk height."""
    return float(robot.nominal_height)


def check_feasible(terrain: Terrain | TerrainSpec | str, robot: RobotSpec) -> None:
    """Raise :class:`TerrainError` when a terrain is physically impossible for the robot."""
    t = make_terrain(terrain)
    if t.kind == "stairs":
        h = float(t.spec.params["step_height"])
        limit = max_step_height(robot)
        if h > limit:
            raise TerrainError(
                f"terrain '{t.name}': step height {h:.3f} m is impossible for robot '{robot.id}'"
                f" (its trunk stands {limit:.3f} m high)"
            )
