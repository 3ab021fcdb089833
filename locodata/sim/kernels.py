"""Compiled (numba) kernels of the simulation hot path: ground height and observation.

The control loop runs 50 times per simulated second around 4 ``mj_step`` calls of ~30 µs,
so anything done in small numpy operations (≈1 µs each) would cost more than the physics.
These kernels are the single implementation of what they compute: :class:`Terrain` and
:class:`LocoEnv` call them too.

Frame layout (one float32 vector per control step, see :data:`FRAME_SLICES`): the five
observation signals, the privileged signals, then ``foot_force``.
"""

from __future__ import annotations

import math

import numpy as np

from locodata.errors import require

numba = require("numba", "sim")
njit = numba.njit(cache=True, nogil=True)

TERRAIN_CODES = {"flat": 0, "stairs": 1, "slope": 2, "rough-slope": 3}
# terrain parameter vector: index names
T_START, T_WIDTH, T_LANDING, T_RAMP, T_TAN, T_STEPS, T_TREAD, T_STEP_H = range(8)
T_HF_X0, T_HF_Y0, T_HF_CELL, T_HF_NCOL, T_HF_NROW = range(8, 13)
TERRAIN_PARAMS = 13

FRAME_LAYOUT = (
    ("joint_pos", 12), ("joint_vel", 12), ("projected_gravity", 3), ("base_ang_vel", 3),
    ("command", 3), ("base_lin_vel", 3), ("base_pos", 3), ("base_quat", 4),
    ("foot_contact", 4), ("foot_ground_height", 4), ("foot_pos", 12), ("joint_torque", 12),
    ("foot_force", 4), ("com_pos", 3),
)
FRAME_SLICES: dict[str, slice] = {}
_offset = 0
for _name, _width in FRAME_LAYOUT:
    FRAME_SLICES[_name] = slice(_offset, _offset + _width)
    _offset += _width
FRAME_WIDTH = _offset
O_JOINT_POS, O_JOINT_VEL, O_GRAVITY, O_ANG_VEL, O_COMMAND = 0, 12, 24, 27, 30
O_LIN_VEL, O_BASE_POS, O_BASE_QUAT, O_CONTACT, O_GROUND = 33, 36, 39, 43, 47
O_FOOT_POS, O_TORQUE, O_FORCE, O_COM = 51, 63, 75, 79
assert [O_JOINT_POS, O_JOINT_VEL, O_GRAVITY, O_ANG_VEL, O_COMMAND, O_LIN_VEL, O_BASE_POS,
        O_BASE_QUAT, O_CONTACT, O_GROUND, O_FOOT_POS, O_TORQUE, O_FORCE, O_COM] == [
    s.start for s in FRAME_SLICES.values()]
# scalars the observe kernel returns (float64)
(A_VX, A_VY, A_WZ, A_UPRIGHT, A_HEIGHT, A_TRUNK_TOUCH, A_SUM_VX, A_SUM_VY, A_SUM_WZ, A_N,
 A_REWARD) = range(11)
AUX_WIDTH = 11


@njit
def ground_height_at(code: int, p: np.ndarray, hf: np.ndarray, x: float, y: float) -> float:
    """True ground height at (x, y) for a terrain code and parameter vector."""
    if code == 0:
        return 0.0
    if abs(y) > 0.5 * p[T_WIDTH]:
        return 0.0
    start = p[T_START]
    if code == 1:
        n = p[T_STEPS]
        tread = p[T_TREAD]
        if x >= start + (n - 1.0) * tread + p[T_LANDING]:
            return 0.0
        steps = math.floor((x - start) / tread) + 1.0
        steps = min(max(steps, 0.0), n)
        return steps * p[T_STEP_H]
    end = start + p[T_RAMP] + p[T_LANDING]
    if x < start or x >= end:
        slope_z = 0.0
    else:
        slope_z = min(max(x - start, 0.0), p[T_RAMP]) * p[T_TAN]
    if code == 2:
        return slope_z
    cell = p[T_HF_CELL]
    ncol = p[T_HF_NCOL]
    nrow = p[T_HF_NROW]
    gx = (x - p[T_HF_X0]) / cell
    gy = (y - p[T_HF_Y0]) / cell
    if gx < 0.0 or gx > ncol - 1.0 or gy < 0.0 or gy > nrow - 1.0:
        return slope_z
    gx = min(gx, ncol - 1.0 - 1e-9)
    gy = min(gy, nrow - 1.0 - 1e-9)
    c = int(math.floor(gx))
    r = int(math.floor(gy))
    fx = gx - c
    fy = gy - r
    z00 = hf[r, c]
    z10 = hf[r, c + 1]
    z01 = hf[r + 1, c]
    z11 = hf[r + 1, c + 1]
    # MuJoCo splits each heightfield cell along the (c, r) -> (c+1, r+1) diagonal.
    if fx >= fy:
        return z00 + fx * (z10 - z00) + fy * (z11 - z10)
    return z00 + fy * (z01 - z00) + fx * (z11 - z01)


@njit
def ground_height_many(code: int, p: np.ndarray, hf: np.ndarray, xs: np.ndarray,
                       ys: np.ndarray, out: np.ndarray) -> None:
    """Vectorised :func:`ground_height_at` over flat arrays."""
    for i in range(xs.shape[0]):
        out[i] = ground_height_at(code, p, hf, xs[i], ys[i])


@njit
def observe(qpos, qvel, xmat, geom_xpos, sensordata, actuator_force, subtree_com, qpos_adr,
            dof_adr,
            root_qpos, root_dof, trunk_body, foot_geoms, foot_touch_adr, trunk_touch_adr,
            actuator_ids, command, contact_threshold, accumulate, code, tparams, hf, frame,
            aux) -> None:
    """Fill one frame (float32, :data:`FRAME_LAYOUT`) and the ``A_*`` scalars from MjData.

    With ``accumulate``, the heading-frame velocities are added to the running sums.
    ``aux[A_REWARD]`` is a simple velocity-tracking reward for RL users:
    ``exp(-|v_xy - cmd_xy|² / 0.25) + 0.5 · exp(-(wz - cmd_wz)² / 0.25)``.
    """
    for j in range(12):
        frame[O_JOINT_POS + j] = qpos[qpos_adr[j]]
        frame[O_JOINT_VEL + j] = qvel[dof_adr[j]]
        frame[O_TORQUE + j] = actuator_force[actuator_ids[j]]
    rot = xmat[trunk_body]
    # projected gravity = R^T (0, 0, -1): minus the third row of R
    for k in range(3):
        frame[O_GRAVITY + k] = -rot[6 + k]
        frame[O_ANG_VEL + k] = qvel[root_dof + 3 + k]
        frame[O_COMMAND + k] = command[k]
        frame[O_BASE_POS + k] = qpos[root_qpos + k]
        frame[O_COM + k] = subtree_com[trunk_body, k]
    wx = qvel[root_dof + 3]
    wy = qvel[root_dof + 4]
    wz = qvel[root_dof + 5]
    vx = qvel[root_dof]
    vy = qvel[root_dof + 1]
    vz = qvel[root_dof + 2]
    frame[O_LIN_VEL] = rot[0] * vx + rot[3] * vy + rot[6] * vz
    frame[O_LIN_VEL + 1] = rot[1] * vx + rot[4] * vy + rot[7] * vz
    frame[O_LIN_VEL + 2] = rot[2] * vx + rot[5] * vy + rot[8] * vz
    for k in range(4):
        frame[O_BASE_QUAT + k] = qpos[root_qpos + 3 + k]
    for leg in range(4):
        g = foot_geoms[leg]
        fx = geom_xpos[g, 0]
        fy = geom_xpos[g, 1]
        force = sensordata[foot_touch_adr[leg]]
        frame[O_CONTACT + leg] = 1.0 if force > contact_threshold else 0.0
        frame[O_GROUND + leg] = ground_height_at(code, tparams, hf, fx, fy)
        frame[O_FOOT_POS + 3 * leg] = fx
        frame[O_FOOT_POS + 3 * leg + 1] = fy
        frame[O_FOOT_POS + 3 * leg + 2] = geom_xpos[g, 2]
        frame[O_FORCE + leg] = force
    heading = math.atan2(rot[3], rot[0])
    c = math.cos(heading)
    s = math.sin(heading)
    aux[A_VX] = c * vx + s * vy
    aux[A_VY] = -s * vx + c * vy
    aux[A_WZ] = rot[6] * wx + rot[7] * wy + rot[8] * wz
    aux[A_UPRIGHT] = rot[8]
    bx = qpos[root_qpos]
    by = qpos[root_qpos + 1]
    aux[A_HEIGHT] = qpos[root_qpos + 2] - ground_height_at(code, tparams, hf, bx, by)
    aux[A_TRUNK_TOUCH] = sensordata[trunk_touch_adr]
    err = (aux[A_VX] - command[0]) ** 2 + (aux[A_VY] - command[1]) ** 2
    aux[A_REWARD] = math.exp(-err / 0.25) + 0.5 * math.exp(-((aux[A_WZ] - command[2]) ** 2) / 0.25)
    if accumulate:
        aux[A_SUM_VX] += aux[A_VX]
        aux[A_SUM_VY] += aux[A_VY]
        aux[A_SUM_WZ] += aux[A_WZ]
        aux[A_N] += 1.0

@njit
def apply_action(action, noise, bound, q_default, scale, actuator_ids, ctrl, applied) -> bool:
    """``applied = float32(clip(action + noise))``; ``ctrl = q_default + scale · applied``.

    Returns False (and writes nothing) when the action has a non-finite value.
    """
    for j in range(12):
        if not math.isfinite(action[j]):
            return False
    for j in range(12):
        a = min(max(action[j] + noise[j], -bound), bound)
        applied[j] = a
        ctrl[actuator_ids[j]] = q_default[j] + scale * np.float64(applied[j])
    return True
