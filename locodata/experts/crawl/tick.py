"""One ordinary control step of the crawl in a single compiled call: sense, phase check, action.

At most control steps the crawl's phase machine does nothing but wait (a shift running, the
body settling, a foot in flight, a foothold loading). :func:`crawl_tick` reads the frame
(:func:`~locodata.experts.crawl.kernels.crawl_sense_frame`), decides whether this step
is such a step, and if so computes its action
(:func:`~locodata.experts.crawl.kernels.crawl_command`). It returns False on the steps
where the phase changes (or might: any comparison closer to its threshold than
:data:`AMBIGUOUS` is left to Python, whose ``math.hypot`` may differ from C's in the last
bit), and :class:`~locodata.experts.crawl.expert.StairsExpert` then runs its Python phase
machine as before. Either way the episode is the same, bit for bit.

The expert's constants travel in one float64 array (:func:`tick_constants`, offsets ``C_*``)
and its sensed state in another (offsets ``S_*``), so the call has few arguments: numba's
per-argument dispatch cost, paid at every control step, is what this module saves.
"""

from __future__ import annotations

import math

import numpy as np

from locodata.experts.crawl.geometry import support_margin
from locodata.experts.crawl.kernels import crawl_command, crawl_sense_frame
from locodata.sim.kernels import njit

#: phase codes of the crawl (``StairsExpert.phase`` "" / shift / settle / swing / load)
P_NONE, P_SHIFT, P_SETTLE, P_SWING, P_LOAD = 0, 1, 2, 3, 4

# offsets into the constants array
C_HIP, C_LATERAL, C_KP, C_Q_DEFAULT, C_WEIGHTS, C_INERTIA = 0, 12, 16, 28, 40, 45
(C_L1, C_L2, C_REACH_MIN, C_REACH_MAX, C_INV_SCALE, C_MASS, C_DAMPING_V, C_DAMPING_W,
 C_COM_GAIN, C_COM_LIMIT, C_TOUCH_FORCE, C_LOADED_FORCE, C_SETTLE_MARGIN, C_SETTLE_SPEED,
 C_SETTLE_TIMEOUT, C_ABORT_MARGIN, C_TOUCH_RADIUS, C_RADIUS, C_MAX_RETRIES, C_LOAD_TIME,
 C_FRICTION) = range(48, 69)
N_CONSTANTS = 69

# offsets into the sensed-state array: joint angles (4, 3), trunk position, feet (4, 3),
# foot forces (4), trunk rotation (3, 3), world velocity, world angular velocity, CoM, and
# the CoM offset of the desired joint angles
S_Q, S_BASE, S_FEET, S_FORCE, S_ROT, S_V, S_OMEGA, S_COM, S_COM_OFFSET = (
    0, 12, 15, 27, 31, 40, 43, 46, 49)
N_SENSED = 52

#: relative distance to a threshold under which a ``math.hypot`` comparison goes to Python
AMBIGUOUS = 1e-9


def tick_constants(legs, kp: np.ndarray, q_default: np.ndarray, weights: np.ndarray,
                   inertia: np.ndarray, inv_scale: float, mass: float, radius: float,
                   touch_force: float, loaded_force: float, params, friction: float) -> np.ndarray:
    """The constants array of one crawl expert (see the ``C_*`` offsets)."""
    c = np.zeros(N_CONSTANTS)
    c[C_HIP:C_HIP + 12] = np.asarray(legs.hip, np.float64).reshape(12)
    c[C_LATERAL:C_LATERAL + 4] = legs.lateral
    c[C_KP:C_KP + 12] = np.asarray(kp, np.float64).reshape(12)
    c[C_Q_DEFAULT:C_Q_DEFAULT + 12] = q_default
    c[C_WEIGHTS:C_WEIGHTS + 5] = weights
    c[C_INERTIA:C_INERTIA + 3] = inertia
    p = params
    values = {C_L1: legs.l1, C_L2: legs.l2, C_REACH_MIN: legs.reach_min,
              C_REACH_MAX: legs.reach_max, C_INV_SCALE: inv_scale, C_MASS: mass,
              C_DAMPING_V: p.damping_v, C_DAMPING_W: p.damping_w, C_COM_GAIN: p.com_gain,
              C_COM_LIMIT: p.com_correction, C_TOUCH_FORCE: touch_force,
              C_LOADED_FORCE: loaded_force, C_SETTLE_MARGIN: p.settle_margin * p.inset,
              C_SETTLE_SPEED: p.settle_speed, C_SETTLE_TIMEOUT: p.settle_timeout,
              C_ABORT_MARGIN: p.abort_margin, C_TOUCH_RADIUS: p.touch_radius, C_RADIUS: radius,
              C_MAX_RETRIES: p.max_retries, C_LOAD_TIME: p.load_time, C_FRICTION: friction}
    for index, value in values.items():
        c[index] = float(value)
    return c


@njit
def _near(value, threshold):
    return abs(value - threshold) <= AMBIGUOUS * max(abs(threshold), 1e-6)


@njit
def _settle_waits(c, feet, force, v, com, leg):
    """True when the settle phase surely goes on (the body does not yet stand on three feet)."""
    if support_margin(com, feet, leg) < c[C_SETTLE_MARGIN]:
        return True
    speed = math.hypot(v[0], v[1])
    if _near(speed, c[C_SETTLE_SPEED]):
        return False
    if speed >= c[C_SETTLE_SPEED]:
        return True
    for i in range(4):
        if i != leg and not force[i] > c[C_LOADED_FORCE]:
            return True
    return False


@njit
def _swing_goes_on(c, t, feet, force, com, leg, times, points, foothold, repeat, retries):
    """True when the swing surely goes on (no touchdown, abort, retry or time-out now)."""
    n = times.shape[0]
    above = times[n - 2]
    mid_move = 0.5 * (times[1] + above)
    touching = force[leg] > c[C_TOUCH_FORCE]
    if touching:
        if t >= above:
            return False
        if feet[leg, 2] < foothold[2] + 0.5 * c[C_RADIUS]:
            distance = math.hypot(feet[leg, 0] - foothold[0], feet[leg, 1] - foothold[1])
            if distance < c[C_TOUCH_RADIUS] or _near(distance, c[C_TOUCH_RADIUS]):
                return False
    if not repeat and t < mid_move:
        if support_margin(com, feet, leg) < c[C_ABORT_MARGIN]:
            return False
    lifted = feet[leg, 2] > points[0, 2] + 0.01
    if touching and lifted and t < above and retries < c[C_MAX_RETRIES]:
        return False
    return not t >= times[n - 1] + 0.3


@njit
def crawl_tick(frame, c, sensed, q_des, stance, in_swing, com_correction, ref_vel, anchor,
               shift, ref_pos, swing_times, swing_points, foothold, action, t, phase,
               phase_t0, swing_leg, repeat, retries, yaw, ref_pitch, dt):
    """Sense ``frame`` into ``sensed`` (and ``stance`` = not ``in_swing``); when the phase
    machine has nothing to do at ``t + dt``, also write this step's ``action`` (and the CoM
    integral, the reference velocity and ``q_des``) and return True. False: nothing but the
    sensing was done, and the caller runs the phase machine."""
    hip = c[C_HIP:C_HIP + 12].reshape(4, 3)
    lateral = c[C_LATERAL:C_LATERAL + 4]
    weights = c[C_WEIGHTS:C_WEIGHTS + 5]
    q = sensed[S_Q:S_Q + 12].reshape(4, 3)
    base = sensed[S_BASE:S_BASE + 3]
    feet = sensed[S_FEET:S_FEET + 12].reshape(4, 3)
    force = sensed[S_FORCE:S_FORCE + 4]
    rot = sensed[S_ROT:S_ROT + 9].reshape(3, 3)
    v = sensed[S_V:S_V + 3]
    omega = sensed[S_OMEGA:S_OMEGA + 3]
    com = sensed[S_COM:S_COM + 3]
    com_offset = sensed[S_COM_OFFSET:S_COM_OFFSET + 3]
    crawl_sense_frame(frame, q_des, hip, lateral, c[C_L1], c[C_L2], weights, q, base, feet,
                      force, rot, v, omega, com, com_offset)
    for i in range(4):
        stance[i] = not in_swing[i]
    t_next = t + dt
    if phase == P_SHIFT:
        ordinary = t_next < shift[8] + shift[9]
    elif phase == P_SETTLE:
        ordinary = (not t_next - phase_t0 > c[C_SETTLE_TIMEOUT]
                    and _settle_waits(c, feet, force, v, com, swing_leg))
    elif phase == P_SWING:
        ordinary = _swing_goes_on(c, t_next, feet, force, com, swing_leg, swing_times,
                                  swing_points, foothold, repeat, retries)
    elif phase == P_LOAD:
        ordinary = not t_next - phase_t0 >= c[C_LOAD_TIME]
    else:
        ordinary = False
    if not ordinary:
        return False
    crawl_command(t_next, dt, True, shift, c[C_COM_GAIN], c[C_COM_LIMIT], com_correction, com,
                  com_offset, yaw, ref_pos, ref_pitch, in_swing[swing_leg], swing_times,
                  swing_points, q, rot, base, v, omega, feet, ref_vel, anchor, in_swing, stance,
                  hip, lateral, c[C_L1], c[C_L2], c[C_REACH_MIN], c[C_REACH_MAX],
                  c[C_KP:C_KP + 12].reshape(4, 3), c[C_Q_DEFAULT:C_Q_DEFAULT + 12],
                  c[C_INV_SCALE], c[C_MASS], c[C_INERTIA:C_INERTIA + 3], c[C_DAMPING_V],
                  c[C_DAMPING_W], c[C_FRICTION], action, q_des)
    return True
