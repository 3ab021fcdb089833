"""Kill tests: run a ``locodata`` command, SIGKILL it at a chosen point, check what is left.

A point is either the K-th filesystem event of the command (see :mod:`rel_killhook`: every
gap between two changes on disk can be hit) or a wall-clock delay. After the kill:

- the target is *absent* (nothing a reader would open), *complete* (validates, and holds exactly
  what an uninterrupted run writes) or *resumable* (a valid dataset of finished episodes that
  ``--resume`` / re-running completes);
- every dataset that existed before (sources, or the previous version at the target) is
  byte-for-byte unchanged;
- running the resume command then yields the complete target, and ``validate`` passes.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rel_targets import tree_digest

HERE = Path(__file__).resolve().parent
CHILD = "import rel_killhook; rel_killhook.main()"


class KillFailure(AssertionError):
    """A kill point broke a promise."""


@dataclass
class Scenario:
    """One command under test, set up in a fresh folder for every kill point."""

    name: str
    setup: Callable[[Path], dict]  # work dir -> {"argv", "resume", "target", "protected"}
    kind: str = "staged"  # staged (absent|complete) | resumable (collect) | published
    reference: dict = field(default_factory=dict)


def run_child(argv: list[str], *, kill_at: int = 0, delay: float | None = None,
              count_file: Path | None = None, timeout: float = 300.0) -> int:
    """Run the CLI in a child; kill it at event ``kill_at`` or after ``delay`` seconds."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH",
                                                                                 "")]),
               LOCODATA_KILL_AT=str(kill_at), HF_HUB_OFFLINE="1")
    if count_file is not None:
        env["LOCODATA_KILL_COUNT_FILE"] = str(count_file)
    proc = subprocess.Popen([sys.executable, "-c", CHILD, *argv], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        if delay is not None:
            try:
                proc.wait(delay)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        raise KillFailure(f"{argv[:2]} hung for {timeout} s") from None
    finally:
        err = proc.stderr.read().decode(errors="replace")
        proc.stderr.close()
    if proc.returncode not in (0, -signal.SIGKILL):
        raise KillFailure(f"{' '.join(argv[:3])}: exit {proc.returncode}: {err[-2000:]}")
    return proc.returncode


def dataset_state(path: Path) -> tuple[str, str]:
    """``(state, detail)``: absent | valid (no validation errors) | broken."""
    import locodata

    if not (path / "locodata.json").exists():
        return "absent", ""
    errors = [str(p) for p in locodata.validate(path) if p.severity == "error"]
    return ("broken", "; ".join(errors[:3])) if errors else ("valid", "")


def content_digest(path: Path, kind: str) -> str:
    """What "complete" means per target: the dataset's content, or the files of an export."""
    from rel_targets import dataset_digest

    if (path / "locodata.json").exists():
        return dataset_digest(str(path))
    return tree_digest(str(path)) if path.exists() else ""


def reference_run(sc: Scenario, work: Path) -> int:
    """Run the scenario uninterrupted, record its result and how many events it has.

    Use the same ``work`` folder as the kill points: outputs may record their sources' paths.
    """
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    spec = sc.setup(work)
    count = work / "events"
    rc = run_child(spec["argv"], count_file=count)
    if rc != 0:
        raise KillFailure(f"{sc.name}: the uninterrupted run failed")
    target = spec["target"]
    sc.reference.update(digest=content_digest(target, sc.kind), events=int(count.read_text()))
    if (target / "locodata.json").exists() and dataset_state(target)[0] != "valid":
        raise KillFailure(f"{sc.name}: the uninterrupted run's output does not validate")
    shutil.rmtree(work)
    return sc.reference["events"]


def check_kill_point(sc: Scenario, work: Path, *, kill_at: int = 0,
                     delay: float | None = None) -> dict:
    """Kill the scenario at one point, check the promises, resume, check again."""
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    spec = sc.setup(work)
    target: Path = spec["target"]
    protected = {str(p): tree_digest(str(p)) for p in spec["protected"]}
    where = f"{sc.name} kill_at={kill_at}" if delay is None else f"{sc.name} delay={delay:.3f}s"
    started = time.perf_counter()
    rc = run_child(spec["argv"], kill_at=kill_at, delay=delay)
    state = _state_after_kill(sc, target, where)
    for path, digest in protected.items():
        if tree_digest(path) != digest:
            raise KillFailure(f"[{where}] a dataset that existed before was changed: {path}")
    if not (state == "complete" and sc.kind in ("staged", "export")):  # these refuse to
        run_child(spec["resume"])  # overwrite a complete target without --overwrite
    final, detail = dataset_state(target) if sc.kind != "export" else ("valid", "")
    if final != "valid" or content_digest(target, sc.kind) != sc.reference["digest"]:
        raise KillFailure(f"[{where}] after resuming, the target is {final} and"
                          f" {'differs from' if final == 'valid' else 'not'} the uninterrupted"
                          f" result {detail}")
    for path, digest in protected.items():
        if path != str(target) and tree_digest(path) != digest:
            raise KillFailure(f"[{where}] resuming changed a source dataset: {path}")
    leftovers = sorted(p.name for p in target.parent.iterdir()
                       if p.name.startswith(f".{target.name}."))
    return {"killed": rc != 0, "state": state, "leftovers": leftovers,
            "seconds": round(time.perf_counter() - started, 2)}


def _state_after_kill(sc: Scenario, target: Path, where: str) -> str:
    if sc.kind in ("replace", "published-update"):  # over an older dataset: old, new, absent
        state, detail = dataset_state(target)
        if state == "absent" and sc.kind == "published-update":
            return "absent"  # the update retired the old manifest, re-running completes it
        if state == "valid" and content_digest(target, sc.kind) == sc.reference.get("old"):
            return "old"
        if state == "valid" and content_digest(target, sc.kind) == sc.reference["digest"]:
            return "complete"
        raise KillFailure(f"[{where}] neither the old nor the new dataset is at the target"
                          f" ({state} {detail})")
    if sc.kind == "export":  # a non-locodata folder, moved into place complete or not at all
        if not target.exists():
            return "absent"
        if tree_digest(str(target)) != sc.reference["digest"]:
            raise KillFailure(f"[{where}] the export target exists but is incomplete")
        return "complete"
    state, detail = dataset_state(target)
    if state == "broken":
        raise KillFailure(f"[{where}] the target is a broken dataset: {detail}")
    if state == "absent":
        if sc.kind == "staged" and target.exists() and any(target.iterdir()):
            raise KillFailure(f"[{where}] a partial target was left: {sorted(os.listdir(target))}")
        return "absent"
    if content_digest(target, sc.kind) == sc.reference["digest"]:
        return "complete"
    if sc.kind == "resumable":
        return "resumable"
    raise KillFailure(f"[{where}] the target validates but is not the complete result")


def summary_line(results: list[dict]) -> str:
    states: dict[str, int] = {}
    for r in results:
        states[r["state"]] = states.get(r["state"], 0) + 1
    return json.dumps({"points": len(results), "killed": sum(r["killed"] for r in results),
                       "states": states})
