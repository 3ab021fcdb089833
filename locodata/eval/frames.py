"""Rendered frames of evaluated episodes (optional: needs an OpenGL context).

The traced episodes keep their joint positions (``record_qpos``); frames are rendered from those
states, so they show exactly what happened. Rendering runs in a fresh subprocess with
``MUJOCO_GL=egl`` (unless the variable is already set), because MuJoCo picks its GL backend when
it is first imported and headless machines need EGL or OSMesa. Where no context can be made,
:func:`render_filmstrips` returns the reason instead of frames.

Example:
    >>> paths, problem = render_filmstrips("eval-out/", "eval-out/plots")   # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from locodata.eval.plots import _figure, _save, terrain_slug
from locodata.eval.results import EvalResults
from locodata.format.models import RobotSpec

FRAMES_PER_STRIP = 6


def render_filmstrips(results_dir: str | os.PathLike, out: str | os.PathLike, *,
                      frames: int = FRAMES_PER_STRIP, timeout: float = 600.0
                      ) -> tuple[list[Path], str | None]:
    """Render one filmstrip PNG per traced cell with stored joint positions.

    Returns:
        ``(paths, None)`` on success, or ``([], reason)`` when rendering is unavailable.
    """
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    cmd = [sys.executable, "-m", "locodata.eval.frames", str(results_dir), str(out),
           str(int(frames))]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return [], f"rendering timed out after {timeout:.0f} s"
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        return [], (lines[-1] if lines else f"renderer exited with {proc.returncode}")
    try:
        paths = [Path(p) for p in json.loads(proc.stdout.strip().splitlines()[-1])]
    except (ValueError, IndexError):
        return [], "the renderer printed no file list"
    return paths, None


def _render(results_dir: str, out: str, frames: int) -> list[str]:
    from locodata.sim.env import LocoEnv  # noqa: PLC0415 - the sim extra (mujoco)

    res = EvalResults.load(results_dir)
    specs = {rid: RobotSpec.model_validate(d)
             for rid, d in res.config.get("robot_specs", {}).items()}
    written = []
    for (robot, terrain), tr in res.traces.items():
        if tr.qpos is None or not len(tr.qpos) or robot not in specs:
            continue
        env = LocoEnv(specs[robot], terrain, render_mode="rgb_array")
        env.reset(seed=0)
        picks = np.linspace(0, len(tr.qpos) - 1, frames).round().astype(int)
        images = []
        for k in picks:
            env.data.qpos[:] = tr.qpos[k]
            env._mj.mj_forward(env.model, env.data)
            images.append(env.render())
        env.close()
        fig = _figure(2.2 * frames, 2.0)
        axes = fig.subplots(1, frames, squeeze=False)[0]
        for ax, img, k in zip(axes, images, picks, strict=True):
            ax.imshow(img)
            ax.set_title(f"t = {tr.time[k]:.1f} s", fontsize=7)
            ax.axis("off")
        fig.suptitle(f"{robot} on {terrain}", fontsize=9)
        written.append(str(_save(fig, Path(out) / f"frames_{robot}_{terrain_slug(terrain)}.png")))
    return written


if __name__ == "__main__":  # pragma: no cover - exercised through render_filmstrips
    print(json.dumps(_render(sys.argv[1], sys.argv[2], int(sys.argv[3]))))
