"""Replay determinism: re-simulate recorded episodes from their seed and applied actions.

A collected episode stores its seed, its perturbation record (DART noise level, the push
schedule, the start pose) and the action actually applied at every step (``action_applied``;
``action`` when no noise was applied). Resetting :class:`~locodata.sim.LocoEnv` with the seed
and stepping those actions must reproduce the recorded observations; ``locodata validate
--replay N`` checks N episodes this way and reports each one that diverges.

Example:
    >>> from locodata.sim.replay import check_replay
    >>> [str(p) for p in check_replay("pool/", episodes=4)]   # doctest: +SKIP
    []
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from locodata.dataset.opener import open_dataset
from locodata.dataset.validate import Problem
from locodata.errors import LocoDataError
from locodata.format.files import MANIFEST_NAME
from locodata.sim.env import LocoEnv
from locodata.sim.robot_model import simulator_record

OBS_KEYS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")
DEFAULT_ATOL = 1e-5


def check_replay(uri: str | os.PathLike, *, episodes: int, seed: int = 0,
                 atol: float = DEFAULT_ATOL) -> list[Problem]:
    """Re-simulate up to ``episodes`` sim episodes (a seeded choice) and compare observations.

    Returns one error per episode whose replay differs by more than ``atol`` (naming the first
    frame and feature that differ), or whose perturbation cannot be re-drawn from its seed, and
    a warning when the dataset has no replayable episodes.
    """

    ds = open_dataset(uri)
    rows = [r for r in ds.episode_rows() if r["seed"] is not None and r["perturbation"]]
    if not rows:
        return [Problem("warning", "episodes.parquet", "no sim episodes to replay (needs a seed"
                        " and a perturbation record, as locodata collect writes)")]
    rng = np.random.default_rng(seed)
    picked = sorted(rng.choice(len(rows), size=min(episodes, len(rows)), replace=False))
    collect = (ds.manifest.extra or {}).get("collect") or {}
    problems = engine_warnings(ds.manifest)
    for i in picked:
        rec = rows[int(i)]
        where = ds.manifest.shards[rec["shard"]].path
        try:
            message = _replay_one(ds, rec, collect, atol)
        except LocoDataError as exc:
            message = f"cannot re-simulate: {exc}"
        if message:
            problems.append(Problem("error", where, message, episode=int(rec["episode_index"])))
    return problems


def engine_warnings(manifest: Any) -> list[Problem]:
    """A warning when the installed physics engine is not the one the dataset records.

    A replay under another engine release may diverge although the data is sound (contact
    solvers change between releases), so a divergence then says little about the data.
    """

    here = simulator_record()
    recorded = manifest.provenance.simulator if manifest.provenance else None
    if recorded is None:
        return [Problem("warning", MANIFEST_NAME, "the dataset does not record the physics"
                        f" engine it was simulated with; replaying under {here.name}"
                        f" {here.version}, a divergence may be the engine's")]
    ours = here.model_dump()
    differs = [k for k, v in recorded.model_dump().items() if v != ours[k]]
    if not differs:
        return []
    said = ", ".join(f"{k} {getattr(recorded, k)} (installed: {ours[k]})" for k in differs)
    return [Problem("warning", MANIFEST_NAME, f"recorded with another physics engine: {said};"
                    " a divergence may be the engine's, not the data's")]


def _replay_one(ds: Any, rec: dict[str, Any], collect: dict[str, Any], atol: float) -> str:
    """'' when the episode replays; else what differs."""

    pert = rec["perturbation"]
    length = int(rec["length"])
    seconds = float(collect.get("seconds") or length * 0.02)
    env = LocoEnv(ds.robots[rec["robot_id"]], rec["terrain"], command=rec["command"],
                  episode_seconds=max(seconds, length * 0.02), action_noise=0.0,
                  pushes=bool(pert.get("pushes")))
    try:
        obs, _ = env.reset(seed=int(rec["seed"]), options={"command": rec["command"]})
        drawn = env.perturbation
        if _pushes_before(drawn.get("pushes"), length) != _pushes_before(pert.get("pushes"),
                                                                           length):
            return "the push schedule drawn from the seed differs from the recorded one"
        if "start" in pert and not _same_start(drawn["start"], pert["start"]):
            return "the start pose drawn from the seed differs from the recorded one"
        names = list(OBS_KEYS)
        applied = "action_applied" if "action_applied" in ds.features else "action"
        if applied == "action" and float(pert.get("action_noise_std") or 0) > 0:
            return "noisy actions were applied but action_applied was not recorded"
        arrays = ds.episode(int(rec["episode_index"]), [*names, applied])
        actions = arrays[applied].astype(np.float64)
        for t in range(length):
            for key in names:
                diff = float(np.max(np.abs(np.asarray(obs[key], np.float64) - arrays[key][t])))
                if not diff <= atol:
                    return (f"replay diverges at frame {t}: {key} differs by {diff:.3g}"
                            f" (tolerance {atol:g})")
            obs, *_ = env.step(actions[t])
    finally:
        env.close()
    return ""


def _pushes_before(pushes: Any, length: int) -> list[tuple[int, int, tuple[float, ...]]]:
    out = []
    for p in pushes or []:
        if int(p["step"]) < length:
            out.append((int(p["step"]), int(p["steps"]), tuple(round(float(f), 3)
                                                                for f in p["force"])))
    return out


def _same_start(a: dict[str, float], b: dict[str, float]) -> bool:
    return all(abs(float(a[k]) - float(b.get(k, np.nan))) <= 2e-6 for k in ("x", "y", "yaw"))
