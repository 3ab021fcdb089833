"""The crawl's leg-step check done in the episode itself: try a step, go back if it fails.

:class:`~locodata.experts.crawl.predict.RolloutPredictor` checks every leg step by
simulating it (and the next one) in a private copy of the world before the real episode
takes it: about 2.4× the episode's own physics, since nearly every nominal step passes. When
the runner offers an :class:`~locodata.experts.episode_control.EpisodeControl` (``locodata
collect``, ``locodata eval``, the stair benchmark all do), :class:`LegStepSearch` runs the
same check on the real episode instead: at each leg step it sets a checkpoint and lets the
nominal step run; the window closes when the expert plans the step after next (or after
``predict_seconds``), and it is judged as a rollout would be (no fall, no aborted swing, roll
under 10°, forward progress). A failed window rewinds the episode to its checkpoint and
tries the next candidate. When every candidate failed, the leg step before is reopened
with its next candidate (the dead end may have begun there; its checkpoint is held until the
next step is kept), at most ``step_back`` times per leg step (default once); failing that,
the cheapest is run again and kept (the last one tried is kept where it is, when it is the
cheapest). A fall ends the episode only when no open window
is left to retry.

The trajectory kept is one continuous episode under the env's seeded DART noise and pushes
(restoring a checkpoint replays the same noise), so the candidates are judged on the noise
the episode really has, where the rollouts judged them without noise. The branches given up
cost physics (``EpisodeControl.steps_given_up``) but, with nominal steps passing ~95 % of the
time, far less than rollouts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from locodata.experts.crawl.plan import StepPlan
from locodata.experts.crawl.predict import FALL_COST, MAX_ROLL_DEG, LegContact

if TYPE_CHECKING:
    from locodata.experts.crawl.expert import StairsExpert
    from locodata.experts.episode_control import EpisodeControl


@dataclass
class _Window:
    """One leg step under trial: its checkpoint, candidates and what the current one did."""

    token: int
    state: StairsExpert  # the expert just before the step was applied
    leg: int
    com_now: np.ndarray
    pitch_now: float
    options: list[StepPlan]
    x0: float
    index: int = 0
    final: bool = False
    reopens: int = 0
    costs: list[float] = field(default_factory=list)
    stop_at: int = 0
    aborts0: int = 0
    steps0: int = 0


class LegStepSearch:
    """Checks a crawl expert's leg steps on the running episode (see the module docstring).

    Args:
        control: the running episode's control.
        params: the expert's :class:`~locodata.experts.crawl.params.CrawlParams`.
    """

    def __init__(self, control: EpisodeControl, params) -> None:
        self.control = control
        self.params = params
        self.contact = LegContact(control.env)
        self.windows: list[_Window] = []
        self.horizon = int(round(params.predict_seconds / control.env.dt))
        # per env step (index = steps taken): |projected gravity y| and leg-terrain contact;
        # a rewind overwrites the steps given up
        self.roll = np.zeros(control.env.max_steps + 1)
        self.touch = np.zeros(control.env.max_steps + 1, dtype=bool)
        self.resume_window: _Window | None = None
        self.parent: _Window | None = None  # the last window kept (its checkpoint held)

    # ------------------------------------------------------------------------- windows
    def start(self, expert: StairsExpert, options: list[StepPlan], leg: int,
              com_now: np.ndarray, pitch_now: float) -> StepPlan | None:
        """A new leg step: close the windows it ends, then open its own (a checkpoint).

        Returns the candidate to run, or None when a closed window asked for a rewind (the
        action of this act is then discarded).
        """
        self._close_due(expert, planning=True)
        if self.control.pending:
            return None
        x0 = float(expert._last[1]["base_pos"][0])
        window = _Window(token=self.control.checkpoint(), state=expert.clone(), leg=leg,
                         com_now=com_now.copy(), pitch_now=pitch_now, options=options, x0=x0)
        self.windows.append(window)
        self._arm(expert, window, plans_after=expert.plans_made + 1)
        return options[0]

    def _arm(self, expert: StairsExpert, window: _Window, plans_after: int) -> None:
        window.stop_at = plans_after + self.params.predict_steps - 1
        window.aborts0 = expert.aborts
        window.steps0 = self.control.env.steps

    def observe(self, expert: StairsExpert, observation: dict[str, np.ndarray]) -> None:
        """After each env step: update the open windows and close the ones that ran out."""
        if not self.windows:
            return
        env = self.control.env
        self.roll[env.steps] = abs(float(observation["projected_gravity"][1]))
        self.touch[env.steps] = self.contact.touching(env.data)
        # Windows are judged whole even once an abort or a roll past the limit has failed
        # them: when every candidate fails, the cheapest over the whole window is kept, and
        # judging early (on part of the window) lost 3 of 20 such Go1 17 cm episodes.
        if env.steps - self.windows[0].steps0 >= self.horizon:  # the oldest runs out first
            self._close_due(expert, planning=False)

    def _close_due(self, expert: StairsExpert, planning: bool) -> None:
        next_plans = expert.plans_made + (1 if planning else 0)
        steps = self.control.env.steps
        for w in list(self.windows):
            if next_plans > w.stop_at or steps - w.steps0 >= self.horizon:
                if self._judge(expert, w, fell=False):
                    return

    def ending(self, expert: StairsExpert, termination: str | None) -> None:
        """The episode would end: a fall fails the oldest open window; otherwise all pass."""
        env = self.control.env
        observation, _ = env.observation()  # the last step, which no act has seen
        self.roll[env.steps] = abs(float(observation["projected_gravity"][1]))
        self.touch[env.steps] = self.contact.touching(env.data)
        if termination in ("fall", "off_course"):  # leaving the staircase fails like a fall
            for w in list(self.windows):  # oldest first; a window already final is kept
                if self._judge(expert, w, fell=True):
                    return
        for w in self.windows:
            self.control.release(w.token)
        self.windows.clear()
        if self.parent is not None:
            self.control.release(self.parent.token)
            self.parent = None

    def _judge(self, expert: StairsExpert, w: _Window, fell: bool) -> bool:
        """Judge window ``w``; keep it or rewind to it. Returns True when rewinding."""
        env = self.control.env
        horizon = self.horizon
        steps = env.steps - w.steps0
        seen = slice(w.steps0 + 1, env.steps + 1)
        max_roll = float(self.roll[seen].max()) if steps > 0 else 0.0
        contact_steps = int(self.touch[seen].sum())
        roll = math.degrees(math.asin(min(max_roll, 1.0)))
        progress = float(expert._last[1]["base_pos"][0]) - w.x0
        aborts = expert.aborts - w.aborts0
        cost = (FALL_COST * fell + 10.0 * max(horizon - steps, 0) * fell / horizon
                + 5.0 * contact_steps * env.dt + 5.0 * aborts + roll / 10.0
                - progress / max(expert.leg, 1e-9))
        ok = not fell and aborts == 0 and roll < MAX_ROLL_DEG and progress > 0.0
        if ok or w.final:
            self._keep(w)
            return False
        w.costs.append(cost)
        if w.index + 1 < len(w.options):
            w.index += 1
        elif self._backtrack(w):
            return True
        else:
            best = int(np.argmin(w.costs))
            if best == w.index:
                self._keep(w)  # the branch now running is the cheapest: keep it as it is
                return False
            w.index, w.final = best, True
        self._rewind_to(w)
        return True

    def _keep(self, w: _Window) -> None:
        """Accept ``w``; its checkpoint stays as the parent the next window may go back to."""
        self.windows.remove(w)
        if self.parent is not None:
            self.control.release(self.parent.token)
        self.parent = w

    def _backtrack(self, w: _Window) -> bool:
        """Every candidate of ``w`` failed: reopen the leg step before it with that step's
        next candidate, since the dead end may have begun there (at most ``step_back`` times
        per leg step). False when there is none to try."""
        parent = self.parent
        if (parent is None or parent.final or parent.reopens >= int(self.params.step_back)
                or parent.index + 1 >= len(parent.options)):
            return False
        self.windows.remove(w)
        self.control.release(w.token)
        parent.costs.append(min(w.costs))  # its kept candidate led here
        parent.index += 1
        parent.reopens += 1
        self.parent = None
        self.windows.insert(0, parent)
        self._rewind_to(parent)
        return True

    def _rewind_to(self, w: _Window) -> None:
        for newer in self.windows[self.windows.index(w) + 1:]:
            self.control.release(newer.token)
        del self.windows[self.windows.index(w) + 1:]
        self.control.rewind(w.token)
        self.resume_window = w

    # -------------------------------------------------------------------------- resume
    def resume(self, expert: StairsExpert) -> StepPlan:
        """Put ``expert`` back in the window's state and return the candidate to run now."""
        w = self.resume_window
        assert w is not None
        self.resume_window = None
        expert.restore_from(w.state)
        self._arm(expert, w, plans_after=expert.plans_made + 1)
        return w.options[w.index]
