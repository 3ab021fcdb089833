"""The trot expert's compiled step (numba): gait clock, touchdown, footholds, swing, IK.

One call per control step does all of :class:`~locodata.experts.trot.expert.TrotExpert`'s work
for the four legs; the class only packs the inputs. State lives in two float64 arrays that
the caller owns: ``scalars`` (:data:`S_*` indices) and ``legs`` (4 × :data:`LEG_STATE`).
"""

from __future__ import annotations

import math

import numpy as np

from locodata.experts.leg_ik_kernel import foot_to_joints
from locodata.experts.trot.footing_kernel import level_band, nearest_level_x, window_ground
from locodata.sim.kernels import (
    O_ANG_VEL,
    O_BASE_POS,
    O_BASE_QUAT,
    O_COM,
    O_COMMAND,
    O_FOOT_POS,
    O_FORCE,
    O_JOINT_POS,
    O_LIN_VEL,
    ground_height_at,
    njit,
)

GRAVITY = 9.81
PAIR_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])

# parameter vector
(P_DT, P_PERIOD, P_T_SWING, P_T_STANCE, P_H0, P_RAIBERT, P_APEX, P_MAX_DESCENT, P_EXTRA_U,
 P_TOUCH_FORCE, P_INV_SCALE, P_CLIP_FORE, P_CLIP_LAT, P_MASS, P_V_FILTER, P_REF_LEAD,
 P_YAW_CLIP, P_HEADING_GAIN, P_YAW_KP, P_YAW_KD, P_YAW_INERTIA, P_ANCHOR_FOLLOW, P_L1, P_L2,
 P_FOOT_RADIUS, P_HIP_DX, P_REACH_MIN, P_REACH_MAX, P_HEIGHT_FILTER, P_BALANCE,
 P_SPEED_KI, P_STAIRS, P_MARGIN_BACK, P_MARGIN_FRONT, P_PITCH_WINDOW, P_LIFT_FIRST,
 P_STAIR_CLEARANCE, P_REAR_CLEARANCE, P_LATERAL_GAIN, P_MAX_SPEED) = range(40)
N_PARAMS = 40
# scalar state
(S_PHI, S_Z_REF, S_YAW_REF, S_HEADING, S_X_REF, S_Y_REF, S_INIT, S_VX, S_VY, S_VZ,
 S_VI_X, S_VI_Y, S_LINE_X, S_LINE_Y) = range(14)
N_SCALARS = 14
# per-leg state columns
L_SWING, L_SWING_T, L_LAST_LIFT, L_LIFTOFF, L_FOOTHOLD, L_ANCHOR = 0, 1, 2, 3, 6, 9
L_BAND_LO, L_BAND_HI = 12, 13  # stairs mode: the level x band this swing's foothold stays in
LEG_STATE = 14
NO_BAND = 1e9


@njit
def _smooth(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


@njit
def leg_ik(p: np.ndarray, hip: np.ndarray, lateral: np.ndarray, leg: int, foot: np.ndarray,
           q_out: np.ndarray) -> None:
    """Joint angles (into ``q_out[3*leg:3*leg+3]``) placing the foot at ``foot`` (trunk frame).

    Same convention and clamps as :meth:`LegKinematics.inverse`.
    """
    q0, q1, q2 = foot_to_joints(foot[0] - hip[leg, 0], foot[1] - hip[leg, 1],
                                foot[2] - hip[leg, 2], lateral[leg], p[P_L1], p[P_L2],
                                p[P_REACH_MIN], p[P_REACH_MAX])
    q_out[3 * leg] = q0
    q_out[3 * leg + 1] = q1
    q_out[3 * leg + 2] = q2


@njit
def leg_gravity_torque(p: np.ndarray, lateral: np.ndarray, leg: int, q: np.ndarray,
                       f: np.ndarray, tau: np.ndarray) -> None:
    """``tau = -Jᵀ f`` for one leg (f: ground reaction on the foot, trunk frame)."""
    l1 = p[P_L1]
    l2 = p[P_L2]
    q0 = q[3 * leg]
    q1 = q[3 * leg + 1]
    q12 = q1 + q[3 * leg + 2]
    s1, c1, s12, c12 = math.sin(q1), math.cos(q1), math.sin(q12), math.cos(q12)
    x = -l1 * s1 - l2 * s12
    z = -l1 * c1 - l2 * c12
    c0, s0 = math.cos(q0), math.sin(q0)
    y = lateral[leg]
    tau[0] = -((-y * s0 - z * c0) * f[1] + (y * c0 - z * s0) * f[2])
    tau[1] = -(z * f[0] + x * s0 * f[1] - x * c0 * f[2])
    tau[2] = -(-l2 * c12 * f[0] - l2 * s12 * s0 * f[1] + l2 * s12 * c0 * f[2])


@njit
def _solve3(m: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a 3 × 3 system by Cramer's rule (lightly regularised)."""
    a = m.copy()
    for i in range(3):
        a[i, i] += 1e-9
    det = (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
           - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
           + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))
    x = np.empty(3)
    for col in range(3):
        c = a.copy()
        for i in range(3):
            c[i, col] = b[i]
        x[col] = (c[0, 0] * (c[1, 1] * c[2, 2] - c[1, 2] * c[2, 1])
                  - c[0, 1] * (c[1, 0] * c[2, 2] - c[1, 2] * c[2, 0])
                  + c[0, 2] * (c[1, 0] * c[2, 1] - c[1, 1] * c[2, 0])) / det
    return x


@njit
def support_weights(feet: np.ndarray, stance: np.ndarray, cx: float, cy: float,
                    balance: float, w: np.ndarray) -> None:
    """Share of the weight each stance foot carries so the support balances the CoM (cx, cy).

    Two feet: split by where the CoM projects onto the line between them; three or four:
    the least change from equal shares that puts the centre of pressure under the CoM.
    ``balance`` blends from equal shares (0) to balanced (1).
    """
    n = 0
    for leg in range(4):
        w[leg] = 0.0
        if stance[leg]:
            n += 1
    if n == 0:
        return
    for leg in range(4):
        if stance[leg]:
            w[leg] = 1.0 / n
    if n == 1 or balance <= 0.0:
        return
    if n == 2:
        a = -1
        b = -1
        for leg in range(4):
            if stance[leg]:
                if a < 0:
                    a = leg
                else:
                    b = leg
        dx = feet[b, 0] - feet[a, 0]
        dy = feet[b, 1] - feet[a, 1]
        t = ((cx - feet[a, 0]) * dx + (cy - feet[a, 1]) * dy) / max(dx * dx + dy * dy, 1e-9)
        t = min(max(t, 0.1), 0.9)
        w[a] += balance * ((1.0 - t) - w[a])
        w[b] += balance * (t - w[b])
        return
    # min |w - 1/n|^2  s.t.  sum w = 1, sum w r = c  (r relative to the CoM)
    m = np.zeros((3, 3))
    rhs = np.zeros(3)
    for leg in range(4):
        if stance[leg]:
            row = (1.0, feet[leg, 0] - cx, feet[leg, 1] - cy)
            for i in range(3):
                rhs[i] -= row[i] * w[leg]
                for j in range(3):
                    m[i, j] += row[i] * row[j]
    rhs[0] += 1.0
    lam = _solve3(m, rhs)
    total = 0.0
    for leg in range(4):
        if stance[leg]:
            corr = lam[0] + lam[1] * (feet[leg, 0] - cx) + lam[2] * (feet[leg, 1] - cy)
            w[leg] = max(w[leg] + balance * corr, 0.02)
            total += w[leg]
    for leg in range(4):
        w[leg] /= total


@njit
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit
def _heading_error(s: np.ndarray, yaw: float, hold: bool) -> float:
    """Heading error, clipped to ±0.3 rad; without ``hold`` the heading is dragged along."""
    err = _wrap(s[S_HEADING] - yaw)
    if abs(err) > 0.3:
        err = math.copysign(0.3, err)
        if not hold:
            s[S_HEADING] = yaw + err
    return err


@njit
def trot_step(p, hip, lateral, nominal_xy, kp, q_default, code, tparams, hf,
              q, cmd, quat, base, lin_body, ang_body, feet_flat, force, com, s, legs,
              action) -> None:
    """One control step of the trot: updates ``s``/``legs`` and writes ``action`` (12)."""
    dt = p[P_DT]
    stairs = p[P_STAIRS] > 0.0
    hold = stairs and abs(cmd[2]) < 1e-6  # a commanded turn drags the heading along again
    # rotation world <- body from the quaternion (w, x, y, z)
    w, qx, qy, qz = quat[0], quat[1], quat[2], quat[3]
    n = w * w + qx * qx + qy * qy + qz * qz
    k2 = 2.0 / n
    rot = np.empty((3, 3))
    rot[0, 0] = 1 - k2 * (qy * qy + qz * qz)
    rot[0, 1] = k2 * (qx * qy - w * qz)
    rot[0, 2] = k2 * (qx * qz + w * qy)
    rot[1, 0] = k2 * (qx * qy + w * qz)
    rot[1, 1] = 1 - k2 * (qx * qx + qz * qz)
    rot[1, 2] = k2 * (qy * qz - w * qx)
    rot[2, 0] = k2 * (qx * qz - w * qy)
    rot[2, 1] = k2 * (qy * qz + w * qx)
    rot[2, 2] = 1 - k2 * (qx * qx + qy * qy)
    v = np.empty(3)
    for i in range(3):
        v[i] = rot[i, 0] * lin_body[0] + rot[i, 1] * lin_body[1] + rot[i, 2] * lin_body[2]
    feet = np.empty((4, 3))
    for leg in range(4):
        for k in range(3):
            feet[leg, k] = feet_flat[3 * leg + k]
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    if s[S_INIT] == 0.0:
        for leg in range(4):
            for k in range(3):
                legs[leg, L_ANCHOR + k] = feet[leg, k]
                legs[leg, L_LIFTOFF + k] = feet[leg, k]
                legs[leg, L_FOOTHOLD + k] = feet[leg, k]
            legs[leg, L_BAND_LO] = NO_BAND
        s[S_VX], s[S_VY], s[S_VZ] = v[0], v[1], v[2]
        s[S_Z_REF] = (feet[0, 2] + feet[1, 2] + feet[2, 2] + feet[3, 2]) / 4.0 + p[P_H0]
        s[S_YAW_REF] = yaw
        s[S_HEADING] = yaw
        s[S_X_REF] = base[0]
        s[S_Y_REF] = base[1]
        s[S_LINE_X] = base[0]
        s[S_LINE_Y] = base[1]
        s[S_INIT] = 1.0

    alpha = dt / (p[P_V_FILTER] + dt)
    s[S_VX] += alpha * (v[0] - s[S_VX])
    s[S_VY] += alpha * (v[1] - s[S_VY])
    s[S_VZ] += alpha * (v[2] - s[S_VZ])
    px = base[0] + s[S_VX] * dt
    py = base[1] + s[S_VY] * dt
    pz = base[2] + s[S_VZ] * dt
    yaw_rate = rot[2, 0] * ang_body[0] + rot[2, 1] * ang_body[1] + rot[2, 2] * ang_body[2]
    yaw_pred = yaw + yaw_rate * dt
    s[S_HEADING] += cmd[2] * dt
    # slow integral on the heading-frame speed error: the command the gait actually uses
    ch, sh = math.cos(yaw), math.sin(yaw)
    cmd_x = min(cmd[0], p[P_MAX_SPEED]) if stairs else cmd[0]
    ex = cmd_x - (ch * s[S_VX] + sh * s[S_VY])
    ey = cmd[1] - (-sh * s[S_VX] + ch * s[S_VY])
    lim_x = 0.3 * abs(cmd_x) + 0.05
    lim_y = 0.3 * abs(cmd[1]) + 0.05
    # conditional integration (no wind-up while accelerating from standstill or after a push)
    if abs(ex) < 0.5 * lim_x:
        s[S_VI_X] = min(max(s[S_VI_X] + p[P_SPEED_KI] * ex * dt, -lim_x), lim_x)
    if abs(ey) < 0.5 * lim_y:
        s[S_VI_Y] = min(max(s[S_VI_Y] + p[P_SPEED_KI] * ey * dt, -lim_y), lim_y)
    vcmd = np.empty(3)
    vcmd[0] = cmd_x + s[S_VI_X]
    vcmd[1] = cmd[1] + s[S_VI_Y]
    if abs(cmd[1]) > 1e-6 or abs(cmd[2]) > 1e-6:
        s[S_LINE_X] = base[0]  # a commanded sideways or turning motion moves the line along
        s[S_LINE_Y] = base[1]
    elif stairs and p[P_LATERAL_GAIN] > 0.0:
        # hold the line through the start point along the held heading (no walking off the side)
        hc, hs = math.cos(s[S_HEADING]), math.sin(s[S_HEADING])
        offset = -hs * (base[0] - s[S_LINE_X]) + hc * (base[1] - s[S_LINE_Y])
        vcmd[1] -= min(max(p[P_LATERAL_GAIN] * offset, -0.1), 0.1)
    vcmd[2] = cmd[2]

    # touchdown from contact (after 60 % of swing) or forced after the extra descent
    for leg in range(4):
        if legs[leg, L_SWING] > 0.0:
            u = legs[leg, L_SWING_T] / p[P_T_SWING]
            if (u >= 0.6 and force[leg] > p[P_TOUCH_FORCE]) or u >= 1.0 + p[P_EXTRA_U]:
                legs[leg, L_SWING] = 0.0
                for k in range(3):
                    legs[leg, L_ANCHOR + k] = feet[leg, k]
    follow = p[P_ANCHOR_FOLLOW]
    for leg in range(4):
        if legs[leg, L_SWING] == 0.0:
            for k in range(3):
                legs[leg, L_ANCHOR + k] += follow * (feet[leg, k] - legs[leg, L_ANCHOR + k])

    # gait clock: pauses just before a swinging leg would be due in stance
    phi = s[S_PHI] + dt / p[P_PERIOD]
    for leg in range(4):
        if legs[leg, L_SWING] > 0.0:
            phi = min(phi, legs[leg, L_LAST_LIFT] + PAIR_OFFSETS[leg] + 0.5 - 1e-6)
    s[S_PHI] = max(phi, s[S_PHI])
    for leg in range(4):
        cycle = math.floor(s[S_PHI] - PAIR_OFFSETS[leg])
        psi = s[S_PHI] - PAIR_OFFSETS[leg] - cycle
        if legs[leg, L_SWING] == 0.0 and psi < 0.5 and legs[leg, L_LAST_LIFT] != cycle:
            legs[leg, L_SWING] = 1.0
            legs[leg, L_LAST_LIFT] = cycle
            legs[leg, L_SWING_T] = psi * p[P_PERIOD]
            for k in range(3):
                legs[leg, L_LIFTOFF + k] = feet[leg, k]
                legs[leg, L_FOOTHOLD + k] = feet[leg, k]
            legs[leg, L_BAND_LO] = NO_BAND

    # Raibert footholds (until 70 % of swing), planned for the end of the hold
    c, sn = math.cos(yaw_pred), math.sin(yaw_pred)
    wz = vcmd[2] + min(max(p[P_HEADING_GAIN] * _heading_error(s, yaw_pred, hold), -0.5), 0.5)
    for leg in range(4):
        u_end = (legs[leg, L_SWING_T] + dt) / p[P_T_SWING]
        if legs[leg, L_SWING] == 0.0 or u_end >= 0.7:
            continue
        hx, hy = nominal_xy[leg, 0], nominal_xy[leg, 1]
        hip_x = px + c * hx - sn * hy
        hip_y = py + sn * hx + c * hy
        vxc = vcmd[0] - wz * hy
        vyc = vcmd[1] + wz * hx
        vcx = c * vxc - sn * vyc
        vcy = sn * vxc + c * vyc
        ox = vcx * 0.5 * p[P_T_STANCE] + p[P_RAIBERT] * (s[S_VX] - vcx)
        oy = vcy * 0.5 * p[P_T_STANCE] + p[P_RAIBERT] * (s[S_VY] - vcy)
        fore = min(max(c * ox + sn * oy, -p[P_CLIP_FORE]), p[P_CLIP_FORE])
        lat = min(max(-sn * ox + c * oy, -p[P_CLIP_LAT]), p[P_CLIP_LAT])
        t_left = max(1.0 - u_end, 0.0) * p[P_T_SWING]
        tx = hip_x + s[S_VX] * t_left + c * fore - sn * lat
        ty = hip_y + s[S_VY] * t_left + sn * fore + c * lat
        if stairs and code != 0:
            # first update of this swing: pick the nearest level band, then stay inside it
            if legs[leg, L_BAND_LO] >= NO_BAND:
                xs = nearest_level_x(code, tparams, hf, tx, ty, p[P_MARGIN_BACK],
                                     p[P_MARGIN_FRONT])
                if not math.isnan(xs):
                    lo, hi = level_band(code, tparams, hf, xs, ty, p[P_MARGIN_BACK],
                                        p[P_MARGIN_FRONT])
                else:  # no level ground in reach (a ramp): the Raibert foothold stays free
                    lo, hi = -NO_BAND, NO_BAND
                legs[leg, L_BAND_LO] = lo
                legs[leg, L_BAND_HI] = hi
            tx = min(max(tx, legs[leg, L_BAND_LO]), legs[leg, L_BAND_HI])
        legs[leg, L_FOOTHOLD] = tx
        legs[leg, L_FOOTHOLD + 1] = ty
        legs[leg, L_FOOTHOLD + 2] = ground_height_at(code, tparams, hf, tx, ty) + p[P_FOOT_RADIUS]

    # body reference at the end of the hold
    z_sum = 0.0
    for leg in range(4):
        col = L_FOOTHOLD if legs[leg, L_SWING] > 0.0 else L_ANCHOR
        z_sum += legs[leg, col + 2]
    z_target = z_sum / 4.0 + p[P_H0]
    if stairs and code != 0:
        z_target = window_ground(code, tparams, hf, px, py, 0.5 * p[P_HIP_DX]) + p[P_H0]
    s[S_Z_REF] += dt / (p[P_HEIGHT_FILTER] + dt) * (z_target - s[S_Z_REF])
    heading_err = _heading_error(s, yaw_pred, hold)
    s[S_YAW_REF] = yaw_pred + min(max(heading_err, -p[P_YAW_CLIP]), p[P_YAW_CLIP])
    cy, sy = math.cos(s[S_YAW_REF]), math.sin(s[S_YAW_REF])
    lim = p[P_REF_LEAD]
    s[S_X_REF] = min(max(s[S_X_REF] + (cy * vcmd[0] - sy * vcmd[1]) * dt, px - lim), px + lim)
    s[S_Y_REF] = min(max(s[S_Y_REF] + (sy * vcmd[0] + cy * vcmd[1]) * dt, py - lim), py + lim)
    pitch = 0.0
    if code != 0:
        half = 0.5 * p[P_HIP_DX]
        if stairs:
            win = p[P_PITCH_WINDOW]
            g_front = window_ground(code, tparams, hf, px + c * half, py + sn * half, win)
            g_rear = window_ground(code, tparams, hf, px - c * half, py - sn * half, win)
        else:
            g_front = ground_height_at(code, tparams, hf, px + c * half, py + sn * half)
            g_rear = ground_height_at(code, tparams, hf, px - c * half, py - sn * half)
        pitch = math.atan2(g_front - g_rear, p[P_HIP_DX])
    cp, sp = math.cos(pitch), math.sin(pitch)
    # R_ref = Rz(yaw_ref) @ Ry(-pitch): nose up for an uphill pitch
    ref = np.empty((3, 3))
    ref[0, 0], ref[0, 1], ref[0, 2] = cy * cp, -sy, -cy * sp
    ref[1, 0], ref[1, 1], ref[1, 2] = sy * cp, cy, -sy * sp
    ref[2, 0], ref[2, 1], ref[2, 2] = sp, 0.0, cp

    q_target = np.empty(12)
    target = np.empty(3)
    delta = np.empty(3)
    for leg in range(4):
        if legs[leg, L_SWING] > 0.0:
            u = (legs[leg, L_SWING_T] + dt) / p[P_T_SWING]
            if stairs:  # rise (almost) to the apex before moving across
                w_xy = _smooth((u - p[P_LIFT_FIRST]) / (0.85 - p[P_LIFT_FIRST]))
            else:
                w_xy = _smooth((u - 0.15) / 0.7)
            z0 = legs[leg, L_LIFTOFF + 2]
            z1 = legs[leg, L_FOOTHOLD + 2]
            if stairs:
                top = max(z0, z1) + p[P_STAIR_CLEARANCE] + (p[P_REAR_CLEARANCE] if leg >= 2
                                                             else 0.0)
            else:
                top = max(z0, z1) + p[P_APEX]
            if u < 0.7:
                wz_pt = z0 + (top - z0) * _smooth(u / 0.35)
            else:
                wz_pt = top + (z1 - top) * _smooth((u - 0.7) / 0.3)
                wz_pt -= min(max(u - 1.0, 0.0), p[P_EXTRA_U]) / p[P_EXTRA_U] * p[P_MAX_DESCENT]
            delta[0] = legs[leg, L_LIFTOFF] + w_xy * (legs[leg, L_FOOTHOLD]
                                                     - legs[leg, L_LIFTOFF]) - px
            delta[1] = legs[leg, L_LIFTOFF + 1] + w_xy * (legs[leg, L_FOOTHOLD + 1]
                                                         - legs[leg, L_LIFTOFF + 1]) - py
            delta[2] = wz_pt - pz
            for k in range(3):
                target[k] = rot[0, k] * delta[0] + rot[1, k] * delta[1] + rot[2, k] * delta[2]
        else:
            delta[0] = legs[leg, L_ANCHOR] - s[S_X_REF]
            delta[1] = legs[leg, L_ANCHOR + 1] - s[S_Y_REF]
            delta[2] = legs[leg, L_ANCHOR + 2] - s[S_Z_REF]
            for k in range(3):
                target[k] = ref[0, k] * delta[0] + ref[1, k] * delta[1] + ref[2, k] * delta[2]
        leg_ik(p, hip, lateral, leg, target, q_target)

    # gravity (and yaw) feed-forward through -J^T f on stance legs, as tau / kp
    n_stance = 0
    r2_sum = 0.0
    stance = np.empty(4, dtype=np.bool_)
    for leg in range(4):
        stance[leg] = legs[leg, L_SWING] == 0.0
        if stance[leg]:
            n_stance += 1
            rx = feet[leg, 0] - base[0]
            ry = feet[leg, 1] - base[1]
            r2_sum += rx * rx + ry * ry
    if n_stance > 0:
        torque_scale = 0.0
        if n_stance >= 2 and p[P_YAW_KP] > 0.0:
            err = _heading_error(s, yaw, hold)
            torque = p[P_YAW_INERTIA] * (p[P_YAW_KP] * err - p[P_YAW_KD] * (yaw_rate - vcmd[2]))
            torque_scale = torque / max(r2_sum, 1e-6)
        share = np.empty(4)
        support_weights(feet, stance, com[0], com[1], p[P_BALANCE], share)
        f_world = np.empty(3)
        f_body = np.empty(3)
        tau = np.empty(3)
        for leg in range(4):
            if not stance[leg]:
                continue
            rx = feet[leg, 0] - base[0]
            ry = feet[leg, 1] - base[1]
            f_world[0] = -torque_scale * ry
            f_world[1] = torque_scale * rx
            f_world[2] = p[P_MASS] * GRAVITY * share[leg]
            for k in range(3):
                f_body[k] = rot[0, k] * f_world[0] + rot[1, k] * f_world[1] + rot[2, k] * f_world[2]
            leg_gravity_torque(p, lateral, leg, q, f_body, tau)
            for k in range(3):
                q_target[3 * leg + k] += tau[k] / kp[3 * leg + k]

    for leg in range(4):
        if legs[leg, L_SWING] > 0.0:
            legs[leg, L_SWING_T] += dt
        else:
            legs[leg, L_SWING_T] = 0.0
    for j in range(12):
        action[j] = (q_target[j] - q_default[j]) * p[P_INV_SCALE]


@njit
def trot_step_frame(p, hip, lateral, nominal_xy, kp, q_default, code, tparams, hf, frame, s,
                    legs, action) -> None:
    """:func:`trot_step` reading every input from one LocoEnv frame (fewer arguments)."""
    trot_step(p, hip, lateral, nominal_xy, kp, q_default, code, tparams, hf,
              frame[O_JOINT_POS:O_JOINT_POS + 12], frame[O_COMMAND:O_COMMAND + 3],
              frame[O_BASE_QUAT:O_BASE_QUAT + 4], frame[O_BASE_POS:O_BASE_POS + 3],
              frame[O_LIN_VEL:O_LIN_VEL + 3], frame[O_ANG_VEL:O_ANG_VEL + 3],
              frame[O_FOOT_POS:O_FOOT_POS + 12], frame[O_FORCE:O_FORCE + 4],
              frame[O_COM:O_COM + 3], s, legs, action)
