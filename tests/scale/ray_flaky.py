"""A test expert for the Ray backend: the trot, except that planned episodes fail.

``$LOCODATA_FLAKY_DIR/plan.json`` maps an episode seed to ``crash`` (the worker process dies on
the first attempt), ``raise`` (an exception on the first attempt) or ``always`` (an exception on
every attempt); every attempt appends a line to ``attempts-<seed>``. Ray workers register it
through the ``worker_process_setup_hook`` ``ray_flaky.register``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from locodata.experts import register_expert
from locodata.experts.trot.expert import TrotExpert


def flaky_dir() -> Path:
    return Path(os.environ["LOCODATA_FLAKY_DIR"])


def attempts(seed: int) -> int:
    path = flaky_dir() / f"attempts-{seed}"
    return len(path.read_text().splitlines()) if path.exists() else 0


def set_plan(plan: dict[int, str]) -> None:
    for old in flaky_dir().glob("attempts-*"):
        old.unlink()
    (flaky_dir() / "plan.json").write_text(json.dumps({str(k): v for k, v in plan.items()}))


class FlakyTrot(TrotExpert):
    """Same actions as the trot (and the same name in the dataset)."""

    def reset(self, robot, terrain, seed=None) -> None:
        plan_file = flaky_dir() / "plan.json"
        mode = json.loads(plan_file.read_text()).get(str(seed)) if plan_file.exists() else None
        if mode is not None:
            before = attempts(seed)
            with open(flaky_dir() / f"attempts-{seed}", "a") as f:
                f.write(f"{os.getpid()}\n")
                f.flush()
                os.fsync(f.fileno())
            if mode == "crash" and before == 0:
                os._exit(1)
            if mode == "always" or (mode == "raise" and before == 0):
                raise RuntimeError(f"planned failure of the episode with seed {seed}")
        super().reset(robot, terrain, seed=seed)


def register() -> None:
    register_expert("flaky", FlakyTrot, overwrite=True)
