"""Compiled (numba) per-step work of the crawl: CoM offset, IK, Jacobians, stance forces, action.

The crawl's state machine and planner run in Python at phase changes only; everything done at
every 50 Hz control step is here, so one ``act`` costs tens of microseconds instead of the
~1 ms of small numpy operations. The leg convention is that of
:class:`~locodata.experts.kinematics.LegKinematics` (tests check both agree).
"""

from __future__ import annotations

import math

import numpy as np

from locodata.experts.leg_ik_kernel import foot_to_joints
from locodata.sim.kernels import (
    O_ANG_VEL,
    O_BASE_POS,
    O_BASE_QUAT,
    O_FOOT_POS,
    O_FORCE,
    O_JOINT_POS,
    O_LIN_VEL,
    njit,
)

GRAVITY = 9.81


@njit
def leg_forward(q, hip, lateral, l1, l2, out):
    """Foot positions (4, 3) in the trunk frame for joint angles q (4, 3)."""
    for leg in range(4):
        q0, q1, q2 = q[leg, 0], q[leg, 1], q[leg, 2]
        x = -l1 * math.sin(q1) - l2 * math.sin(q1 + q2)
        z = -l1 * math.cos(q1) - l2 * math.cos(q1 + q2)
        c0, s0 = math.cos(q0), math.sin(q0)
        y = lateral[leg]
        out[leg, 0] = hip[leg, 0] + x
        out[leg, 1] = hip[leg, 1] + y * c0 - z * s0
        out[leg, 2] = hip[leg, 2] + y * s0 + z * c0


@njit
def com_offset(q, hip, lateral, l1, l2, weights, out):
    """CoM minus trunk centre (trunk frame); ``weights`` = trunk, hip, thigh, calf, foot shares."""
    w_trunk, w_hip, w_thigh, w_calf, w_foot = (weights[0], weights[1], weights[2], weights[3],
                                               weights[4])
    total = w_trunk + 4.0 * (w_hip + w_thigh + w_calf + w_foot)
    acc = np.zeros(3)
    for leg in range(4):
        q0, q1, q2 = q[leg, 0], q[leg, 1], q[leg, 2]
        c0, s0 = math.cos(q0), math.sin(q0)
        lat = lateral[leg]
        kx, kz = -l1 * math.sin(q1), -l1 * math.cos(q1)
        fx = kx - l2 * math.sin(q1 + q2)
        fz = kz - l2 * math.cos(q1 + q2)
        knee = (kx, lat * c0 - kz * s0, lat * s0 + kz * c0)
        foot = (fx, lat * c0 - fz * s0, lat * s0 + fz * c0)
        thigh0 = (0.0, lat * c0, lat * s0)
        for i in range(3):
            acc[i] += (w_hip * 0.5 * thigh0[i] + w_thigh * 0.5 * (thigh0[i] + knee[i])
                       + w_calf * 0.5 * (knee[i] + foot[i]) + w_foot * foot[i]
                       + (w_hip + w_thigh + w_calf + w_foot) * hip[leg, i])
    for i in range(3):
        out[i] = acc[i] / total


@njit
def leg_inverse(feet, hip, lateral, l1, l2, reach_min, reach_max, out):
    """Joint angles (4, 3) putting the feet at ``feet`` (trunk frame), clamped to reach."""
    for leg in range(4):
        px = feet[leg, 0] - hip[leg, 0]
        py = feet[leg, 1] - hip[leg, 1]
        pz = feet[leg, 2] - hip[leg, 2]
        out[leg, 0], out[leg, 1], out[leg, 2] = foot_to_joints(
            px, py, pz, lateral[leg], l1, l2, reach_min, reach_max)


@njit
def leg_jacobian(q, lateral, l1, l2, out):
    """Foot Jacobians (4, 3, 3): d foot (trunk frame) / d (q0, q1, q2)."""
    for leg in range(4):
        q0, q1, q2 = q[leg, 0], q[leg, 1], q[leg, 2]
        s1, c1 = math.sin(q1), math.cos(q1)
        s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
        x = -l1 * s1 - l2 * s12
        z = -l1 * c1 - l2 * c12
        c0, s0 = math.cos(q0), math.sin(q0)
        y = lateral[leg]
        out[leg, 0, 0] = 0.0
        out[leg, 1, 0] = -y * s0 - z * c0
        out[leg, 2, 0] = y * c0 - z * s0
        out[leg, 0, 1] = z
        out[leg, 1, 1] = x * s0
        out[leg, 2, 1] = -x * c0
        out[leg, 0, 2] = -l2 * c12
        out[leg, 1, 2] = -l2 * s12 * s0
        out[leg, 2, 2] = l2 * s12 * c0


@njit
def _solve(a, b):
    """Solve a x = b (small dense, Gaussian elimination with partial pivoting)."""
    n = b.shape[0]
    m = a.copy()
    x = b.copy()
    for col in range(n):
        piv = col
        for r in range(col + 1, n):
            if abs(m[r, col]) > abs(m[piv, col]):
                piv = r
        if piv != col:
            for c in range(n):
                m[col, c], m[piv, c] = m[piv, c], m[col, c]
            x[col], x[piv] = x[piv], x[col]
        inv = 1.0 / m[col, col]
        for r in range(col + 1, n):
            f = m[r, col] * inv
            if f != 0.0:
                for c in range(col, n):
                    m[r, c] -= f * m[col, c]
                x[r] -= f * x[col]
    for r in range(n - 1, -1, -1):
        acc = x[r]
        for c in range(r + 1, n):
            acc -= m[r, c] * x[c]
        x[r] = acc / m[r, r]
    return x


@njit
def stance_forces(feet, stance, com, mass, v, v_ref, omega, inertia, c_v, c_w, mu, ridge, out):
    """World ground reaction forces (4, 3); see :mod:`locodata.experts.crawl.stance`."""
    for i in range(4):
        for j in range(3):
            out[i, j] = 0.0
    idx = np.empty(4, np.int64)
    n = 0
    for i in range(4):
        if stance[i]:
            idx[n] = i
            n += 1
    if n == 0:
        return
    a = np.zeros((5, 3 * n))
    b = np.empty(5)
    b[0] = -c_v * mass * (v[0] - v_ref[0])
    b[1] = -c_v * mass * (v[1] - v_ref[1])
    b[2] = mass * GRAVITY - c_v * mass * (v[2] - v_ref[2])
    b[3] = -c_w * inertia[0] * omega[0]
    b[4] = -c_w * inertia[1] * omega[1]
    for k in range(n):
        rx = feet[idx[k], 0] - com[0]
        ry = feet[idx[k], 1] - com[1]
        rz = feet[idx[k], 2] - com[2]
        for j in range(3):
            a[j, 3 * k + j] = 1.0
        # moment rows (x, y) of r × f
        a[3, 3 * k + 1], a[3, 3 * k + 2] = -rz, ry
        a[4, 3 * k + 0], a[4, 3 * k + 2] = rz, -rx
    ata = np.zeros((3 * n, 3 * n))
    for r in range(3 * n):
        for c in range(3 * n):
            acc = 0.0
            for i in range(5):
                acc += a[i, r] * a[i, c]
            ata[r, c] = acc
        ata[r, r] += ridge
    atb = np.zeros(3 * n)
    for r in range(3 * n):
        acc = 0.0
        for i in range(5):
            acc += a[i, r] * b[i]
        atb[r] = acc
    f = _solve(ata, atb)
    for k in range(n):
        fx, fy, fz = f[3 * k], f[3 * k + 1], max(f[3 * k + 2], 0.0)
        horiz = math.sqrt(fx * fx + fy * fy)
        limit = mu * fz
        shrink = limit / max(horiz, 1e-9) if horiz > limit else 1.0
        out[idx[k], 0] = fx * shrink
        out[idx[k], 1] = fy * shrink
        out[idx[k], 2] = fz


@njit
def crawl_action(q, rot, rot_ref, base, v_world, omega_world, feet, p_ref, ref_vel, anchors,
                 in_swing, force_stance, swing_point, com, hip, lateral, l1, l2, reach_min,
                 reach_max, kp, q_default, inv_scale, mass, inertia, c_v, c_w, mu, dt, action,
                 q_des):
    """The action (12,) of one control step; also writes the IK target ``q_des`` (4, 3).

    Stance feet are their world anchors seen from the reference trunk pose; the swing foot is
    its world target seen from the predicted trunk pose; the legs in ``force_stance`` add
    ``-Jᵀf/kp`` of :func:`stance_forces` on the measured feet ``feet`` (4, 3, world).
    """
    feet_body = np.empty((4, 3))
    pred = np.empty(3)
    for i in range(3):
        pred[i] = base[i] + v_world[i] * dt
    for leg in range(4):
        for i in range(3):
            acc = 0.0
            for j in range(3):
                if in_swing[leg]:
                    acc += rot[j, i] * (swing_point[j] - pred[j])
                else:
                    acc += rot_ref[j, i] * (anchors[leg, j] - p_ref[j])
            feet_body[leg, i] = acc
    leg_inverse(feet_body, hip, lateral, l1, l2, reach_min, reach_max, q_des)
    stance = force_stance
    f_world = np.empty((4, 3))
    stance_forces(feet, stance, com, mass, v_world, ref_vel, omega_world, inertia, c_v,
                  c_w, mu, 1e-4, f_world)
    jac = np.empty((4, 3, 3))
    leg_jacobian(q, lateral, l1, l2, jac)
    for leg in range(4):
        fb = np.empty(3)
        for i in range(3):
            fb[i] = rot[0, i] * f_world[leg, 0] + rot[1, i] * f_world[leg, 1] \
                + rot[2, i] * f_world[leg, 2]
        for j in range(3):
            tau = -(jac[leg, 0, j] * fb[0] + jac[leg, 1, j] * fb[1] + jac[leg, 2, j] * fb[2])
            target = q_des[leg, j] + (tau / kp[leg, j] if stance[leg] else 0.0)
            action[3 * leg + j] = (target - q_default[3 * leg + j]) * inv_scale


@njit
def crawl_sense(quat, lin_body, ang_body, base, q, q_des, hip, lateral, l1, l2, weights, rot,
                v_world, omega, com, com_offset_des):
    """The crawl's view of one control step's state (all outputs world frame).

    ``rot`` (world ← body) from the (w, x, y, z) quaternion, the base velocities, the measured
    CoM (``base`` + offset of ``q``) and the CoM offset of the IK target ``q_des``.
    """
    # in float64 from the float32 frame, as the crawl always did (the trot's kernel multiplies
    # the float32 components, and its measured results depend on that)
    w, x, y, z = float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])
    s = 2.0 / (w * w + x * x + y * y + z * z)
    rot[0, 0] = 1 - s * (y * y + z * z)
    rot[0, 1] = s * (x * y - w * z)
    rot[0, 2] = s * (x * z + w * y)
    rot[1, 0] = s * (x * y + w * z)
    rot[1, 1] = 1 - s * (x * x + z * z)
    rot[1, 2] = s * (y * z - w * x)
    rot[2, 0] = s * (x * z - w * y)
    rot[2, 1] = s * (y * z + w * x)
    rot[2, 2] = 1 - s * (x * x + y * y)
    off = np.empty(3)
    off_des = np.empty(3)
    com_offset(q, hip, lateral, l1, l2, weights, off)
    com_offset(q_des, hip, lateral, l1, l2, weights, off_des)
    for i in range(3):
        v = 0.0
        wv = 0.0
        c = 0.0
        d = 0.0
        for j in range(3):
            v += rot[i, j] * lin_body[j]
            wv += rot[i, j] * ang_body[j]
            c += rot[i, j] * off[j]
            d += rot[i, j] * off_des[j]
        v_world[i] = v
        omega[i] = wv
        com[i] = base[i] + c
        com_offset_des[i] = d


@njit
def crawl_sense_frame(frame, q_des, hip, lateral, l1, l2, weights, q, base, feet, force, rot,
                      v_world, omega, com, com_offset_des):
    """:func:`crawl_sense` reading one LocoEnv frame (float32); also writes float64 copies of
    the joint angles ``q`` (4, 3), ``base`` (3), ``feet`` (4, 3) and foot forces ``force``
    (4)."""
    for leg in range(4):
        for k in range(3):
            q[leg, k] = frame[O_JOINT_POS + 3 * leg + k]
            feet[leg, k] = frame[O_FOOT_POS + 3 * leg + k]
        force[leg] = frame[O_FORCE + leg]
    for k in range(3):
        base[k] = frame[O_BASE_POS + k]
    crawl_sense(frame[O_BASE_QUAT:O_BASE_QUAT + 4], frame[O_LIN_VEL:O_LIN_VEL + 3],
                frame[O_ANG_VEL:O_ANG_VEL + 3], base, q, q_des, hip, lateral, l1, l2, weights,
                rot, v_world, omega, com, com_offset_des)


@njit
def _min_jerk(s):
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


@njit
def _min_jerk_rate(s):
    s = min(max(s, 0.0), 1.0)
    return 30.0 * s * s * (1.0 - s) ** 2


@njit
def shift_reference(t, shift, com_correction, com_offset_des, ref_pos, ref_vel):
    """Trunk reference at time ``t`` of a CoM shift; returns its pitch.

    ``shift`` = (CoM from (3), pitch from, CoM to (3), pitch to, start time, duration): a
    minimum-jerk move, with the integral ``com_correction`` (2) added and the CoM offset
    ``com_offset_des`` (3) taken off the horizontal position (writes ``ref_pos``, ``ref_vel``).
    """
    s = (t - shift[8]) / shift[9]
    w = _min_jerk(s)
    rate = _min_jerk_rate(s) / shift[9]
    for i in range(3):
        d = shift[4 + i] - shift[i]
        ref_vel[i] = d * rate
        ref_pos[i] = shift[i] + w * d
    for i in range(2):
        ref_pos[i] += com_correction[i] - com_offset_des[i]
    return shift[3] + w * (shift[7] - shift[3])


@njit
def correct_com(t, shift, com, gain, limit, dt, com_correction):
    """One step of the slow integral pulling the measured CoM onto the shift's reference."""
    w = _min_jerk((t - shift[8]) / shift[9])
    for i in range(2):
        error = shift[i] + w * (shift[4 + i] - shift[i]) - com[i]
        com_correction[i] = min(max(com_correction[i] + gain * dt * error, -limit), limit)


@njit
def swing_point(t, times, points, out):
    """The swing target at time ``t``: minimum-jerk between the waypoints (``times`` rising)."""
    n = times.shape[0]
    i = np.searchsorted(times, t, side="right") - 1
    i = min(max(i, 0), n - 2)
    s = (t - times[i]) / max(times[i + 1] - times[i], 1e-6)
    w = _min_jerk(s)
    for k in range(3):
        out[k] = points[i, k] + w * (points[i + 1, k] - points[i, k])


@njit
def yaw_pitch(yaw, pitch_up, out):
    """World ← body rotation for a heading and a nose-up pitch (Rz(yaw) @ Ry(-pitch_up))."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch_up), math.sin(pitch_up)
    out[0, 0], out[0, 1], out[0, 2] = cy * cp, -sy, -cy * sp
    out[1, 0], out[1, 1], out[1, 2] = sy * cp, cy, -sy * sp
    out[2, 0], out[2, 1], out[2, 2] = sp, 0.0, cp


@njit
def crawl_command(t, dt, shifting, shift, com_gain, com_limit, com_correction, com,
                  com_offset_des, yaw, ref_pos_still, ref_pitch_still, swinging, swing_times,
                  swing_points, q, rot, base, v_world, omega_world, feet, ref_vel, anchors,
                  in_swing, stance, hip, lateral, l1, l2, reach_min, reach_max, kp, q_default,
                  inv_scale, mass, inertia, c_v, c_w, mu, action, q_des):
    """One control step's action of the crawl at time ``t`` (the step's start; the trunk
    reference is taken at ``t + dt``): the CoM integral (:func:`correct_com`), the shift's
    reference (:func:`shift_reference`, or ``ref_pos_still``/``ref_pitch_still`` outside a
    shift), its rotation, the swing target (:func:`swing_point`) and :func:`crawl_action`.
    Writes ``com_correction``, ``ref_vel``, ``action`` and ``q_des``."""
    p_ref = np.empty(3)
    if shifting:
        correct_com(t, shift, com, com_gain, com_limit, dt, com_correction)
        pitch = shift_reference(t + dt, shift, com_correction, com_offset_des, p_ref, ref_vel)
    else:
        for i in range(3):
            p_ref[i] = ref_pos_still[i]
        pitch = ref_pitch_still
    rot_ref = np.empty((3, 3))
    yaw_pitch(yaw, pitch, rot_ref)
    point = np.zeros(3)
    if swinging:
        swing_point(t + dt, swing_times, swing_points, point)
    crawl_action(q, rot, rot_ref, base, v_world, omega_world, feet, p_ref, ref_vel, anchors,
                 in_swing, stance, point, com, hip, lateral, l1, l2, reach_min, reach_max, kp,
                 q_default, inv_scale, mass, inertia, c_v, c_w, mu, dt, action, q_des)
