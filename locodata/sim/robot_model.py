"""MuJoCo models (MjSpec) for any :class:`~locodata.format.models.RobotSpec`, on any terrain.

A generated robot is a box trunk with four legs, each an abduction link, a capsule thigh and a
capsule calf ending in a sphere foot. Mass: 56 % trunk, 11 % per leg (hip 30 %, thigh 45 %,
calf 20 %, foot 5 % of the leg). Hinge axes follow the convention of
:func:`locodata.robots.standing_pose`: abduction about the trunk x axis, hip and knee about y,
so the foot of a leg with hip/knee angles (q1, q2) sits at
``(-l1 sin q1 - l2 sin(q1+q2), ±d, -l1 cos q1 - l2 cos(q1+q2))`` in its abduction frame.

Every joint gets a PD position actuator with ``kp``, ``kd`` and the torque limit of the
RobotSpec; the control is the joint position target. A robot whose ``model.kind`` is ``mjcf``
is loaded from the user's file instead, its joints found through ``model.joint_map`` and its
actuators replaced by the same PD actuators.

Example:
    >>> from locodata.sim import build_model
    >>> model, info = build_model("go1", "flat")
    >>> model.opt.timestep, int(model.nu)
    (0.005, 12)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locodata import robots as registry
from locodata.errors import RobotError, require
from locodata.format.models import LEG_ORDER, RobotSpec, Simulator
from locodata.format.terrain import TerrainSpec
from locodata.sim.terrains import Terrain, make_terrain

SIM_DT = 0.005
DECIMATION = 4
CONTROL_DT = SIM_DT * DECIMATION
TRUNK_MASS_FRACTION = 0.56
LEG_MASS_FRACTION = 0.11
LEG_PART_FRACTIONS = {"hip": 0.30, "thigh": 0.45, "calf": 0.20, "foot": 0.05}
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1
FOOT_FRICTION = 1.0


#: Names of the sites and sensors locodata adds to a robot's model, prefixed so that they never
#: collide with a user model's own (most robot files already have a site named ``imu``).
PREFIX = "locodata_"
IMU_SITE = f"{PREFIX}imu"
TRUNK_TOUCH = f"{PREFIX}trunk_touch"


def _mj():
    return require("mujoco", "sim")


@dataclass(frozen=True)
class ModelInfo:
    """Where a robot's signals live in a compiled model (all arrays in canonical joint order).

    Attributes:
        robot: the RobotSpec the model was built from.
        terrain: the terrain the model contains.
        qpos_adr: qpos address of each of the 12 joints.
        dof_adr: qvel address of each of the 12 joints.
        actuator_ids: actuator of each joint.
        root_qpos: qpos address of the trunk's free joint (7 values: pos, quat).
        root_dof: qvel address of the trunk's free joint (6 values: lin world, ang local).
        trunk_body: trunk body id.
        foot_geoms: foot geom ids (FL, FR, RL, RR).
        foot_touch_adr: sensordata address of each foot's touch sensor.
        trunk_touch_adr: sensordata address of the trunk's touch sensor.
        imu_site: site id of the IMU (trunk centre).
    """

    robot: RobotSpec
    terrain: Terrain
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    root_qpos: int
    root_dof: int
    trunk_body: int
    foot_geoms: np.ndarray
    foot_touch_adr: np.ndarray
    trunk_touch_adr: int
    imu_site: int


def _as_robot(robot: RobotSpec | str) -> RobotSpec:
    return robot if isinstance(robot, RobotSpec) else registry.get(robot)


def _as_terrain(terrain: Terrain | TerrainSpec | str | None) -> Terrain:
    if terrain is None:
        return make_terrain("flat")
    return terrain if isinstance(terrain, Terrain) else make_terrain(terrain)


INTEGRATOR = "implicitfast"


def simulator_record() -> Simulator:
    """The physics engine installed here and how locodata steps it (recorded in each dataset).

    Example:
        >>> rec = simulator_record()
        >>> rec.name, rec.dt, rec.decimation, rec.integrator
        ('mujoco', 0.005, 4, 'implicitfast')
    """
    return Simulator(name="mujoco", version=str(_mj().__version__), dt=SIM_DT,
                     decimation=DECIMATION, integrator=INTEGRATOR)


def _configure_options(spec) -> None:
    mj = _mj()
    spec.compiler.degree = False
    spec.option.timestep = SIM_DT
    spec.option.integrator = getattr(mj.mjtIntegrator, f"mjINT_{INTEGRATOR.upper()}")
    spec.option.iterations = 30
    spec.option.ls_iterations = 10


def trunk_height_of(robot: RobotSpec) -> float:
    """Height of the generated trunk box (metres)."""
    return round(max(0.08, 0.45 * robot.base_width + 0.03), 4)


def armature_of(robot: RobotSpec) -> float:
    """Reflected rotor inertia per joint, scaled with mass and leg length (kg·m²)."""
    return 0.004 * robot.mass * robot.leg_length**2


def _add_generated_robot(spec, robot: RobotSpec) -> None:
    mj = _mj()
    leg = robot.leg_length
    trunk_h = trunk_height_of(robot)
    trunk = spec.worldbody.add_body(name="trunk", pos=[0.0, 0.0, robot.nominal_height])
    trunk.add_freejoint(name="root")
    trunk.add_geom(
        name="trunk",
        type=mj.mjtGeom.mjGEOM_BOX,
        size=[robot.base_length / 2, robot.base_width / 2, trunk_h / 2],
        mass=TRUNK_MASS_FRACTION * robot.mass,
        contype=ROBOT_CONTYPE,
        conaffinity=ROBOT_CONAFFINITY,
        rgba=[0.25, 0.35, 0.55, 1.0],
    )
    leg_mass = LEG_MASS_FRACTION * robot.mass
    r_thigh = 0.05 * leg
    r_calf = min(0.04 * leg, 0.85 * robot.foot_radius)
    r_hip = 0.06 * leg
    names = robot.joint_names
    armature = armature_of(robot)
    for i, leg_name in enumerate(LEG_ORDER):
        side = 1.0 if leg_name.endswith("L") else -1.0
        abd, hipj, knee = names[3 * i : 3 * i + 3]
        hip = trunk.add_body(name=f"{leg_name}_hip", pos=list(robot.hip_offsets[i]))
        hip.add_joint(name=abd, type=mj.mjtJoint.mjJNT_HINGE, axis=[1, 0, 0])
        hip.add_geom(
            name=f"{leg_name}_hip",
            type=mj.mjtGeom.mjGEOM_CYLINDER,
            size=[r_hip, r_hip, 0.0],
            fromto=[0, 0, 0, 0, side * robot.abduction_offset, 0],
            mass=LEG_PART_FRACTIONS["hip"] * leg_mass,
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
        )
        thigh = hip.add_body(name=f"{leg_name}_thigh", pos=[0, side * robot.abduction_offset, 0])
        thigh.add_joint(name=hipj, type=mj.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        thigh.add_geom(
            name=f"{leg_name}_thigh",
            type=mj.mjtGeom.mjGEOM_CAPSULE,
            size=[r_thigh, 0, 0],
            fromto=[0, 0, 0, 0, 0, -robot.thigh_length],
            mass=LEG_PART_FRACTIONS["thigh"] * leg_mass,
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
        )
        calf = thigh.add_body(name=f"{leg_name}_calf", pos=[0, 0, -robot.thigh_length])
        calf.add_joint(name=knee, type=mj.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        calf.add_geom(
            name=f"{leg_name}_calf",
            type=mj.mjtGeom.mjGEOM_CAPSULE,
            size=[r_calf, 0, 0],
            fromto=[0, 0, 0, 0, 0, -(robot.calf_length - robot.foot_radius)],
            mass=LEG_PART_FRACTIONS["calf"] * leg_mass,
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
        )
        calf.add_geom(
            name=f"{leg_name}_foot",
            type=mj.mjtGeom.mjGEOM_SPHERE,
            size=[robot.foot_radius, 0, 0],
            pos=[0, 0, -robot.calf_length],
            mass=LEG_PART_FRACTIONS["foot"] * leg_mass,
            friction=[FOOT_FRICTION, 0.02, 0.01],
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            priority=1,
            rgba=[0.1, 0.1, 0.1, 1.0],
        )
    for j, name in enumerate(names):
        joint = spec.joint(name)
        joint.range = [robot.joint_pos_lower[j], robot.joint_pos_upper[j]]
        joint.limited = mj.mjtLimited.mjLIMITED_TRUE
        joint.armature = armature
        joint.damping = [0.05 * robot.kd[j], 0.0, 0.0]


def _resolve_mjcf(spec, robot: RobotSpec) -> tuple[list[str], str, list[str]]:
    """Find the canonical joints, trunk and feet in a user MJCF; one clear error otherwise."""
    mj = _mj()
    source = robot.model
    where = source.path
    joint_map = source.joint_map or {}
    mapped = [joint_map.get(name, name) for name in robot.joint_names]
    existing = {j.name for j in spec.joints}
    missing = [m for m in mapped if m not in existing]
    if missing:
        raise RobotError(
            f"{where}: MJCF lacks joint(s) {missing} expected for robot '{robot.id}'"
            " (set model.joint_map: canonical name -> MJCF joint name)"
        )
    for m in mapped:
        if spec.joint(m).type != mj.mjtJoint.mjJNT_HINGE:
            raise RobotError(f"{where}: joint '{m}' is not a hinge joint")
    free = [j for j in spec.joints if j.type == mj.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise RobotError(
            f"{where}: MJCF needs exactly one free joint on the trunk, found {len(free)}"
        )
    trunk_name = source.trunk_body or free[0].parent.name
    if spec.body(trunk_name) is None:
        raise RobotError(f"{where}: trunk body '{trunk_name}' not found")
    if source.foot_geoms:
        feet = list(source.foot_geoms)
        if len(feet) != 4:
            raise RobotError(f"{where}: model.foot_geoms needs 4 names (FL, FR, RL, RR)")
    else:
        feet = []
        for leg_name in LEG_ORDER:
            candidates = [g.name for g in spec.geoms if g.name and leg_name in g.name
                          and "foot" in g.name.lower()]
            if len(candidates) != 1:
                raise RobotError(
                    f"{where}: cannot find the {leg_name} foot geom (set model.foot_geoms)"
                )
            feet.append(candidates[0])
    for g in feet:
        if spec.geom(g) is None:
            raise RobotError(f"{where}: foot geom '{g}' not found")
    return mapped, trunk_name, feet


def _load_mjcf(robot: RobotSpec):
    mj = _mj()
    path = Path(robot.model.path or "")
    if not path.is_file():
        raise RobotError(f"{path}: MJCF file of robot '{robot.id}' not found")
    try:
        spec = mj.MjSpec.from_file(str(path))
    except Exception as exc:  # noqa: BLE001 - one clear line
        raise RobotError(f"{path}: not a loadable MJCF: {' '.join(str(exc).split())}") from exc
    mapped, trunk_name, feet = _resolve_mjcf(spec, robot)
    for act in list(spec.actuators):
        spec.delete(act)
    return spec, mapped, trunk_name, feet


def _add_actuators_and_sensors(
    spec, robot: RobotSpec, joints: list[str], trunk_name: str, feet: list[str]
) -> None:
    mj = _mj()
    for j, name in enumerate(joints):
        act = spec.add_actuator(name=f"pd_{robot.joint_names[j]}", target=name)
        act.trntype = mj.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=robot.kp[j], kv=robot.kd[j])
        act.ctrllimited = mj.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mj.mjtLimited.mjLIMITED_TRUE
        tau = robot.joint_torque_limit[j]
        act.forcerange = [-tau, tau]
    trunk = spec.body(trunk_name)
    trunk.add_site(name=IMU_SITE, pos=[0, 0, 0], size=[0.01, 0, 0])
    trunk_h = trunk_height_of(robot)
    trunk.add_site(
        name=TRUNK_TOUCH,
        type=mj.mjtGeom.mjGEOM_BOX,
        size=[robot.base_length / 2 + 0.01, robot.base_width / 2 + 0.01, trunk_h / 2 + 0.01],
        rgba=[0, 0, 0, 0],
    )
    spec.add_sensor(name=TRUNK_TOUCH, type=mj.mjtSensor.mjSENS_TOUCH,
                    objtype=mj.mjtObj.mjOBJ_SITE, objname=TRUNK_TOUCH)
    for leg_name, geom_name in zip(LEG_ORDER, feet, strict=True):
        geom = spec.geom(geom_name)
        radius = float(geom.size[0]) if geom.size[0] > 0 else robot.foot_radius
        body = geom.parent
        touch = f"{PREFIX}{leg_name}_foot_touch"
        body.add_site(name=touch, pos=list(geom.pos), size=[1.15 * radius, 0, 0],
                      rgba=[0, 0, 0, 0])
        spec.add_sensor(name=touch, type=mj.mjtSensor.mjSENS_TOUCH,
                        objtype=mj.mjtObj.mjOBJ_SITE, objname=touch)
    for kind, stype in (("gyro", mj.mjtSensor.mjSENS_GYRO),
                        ("accelerometer", mj.mjtSensor.mjSENS_ACCELEROMETER),
                        ("velocimeter", mj.mjtSensor.mjSENS_VELOCIMETER),
                        ("framequat", mj.mjtSensor.mjSENS_FRAMEQUAT)):
        spec.add_sensor(name=f"{IMU_SITE}_{kind}", type=stype, objtype=mj.mjtObj.mjOBJ_SITE,
                        objname=IMU_SITE)


def build_spec(robot: RobotSpec | str, terrain: Terrain | TerrainSpec | str | None = None):
    """An editable ``mujoco.MjSpec`` of the robot standing on the terrain.

    Returns:
        ``(spec, joints, trunk, feet)``: the spec and the MJCF names of the 12 canonical joints,
        the trunk body and the four foot geoms.
    """
    mj = _mj()
    robot = _as_robot(robot)
    terrain = _as_terrain(terrain)
    if robot.model.kind == "mjcf":
        spec, joints, trunk_name, feet = _load_mjcf(robot)
    else:
        spec = mj.MjSpec()
        spec.modelname = robot.id
        joints, trunk_name = list(robot.joint_names), "trunk"
        feet = [f"{leg}_foot" for leg in LEG_ORDER]
    _configure_options(spec)
    if robot.model.kind != "mjcf":
        _add_generated_robot(spec, robot)
    terrain.add_to(spec)
    _add_actuators_and_sensors(spec, robot, joints, trunk_name, feet)
    if not any(light.name == "sun" for light in spec.lights):
        spec.worldbody.add_light(name="sun", pos=[0, 0, 6], dir=[0, 0, -1])
    return spec, joints, trunk_name, feet


def build_model(robot: RobotSpec | str, terrain: Terrain | TerrainSpec | str | None = None):
    """Compile the robot on the terrain.

    Returns:
        ``(mujoco.MjModel, ModelInfo)``.

    Raises:
        RobotError: unknown robot, or an MJCF without the expected joints/trunk/feet.
    """
    mj = _mj()
    robot = _as_robot(robot)
    terrain = _as_terrain(terrain)
    spec, joints, trunk_name, feet = build_spec(robot, terrain)
    try:
        model = spec.compile()
    except Exception as exc:  # noqa: BLE001 - one clear line
        raise RobotError(f"robot '{robot.id}': model does not compile: {exc}") from exc
    jid = [mj.mj_name2id(model, mj.mjtObj.mjOBJ_JOINT, n) for n in joints]
    trunk_body = mj.mj_name2id(model, mj.mjtObj.mjOBJ_BODY, trunk_name)
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mj.mjtJoint.mjJNT_FREE]
    sensor = {mj.mj_id2name(model, mj.mjtObj.mjOBJ_SENSOR, s): int(model.sensor_adr[s])
              for s in range(model.nsensor)}
    info = ModelInfo(
        robot=robot,
        terrain=terrain,
        qpos_adr=np.array([model.jnt_qposadr[j] for j in jid], dtype=np.int64),
        dof_adr=np.array([model.jnt_dofadr[j] for j in jid], dtype=np.int64),
        actuator_ids=np.array(
            [mj.mj_name2id(model, mj.mjtObj.mjOBJ_ACTUATOR, f"pd_{n}") for n in robot.joint_names],
            dtype=np.int64,
        ),
        root_qpos=int(model.jnt_qposadr[free[0]]),
        root_dof=int(model.jnt_dofadr[free[0]]),
        trunk_body=int(trunk_body),
        foot_geoms=np.array([mj.mj_name2id(model, mj.mjtObj.mjOBJ_GEOM, g) for g in feet],
                            dtype=np.int64),
        foot_touch_adr=np.array([sensor[f"{PREFIX}{leg}_foot_touch"] for leg in LEG_ORDER],
                                np.int64),
        trunk_touch_adr=sensor[TRUNK_TOUCH],
        imu_site=mj.mj_name2id(model, mj.mjtObj.mjOBJ_SITE, IMU_SITE),
    )
    return model, info


def standing_qpos(model, info: ModelInfo, x: float = 0.0, y: float = 0.0, yaw: float = 0.0,
                  z: float | None = None) -> np.ndarray:
    """A qpos with the robot in its default pose, trunk at (x, y) above the local ground."""
    qpos = np.array(model.qpos0, dtype=np.float64)
    robot = info.robot
    ground = float(info.terrain.ground_height(np.array([x]), np.array([y]))[0])
    qpos[info.root_qpos : info.root_qpos + 3] = [x, y, ground + robot.nominal_height if z is None
                                                 else z]
    qpos[info.root_qpos + 3 : info.root_qpos + 7] = [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    qpos[info.qpos_adr] = robot.default_joint_pos
    return qpos
