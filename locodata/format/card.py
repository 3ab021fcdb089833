"""The dataset card (README.md) generated from the manifest, with hub-ready YAML front matter."""

from __future__ import annotations

from collections import Counter

import pyarrow as pa

from locodata.format.models import Manifest


def summary_groups(episodes: pa.Table) -> list[dict]:
    """Counts per robot × terrain × skill with frames and success rate."""
    rows = episodes.select(["robot_id", "terrain", "skill", "length", "success"]).to_pylist()
    groups: dict[tuple[str, str, str], dict] = {}
    for r in rows:
        key = (r["robot_id"], r["terrain"], r["skill"])
        g = groups.setdefault(key, {"robot": key[0], "terrain": key[1], "skill": key[2],
                                    "episodes": 0, "frames": 0, "successes": 0})
        g["episodes"] += 1
        g["frames"] += int(r["length"])
        g["successes"] += int(bool(r["success"]))
    out = []
    for key in sorted(groups):
        g = groups[key]
        g["success_rate"] = round(g.pop("successes") / g["episodes"], 4)
        out.append(g)
    return out


def render_card(manifest: Manifest, episodes: pa.Table) -> str:
    """Markdown dataset card; the front matter lets ``datasets.load_dataset`` read the frames."""
    robots = sorted(manifest.robots)
    lines = [
        "---",
        f"license: {manifest.license.lower()}",
        "task_categories:",
        "- robotics",
        "tags:",
        "- locodata",
        "- quadruped",
        "- locomotion",
        *[f"- {r}" for r in robots],
        "configs:",
        "- config_name: default",
        "  data_files:",
        "  - split: train",
        "    path: data/*.parquet",
        "- config_name: episodes",
        "  data_files:",
        "  - split: train",
        f"    path: {manifest.episodes_file.path}",
        "---",
        "",
        f"# {manifest.name}",
        "",
        manifest.description or "A locodata dataset of quadruped locomotion demonstrations.",
        "",
        f"- format: locodata {manifest.format_version}",
        f"- episodes: {manifest.counts.episodes}, frames: {manifest.counts.frames},"
        f" fps: {manifest.fps:g}",
        f"- robots: {', '.join(robots)}",
        f"- generator: {manifest.generator}, created {manifest.created}",
    ]
    if manifest.setting:
        lines.append(f"- setting: {manifest.setting}")
    if manifest.roles:
        lines += ["", "## Roles", "", "| robot | role |", "|---|---|"]
        lines += [f"| {r} | {role} |" for r, role in sorted(manifest.roles.items())]
    lines += ["", "## Contents", "", "| robot | terrain | skill | episodes | frames | success |",
              "|---|---|---|---|---|---|"]
    for g in summary_groups(episodes):
        lines.append(f"| {g['robot']} | {g['terrain']} | {g['skill']} | {g['episodes']} |"
                     f" {g['frames']} | {g['success_rate']:.0%} |")
    experts = Counter(episodes["expert"].to_pylist()) if len(episodes) else Counter()
    if experts:
        shown = ", ".join(f"{k or '-'} ({v})" for k, v in sorted(experts.items()))
        lines += ["", "Experts: " + shown]
    lines += ["", "## Features", "", "| name | kind | dtype | shape | unit |",
              "|---|---|---|---|---|"]
    for name, f in manifest.features.items():
        lines.append(f"| {name} | {f.kind} | {f.dtype} | {f.shape} | {f.unit} |")
    lines += ["", "Load it with `locodata.open(...)` (remote URLs fetch only the shards a selection"
              " needs); the format is specified in locodata's docs/format.md. With `datasets`:"
              " `load_dataset(REPO)` gives the frames, `load_dataset(REPO, \"episodes\")` the"
              " per-episode table (robot, terrain, skill, success) to join on `episode_index`.", ""]
    return "\n".join(lines)
