"""Plots of evaluation results (PNG, matplotlib; ``pip install 'locodata[plots]'``).

- :func:`plot_table`: the paper's Table 2 look, ✓/✗ per robot × terrain with the robot's mode.
- :func:`plot_heatmap`: success rate per robot × terrain.
- :func:`plot_gait`: foot-contact sequence per robot (black = contact), as the paper's figures.
- :func:`plot_trajectory`: base trajectory x vs z over the stairs / slope, ground drawn in grey.
- :func:`plot_attention`: mean attention weight per head over the history window (age in steps)
  for one attention block (``obs`` or ``gru``), one line per robot (the paper's appendix).
- :func:`write_plots`: all of them for a results object into a folder.

Figures are built with ``matplotlib.figure.Figure`` (no pyplot state), so this is safe to call
from any thread or process and never opens a window.

Example:
    >>> from locodata.eval.results import EvalResults
    >>> paths = write_plots(EvalResults.load("eval-out/"), "eval-out/plots")  # doctest: +SKIP
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from locodata.errors import require
from locodata.eval.results import CHECK, CROSS, EvalResults

FEET = ("FL", "FR", "RL", "RR")
GREEN, RED, GREY = "#2e7d32", "#c62828", "#9e9e9e"


def _figure(width: float, height: float):
    require("matplotlib", "plots")
    from matplotlib.figure import Figure  # noqa: PLC0415 - matplotlib (the plots extra)

    return Figure(figsize=(width, height), dpi=110, layout="constrained")


def _save(fig, path: str | os.PathLike) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, format="png")
    return p


def terrain_slug(terrain: str) -> str:
    """A file-name-safe form of a terrain string (``stairs:0.17`` -> ``stairs-0.17``)."""
    return terrain.replace(":", "-").replace("=", "").replace("/", "_")


# ----------------------------------------------------------------------------- tables
def plot_table(results: EvalResults, path: str | os.PathLike, *, title: str | None = None
               ) -> Path:
    """A ✓/✗ table like the paper's Table 2 (k/K under the mark when K > 1)."""
    robots, terrains = results.robots, results.terrains
    fig = _figure(1.6 + 1.05 * (len(terrains) + 1), 0.9 + 0.42 * (len(robots) + 1))
    ax = fig.add_subplot()
    ax.set_xlim(0, len(terrains) + 2)
    ax.set_ylim(len(robots) + 1, 0)
    ax.axis("off")
    headers = ["Robot", "Mode", *terrains]
    for j, h in enumerate(headers):
        ax.text(j + 0.5, 0.4, h, ha="center", va="center", fontsize=9, fontweight="bold")
    for j, t in enumerate(terrains, start=2):  # the command each terrain ran with
        vxs = sorted({float(c.command[0]) for c in results.cells if c.terrain == t})
        ax.text(j + 0.5, 0.78, "vx " + "/".join(f"{v:g}" for v in vxs) + " m/s",
                ha="center", va="center", fontsize=6.5, color="#616161")
    for i, r in enumerate(robots, start=1):
        ax.text(0.5, i + 0.5, r, ha="center", va="center", fontsize=9)
        ax.text(1.5, i + 0.5, results.role(r) or "—", ha="center", va="center", fontsize=8)
        for j, t in enumerate(terrains, start=2):
            c = results.cell(r, t)
            ax.text(j + 0.5, i + 0.45, CHECK if c.passed else CROSS, ha="center",
                    va="center", fontsize=14, color=GREEN if c.passed else RED)
            if c.episodes > 1:
                ax.text(j + 0.5, i + 0.85, f"{c.successes}/{c.episodes}", ha="center",
                        va="center", fontsize=6, color="#424242")
    for y in range(len(robots) + 2):
        ax.axhline(y, color="#bdbdbd", lw=0.6 if 0 < y < len(robots) + 1 else 1.2)
    ax.set_title(title or results.config.get("title", ""), fontsize=10)
    return _save(fig, path)


def plot_heatmap(results: EvalResults, path: str | os.PathLike) -> Path:
    """Success rate per robot × terrain, annotated."""
    robots, terrains = results.robots, results.terrains
    m = results.success_matrix()
    fig = _figure(1.8 + 0.9 * len(terrains), 1.2 + 0.45 * len(robots))
    ax = fig.add_subplot()
    im = ax.imshow(m, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    ax.set_xticks(range(len(terrains)), terrains, rotation=35, ha="right", fontsize=8)
    ax.set_yticks(range(len(robots)),
                  [f"{r} ({results.role(r)})" if results.role(r) else r for r in robots],
                  fontsize=8)
    for i in range(len(robots)):
        for j in range(len(terrains)):
            ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="success rate", shrink=0.8)
    ax.set_title("success rate", fontsize=10)
    return _save(fig, path)


# ----------------------------------------------------------------------------- traces
def _traced_robots(results: EvalResults, terrain: str) -> list[str]:
    return [r for r in results.robots if (r, terrain) in results.traces]


def plot_gait(results: EvalResults, terrain: str, path: str | os.PathLike, *,
              start_s: float = 1.0, window_s: float = 4.0) -> Path:
    """Foot contacts over time per robot on one terrain (black = contact)."""
    robots = _traced_robots(results, terrain)
    if not robots:
        raise ValueError(f"no traces for terrain '{terrain}'")
    fig = _figure(7.5, 0.4 + 1.05 * len(robots))
    axes = fig.subplots(len(robots), 1, squeeze=False)[:, 0]
    for ax, r in zip(axes, robots, strict=True):
        tr = results.traces[(r, terrain)]
        t, contact = tr.time, tr.foot_contact
        if len(t) and t[-1] > start_s + 0.5:
            keep = (t >= start_s) & (t <= start_s + window_s)
            t, contact = t[keep], contact[keep]
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.02
        extent = (float(t[0]) if len(t) else 0.0, float(t[-1]) + dt if len(t) else 1.0, 3.5, -0.5)
        ax.imshow(contact.T if len(t) else np.zeros((4, 1)), aspect="auto", cmap="Greys",
                  vmin=0, vmax=1, interpolation="nearest", extent=extent)
        ax.set_yticks(range(4), FEET, fontsize=7)
        ax.set_ylabel(f"{r}\n{results.role(r)}", fontsize=8, rotation=0, ha="right", va="center")
        ax.tick_params(axis="x", labelsize=7)
    axes[-1].set_xlabel("time (s)", fontsize=8)
    fig.suptitle(f"foot contact on {terrain} (black = contact)", fontsize=10)
    return _save(fig, path)


def ground_profile(terrain: str, x: np.ndarray) -> np.ndarray:
    """The ground height along y = 0 (needs the sim extra for the terrain geometry)."""
    from locodata.sim.terrains import make_terrain  # noqa: PLC0415 - the sim extra (mujoco)

    return np.asarray(make_terrain(terrain).ground_height(x, np.zeros_like(x)), np.float64)


def plot_trajectory(results: EvalResults, terrain: str, path: str | os.PathLike) -> Path:
    """Base x vs z per robot over the terrain's profile, and below it the top view (x vs y)
    with the course's sides, so a policy that walks past a staircase shows as one."""
    robots = _traced_robots(results, terrain)
    if not robots:
        raise ValueError(f"no traces for terrain '{terrain}'")
    fig = _figure(7.5, 5.6)
    side, top = fig.subplots(2, 1, sharex=True, height_ratios=[3, 2])
    xs = np.concatenate([results.traces[(r, terrain)].base_pos[:, 0] for r in robots])
    lo, hi = min(0.0, float(xs.min()) - 0.2), max(float(xs.max()) + 0.5, 4.5)
    gx = np.linspace(lo, hi, 800)
    gz = ground_profile(terrain, gx)
    side.fill_between(gx, gz, gz.min() - 0.1, color="#e0e0e0", step="post", lw=0)
    side.plot(gx, gz, color=GREY, lw=1)
    if not terrain.startswith("flat"):
        from locodata.sim.terrains import START_X, WIDTH  # noqa: PLC0415 - the sim extra

        half = 0.5 * WIDTH
        top.fill_between([START_X, hi], -half, half, color="#e0e0e0", lw=0)
        top.axhline(half, color=GREY, lw=1)
        top.axhline(-half, color=GREY, lw=1)
    for r in robots:
        tr = results.traces[(r, terrain)]
        ok = results.cell(r, terrain).passed
        line, = side.plot(tr.base_pos[:, 0], tr.base_pos[:, 2], lw=1.4,
                          label=f"{r} ({results.role(r) or '—'}) {CHECK if ok else CROSS}")
        top.plot(tr.base_pos[:, 0], tr.base_pos[:, 1], lw=1.4, color=line.get_color())
    side.set_ylabel("base height z (m)", fontsize=8)
    top.set_ylabel("base y (m)", fontsize=8)
    top.set_xlabel("x (m)", fontsize=8)
    for ax in (side, top):
        ax.tick_params(labelsize=7)
    side.legend(fontsize=7, loc="upper left")
    side.set_title(f"base trajectory on {terrain} (side and top view)", fontsize=10)
    return _save(fig, path)


def plot_attention(results: EvalResults, terrain: str, block: str, path: str | os.PathLike,
                   *, max_age: int | None = None) -> Path:
    """Mean attention weight per head vs age (steps back) for ``block`` ``obs`` or ``gru``."""
    robots = [r for r in _traced_robots(results, terrain)
              if block in results.traces[(r, terrain)].attention]
    if not robots:
        raise ValueError(f"no attention weights for terrain '{terrain}' ({block})")
    heads, window = results.traces[(robots[0], terrain)].attention[block].shape
    ages = np.arange(window if max_age is None else min(window, max_age))
    cols = min(heads, 4)
    rows = int(np.ceil(heads / cols))
    fig = _figure(2.6 * cols, 0.6 + 2.1 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    name = "observation" if block == "obs" else "GRU"
    for h in range(rows * cols):
        ax = axes[h // cols, h % cols]
        if h >= heads:
            ax.axis("off")
            continue
        for r in robots:
            w = results.traces[(r, terrain)].attention[block]
            ax.plot(ages, w[h, : len(ages)], lw=1.1, label=f"{r} ({results.role(r) or '—'})")
        ax.set_title(f"head {h}", fontsize=8)
        ax.set_xlabel("age (steps back)", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0, 0].set_ylabel("mean attention weight", fontsize=7)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"mean {name} attention per head on {terrain}", fontsize=10)
    return _save(fig, path)


# ----------------------------------------------------------------------------- all
def write_plots(results: EvalResults, out: str | os.PathLike) -> dict[str, Any]:
    """Every plot the results support, into ``out``; returns ``{name: path}``.

    ``table.png``, ``success_heatmap.png``, ``gait_<terrain>.png`` per traced terrain,
    ``trajectory_<terrain>.png`` per stair/slope terrain, ``attention_<obs|gru>_<terrain>.png``
    where attention weights were recorded.
    """
    root = Path(out)
    paths: dict[str, Any] = {
        "table": plot_table(results, root / "table.png"),
        "heatmap": plot_heatmap(results, root / "success_heatmap.png"),
    }
    for t in results.terrains:
        if not _traced_robots(results, t):
            continue
        slug = terrain_slug(t)
        paths[f"gait:{t}"] = plot_gait(results, t, root / f"gait_{slug}.png")
        if t != "flat":
            paths[f"trajectory:{t}"] = plot_trajectory(results, t, root / f"trajectory_{slug}.png")
        for block in ("obs", "gru"):
            if any(block in results.traces[(r, t)].attention for r in _traced_robots(results, t)):
                paths[f"attention_{block}:{t}"] = plot_attention(
                    results, t, block, root / f"attention_{block}_{slug}.png")
    return paths


__all__ = ["plot_attention", "plot_gait", "plot_heatmap", "plot_table", "plot_trajectory",
           "terrain_slug", "write_plots"]
