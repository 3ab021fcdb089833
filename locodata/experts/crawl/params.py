"""The crawl's tunable constants (:class:`CrawlParams`), planner fields included.

Example:
    >>> from dataclasses import replace
    >>> replace(CrawlParams(), predict=False).predict
    False
"""

from __future__ import annotations

from dataclasses import dataclass

from locodata.experts.crawl.plan import PlannerSettings


@dataclass(frozen=True)
class CrawlParams(PlannerSettings):
    """Tunable constants of the crawl (lengths in metres, times in seconds).

    The planner's fields (stride, lead, margins, inset, reach, search grids, ...) are those of
    :class:`~locodata.experts.crawl.plan.PlannerSettings`; the others:

    Attributes:
        zmp_fraction: ZMP excursion allowed during a shift, as a fraction of ``inset``.
        min_shift_time: shortest shift.
        settle_margin: CoM margin needed before lifting, as a fraction of ``inset``.
        settle_speed: body speed below which the robot counts as settled.
        settle_timeout: lift anyway after settling this long.
        lift_speed, move_speed: swing speeds (scaled by √(L/0.44)).
        overshoot: how far below the foothold the swing keeps descending.
        retry_raise: extra apex after an early contact; ``max_retries`` of them.
        load_time: hold after touchdown.
        abort_margin: CoM margin below which a swing is aborted (foot put straight down).
        touch_radius: a contact this close to the foothold (xy) counts as touchdown.
        com_gain: integral gain (1/s) pulling the measured CoM onto its reference.
        com_correction: largest integral correction of the CoM reference.
        damping_v, damping_w: stance feed-forward damping rates.
        skip_infeasible: when the next leg's plan scores below ``feasible_score``, try the
            following legs of the order RL, FL, RR, FR (at most two skipped).
        restep_after: after this many aborted swings of one leg in a row, step the least
            loaded other foot instead (0: never).
        predict: check each leg step by rollouts (:mod:`~locodata.experts.crawl.predict`).
        episode_search: when the runner offers an episode control, check each leg step on the
            episode itself instead of by rollouts, going back when it fails
            (:mod:`~locodata.experts.crawl.search`; needs ``predict``).
        step_back: with ``episode_search``, when every candidate of a leg step fails,
            reopen the leg step before it with its next candidate, at most this many times
            per leg step (``True``: 1; ``False``: 0, keep the cheapest failed candidate).
        predict_steps: leg steps each rollout covers (the candidate step and the next).
        predict_seconds: longest rollout.
        predict_pitch: extra trunk pitch (deg) of the pitched-up alternatives.
        predict_height: extra trunk height (leg lengths) of the raised alternatives.
    """

    zmp_fraction: float = 0.7
    min_shift_time: float = 0.3
    settle_margin: float = 0.6
    settle_speed: float = 0.08
    settle_timeout: float = 1.5
    lift_speed: float = 0.6
    move_speed: float = 0.8
    overshoot: float = 0.06
    retry_raise: float = 0.03
    max_retries: int = 3
    load_time: float = 0.06
    abort_margin: float = -0.01
    touch_radius: float = 0.04
    com_gain: float = 2.0
    com_correction: float = 0.05
    damping_v: float = 4.0
    damping_w: float = 4.0
    skip_infeasible: bool = False
    feasible_score: float = 0.0
    restep_after: int = 2
    predict: bool = True
    episode_search: bool = True
    step_back: int = 1
    predict_steps: int = 2
    predict_seconds: float = 5.0
    predict_pitch: tuple[float, ...] = (6.0,)
    predict_height: tuple[float, ...] = (0.06,)
