"""Generated robot models: every paper robot compiles and stands; user MJCF via joint_map."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from locodata import robots
from locodata.errors import RobotError
from locodata.format.models import ModelSource
from locodata.sim.robot_model import (
    LEG_MASS_FRACTION,
    TRUNK_MASS_FRACTION,
    build_model,
    standing_qpos,
)

PAPER = [r.id for r in robots.list_robots() if "paper" in r.tags]


def stand(model, info, seconds=1.0):
    data = mujoco.MjData(model)
    data.qpos[:] = standing_qpos(model, info)
    data.ctrl[info.actuator_ids] = info.robot.default_joint_pos
    trunk_contact = 0.0
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
        trunk_contact = max(trunk_contact, float(data.sensordata[info.trunk_touch_adr]))
    return data, trunk_contact


@pytest.mark.parametrize("robot_id", PAPER)
def test_paper_robot_compiles_and_stands(robot_id):
    model, info = build_model(robot_id, "flat")
    spec = info.robot
    assert model.opt.timestep == 0.005 and model.nu == 12
    assert np.isclose(model.body_mass.sum(), spec.mass)
    assert np.isclose(model.body_mass[info.trunk_body], TRUNK_MASS_FRACTION * spec.mass)
    lo = model.jnt_range[[model.dof_jntid[a] for a in info.dof_adr], 0]
    assert np.allclose(lo, spec.joint_pos_lower)  # radians, not degrees
    assert np.allclose(model.actuator_gainprm[info.actuator_ids, 0], spec.kp)
    assert np.allclose(model.actuator_forcerange[info.actuator_ids, 1], spec.joint_torque_limit)
    data, trunk_contact = stand(model, info)
    height = data.qpos[info.root_qpos + 2]
    assert trunk_contact == 0.0
    assert abs(height - spec.nominal_height) < 0.08 * spec.nominal_height
    up = data.xmat[info.trunk_body].reshape(3, 3)[2, 2]
    assert up > np.cos(np.radians(3))
    assert np.all(data.sensordata[info.foot_touch_adr] > 0.05 * spec.mass * 9.81)


def test_leg_mass_split():
    model, info = build_model("b2", "flat")
    leg_bodies = [b for b in range(model.nbody) if model.body_rootid[b] == info.trunk_body
                  and b != info.trunk_body]
    assert np.isclose(model.body_mass[leg_bodies].sum(), 4 * LEG_MASS_FRACTION * 60.0)


def test_random_morphologies_stand():
    for spec in robots.sample_random(2, seed=5):
        model, info = build_model(spec, "flat")
        data, trunk_contact = stand(model, info, seconds=0.5)
        assert trunk_contact == 0.0
        assert data.qpos[info.root_qpos + 2] > 0.8 * spec.nominal_height


def test_user_mjcf_with_joint_map(user_mjcf):
    names = robots.get("go1").joint_names
    rename = {n: f"my_{n.lower()}_joint" for n in names}
    path = user_mjcf(rename)
    spec = robots.get("go1").model_copy(update={
        "id": "user-go1", "model": ModelSource(kind="mjcf", path=path, joint_map=rename)})
    model, info = build_model(spec, "stairs:0.1")
    data, trunk_contact = stand(model, info, seconds=0.5)
    assert trunk_contact == 0.0
    assert data.qpos[info.root_qpos + 2] > 0.9 * spec.nominal_height


def test_user_mjcf_with_its_own_imu_site_and_sensors(user_mjcf, tmp_path):
    import mujoco

    path = user_mjcf({})
    spec = mujoco.MjSpec.from_file(path)
    trunk = spec.body("trunk")
    trunk.add_site(name="imu", pos=[0, 0, 0.01], size=[0.01, 0, 0])
    trunk.add_site(name="trunk_touch", pos=[0, 0, 0], size=[0.01, 0, 0])
    spec.add_sensor(name="imu_gyro", type=mujoco.mjtSensor.mjSENS_GYRO,
                    objtype=mujoco.mjtObj.mjOBJ_SITE, objname="imu")
    own = tmp_path / "with_imu.xml"
    own.write_text(spec.to_xml())
    robot = robots.get("go1").model_copy(update={
        "id": "user-go1-imu", "model": ModelSource(kind="mjcf", path=str(own))})
    model, info = build_model(robot, "flat")
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "imu") != info.imu_site
    data, trunk_contact = stand(model, info, seconds=0.5)
    assert trunk_contact == 0.0
    assert data.qpos[info.root_qpos + 2] > 0.9 * robot.nominal_height


def test_user_mjcf_missing_joint_is_one_clear_error(user_mjcf):
    path = user_mjcf({"FL_knee": "something_else"})
    spec = robots.get("go1").model_copy(update={
        "id": "user-bad", "model": ModelSource(kind="mjcf", path=path)})
    with pytest.raises(RobotError, match=r"lacks joint\(s\) \['FL_knee'\]"):
        build_model(spec, "flat")
