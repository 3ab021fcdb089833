"""Synthetic datasets with learnable structure, for tests, benchmarks and examples.

The frames are not physics: each episode is a smooth periodic "gait" whose joint targets depend
on the command and the robot's default pose, with the action a deterministic function of the
observation history, so a BC model can fit it and loaders can be checked exactly.

Example:
    >>> ds = make_synthetic_dataset("/tmp/syn", robots=["go1", "b2"],  # doctest: +SKIP
    ...                             terrains=["flat", "stairs:0.13"], episodes_per_group=2)
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from locodata import robots as registry
from locodata.dataset.opener import open_dataset
from locodata.dataset.writer import DatasetWriter
from locodata.format.features import OPTIONAL_FEATURES, height_scan_feature, resolve_scan_grid
from locodata.format.models import RobotSpec, ScanGrid
from locodata.format.terrain import TerrainSpec


def synthetic_episode(
    spec: RobotSpec,
    terrain: TerrainSpec,
    length: int,
    rng: np.random.Generator,
    *,
    fps: float = 50.0,
    privileged: bool = False,
    height_scan: ScanGrid | None = None,
) -> dict[str, np.ndarray]:
    """One synthetic episode's arrays (every required feature, optionally privileged ones and
    a ``height_scan`` on ``height_scan``'s grid: level ground, or on stairs risers every 0.3 m
    from x = 1 m)."""
    t = np.arange(length) / fps
    vx = float(rng.uniform(0.3, 1.0))
    cmd = np.tile(np.array([vx, 0.0, 0.0], np.float32), (length, 1))
    period = 0.3 * np.sqrt(spec.leg_length / 0.44)
    phase0 = rng.uniform(0, 2 * np.pi)
    leg_phase = np.array([0, np.pi, np.pi, 0])
    stair = terrain.kind == "stairs"
    amp = 0.25 + 0.3 * vx + (0.2 if stair else 0.0)
    ph = 2 * np.pi * t[:, None] / period + phase0 + leg_phase[None, :]
    action = np.zeros((length, 12), np.float32)
    action[:, 1::3] = amp * np.sin(ph)
    action[:, 2::3] = -amp * np.maximum(np.sin(ph + 0.5), 0) * (1.5 if stair else 1.0)
    action += rng.normal(0, 0.02, action.shape).astype(np.float32)
    q_default = np.asarray(spec.default_joint_pos, np.float32)
    target = q_default + spec.action_scale * action
    joint_pos = np.empty_like(target)
    joint_pos[0] = q_default
    for i in range(1, length):
        joint_pos[i] = joint_pos[i - 1] + 0.5 * (target[i - 1] - joint_pos[i - 1])
    joint_vel = np.gradient(joint_pos, 1 / fps, axis=0).astype(np.float32)
    pitch = (0.3 if stair else 0.0) + 0.03 * np.sin(ph[:, 0])
    grav = np.stack([np.sin(pitch), 0.01 * np.cos(ph[:, 1]), -np.cos(pitch)], 1).astype(np.float32)
    ang = np.stack([0.1 * np.cos(ph[:, 0]), 0.2 * np.cos(ph[:, 1]), np.zeros(length)], 1)
    out = {
        "joint_pos": joint_pos.astype(np.float32),
        "joint_vel": joint_vel,
        "projected_gravity": grav,
        "base_ang_vel": ang.astype(np.float32),
        "command": cmd,
        "action": action,
    }
    if privileged:
        x = np.cumsum(np.full(length, vx / fps))
        z = spec.nominal_height + (x * np.tan(0.5) if stair else 0.0)
        out["base_lin_vel"] = np.tile(np.array([vx, 0, 0], np.float32), (length, 1))
        out["base_pos"] = np.stack([x, np.zeros(length), np.broadcast_to(z, (length,))], 1).astype(
            np.float32
        )
        out["base_quat"] = np.tile(np.array([1, 0, 0, 0], np.float32), (length, 1))
        out["foot_contact"] = (np.sin(ph) < 0).astype(np.float32)
        out["action_applied"] = action + rng.normal(0, 0.2, action.shape).astype(np.float32)
    if height_scan is not None:
        x = np.cumsum(np.full(length, vx / fps))
        px = np.asarray([p[0] for p in height_scan.points()])
        ground = np.zeros((length, px.size))
        if stair:
            rise = float(terrain.params.get("step_height", 0.13))
            ground = rise * np.clip(np.floor((x[:, None] + px[None] - 1.0) / 0.3) + 1.0, 0, None)
        out["height_scan"] = (ground - spec.nominal_height).astype(np.float32)
    return out


def make_synthetic_dataset(
    path: str | os.PathLike,
    *,
    robots: Sequence[str | RobotSpec] = ("go1", "aliengo", "stoch3", "b2"),
    terrains: Sequence[str] = ("flat", "stairs:0.13", "stairs:0.17"),
    episodes_per_group: int = 2,
    length: int | tuple[int, int] = (40, 120),
    seed: int = 0,
    fps: float = 50.0,
    privileged: bool = False,
    success_rate: float = 1.0,
    mode: str = "overwrite",
    shard_size_mb: float = 100.0,
    commit_every: int = 16,
    height_scan: bool | ScanGrid = False,
):
    """Write a synthetic multi-robot dataset and return it opened (``height_scan``: True for
    the default grid, or a ScanGrid)."""
    specs = [r if isinstance(r, RobotSpec) else registry.get(r) for r in robots]
    rng = np.random.default_rng(seed)
    names = ["base_lin_vel", "base_pos", "base_quat", "foot_contact", "action_applied"]
    feats = {n: OPTIONAL_FEATURES[n] for n in (names if privileged else [])}
    grid = resolve_scan_grid(height_scan)
    if grid is not None:
        feats["height_scan"] = height_scan_feature(grid)
    with DatasetWriter(
        path, fps=fps, robots=specs, features=feats or None, mode=mode,
        shard_size_mb=shard_size_mb, commit_every=commit_every, name="synthetic",
        description="synthetic locodata dataset (not physics)",
    ) as w:
        for spec in specs:
            for tname in terrains:
                terrain = TerrainSpec.parse(tname)
                for _ in range(episodes_per_group):
                    L = length if isinstance(length, int) else int(rng.integers(*length))
                    arrays = synthetic_episode(spec, terrain, L, rng, fps=fps,
                                               privileged=privileged, height_scan=grid)
                    w.begin_episode(
                        robot_id=spec.id, terrain=terrain, expert="synthetic",
                        command=arrays["command"][0], seed=int(rng.integers(2**31)),
                    )
                    w.add_steps(**arrays)
                    ok = bool(rng.random() < success_rate)
                    w.end_episode(success=ok, termination="time_limit" if ok else "fall")
    return open_dataset(path)
