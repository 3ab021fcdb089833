"""Our results beside the paper's Table 2, with the cost of the run (``locodata reproduce``).

Example:
    >>> text = comparison_markdown(outcomes, shared, scale, machine)   # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from locodata.dataset.opener import open_dataset
from locodata.eval.results import CHECK, CROSS
from locodata.paper.published import STAIR_HEIGHTS, STAIR_TABLE

SYM = {True: CHECK, False: CROSS}


def _stair_terrain(h: float) -> str:
    return f"stairs:{h:g}"


def setting_table(setting: str, results: Any) -> tuple[list[str], int, int]:
    """Markdown rows (ours / paper per stair height) and (agreeing cells, compared cells)."""
    paper = STAIR_TABLE.get(setting, {})
    terrains = set(results.terrains)
    heights = [h for h in STAIR_HEIGHTS if _stair_terrain(h) in terrains]
    paper_terrains = {_stair_terrain(h) for h in heights}
    extra = [t for t in results.terrains if t not in paper_terrains]  # e.g. stairs:0.15, flat
    head = ["Robot", "Mode (ours)", "Mode (paper)",
            *[f"{round(h * 100)} cm" for h in heights], *extra]
    rows = ["| " + " | ".join(head) + " |",
            "|" + "|".join(["---"] * 3 + [":---:"] * (len(heights) + len(extra))) + "|"]
    agree = compared = 0
    for robot in results.robots:
        p_label, p_marks = paper.get(robot, ("", ()))
        row = [robot, results.role(robot) or "—", p_label or "—"]
        for h in heights:
            ours = results.cell(robot, _stair_terrain(h))
            text = ours.mark()
            if p_marks:
                theirs = p_marks[STAIR_HEIGHTS.index(h)]
                text += f" / {SYM[theirs]}"
                compared += 1
                agree += int(ours.passed == theirs)
            row.append(text)
        for t in extra:
            c = results.cell(robot, t)
            row.append(c.mark() + (f" {c.mean_vx:.2f} m/s" if t == "flat" else ""))
        rows.append("| " + " | ".join(row) + " |")
    return rows, agree, compared


def noise_text(noise: float | None) -> str:
    """``σ=0.2``, or what ``None`` means to ``collect``: each expert's own default."""
    return "σ per expert (its default)" if noise is None else f"σ={noise:g}"


def command_text(vx: float | str) -> str:
    """A forward command as printed in reports: ``1`` for a constant, ``"0.8:1.2"`` for a range."""
    return vx if isinstance(vx, str) else f"{vx:g}"


def _fmt_s(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 120 else f"{seconds:.0f} s"


def comparison_markdown(outcomes: list[Any], shared: Any, scale: Any,
                        machine: dict[str, Any], *, command: str = "") -> str:
    """The whole report: per-setting tables (ours / paper), agreement, cost and machine."""

    total = shared.collect + sum(o.times.total for o in outcomes)
    lines = [
        f"## Reproduction at scale `{scale.name}`",
        "",
        f"Machine: {machine.get('cpu', '?')}, {machine.get('cores', '?')} cores"
        + (f", GPU {machine['gpu']}" if machine.get("gpu") else ", no GPU")
        + f"; {machine.get('os', '')}; Python {machine.get('python', '')},"
          f" torch {machine.get('torch', '-')}.",
        f"Total wall time {_fmt_s(total)} (collection {_fmt_s(shared.collect)}).",
    ]
    if command:
        lines.append(f"Command: `{command}`")
    from locodata.experts.crawl.expert import StairsExpert  # noqa: PLC0415 - the sim extra (mujoco)

    crawl_vx = StairsExpert.command_range[0]
    lines += [
        "",
        f"Data per robot × skill: {scale.flat_episodes} flat episodes of ≤{scale.flat_seconds:g} s"
        f" (trot, command {command_text(scale.flat_command_vx)} m/s,"
        f" DART noise σ={scale.noise:g}),"
        f" {scale.stair_episodes} stair episodes per height"
        f" ({', '.join(f'{h:g}' for h in scale.stair_heights)} m) of ≤{scale.stair_seconds:g} s"
        f" (`auto`: the trot's stairs mode or the crawl per robot, recorded command"
        f" {command_text(scale.stair_command_vx)} m/s, the crawl its own {crawl_vx:g} m/s,"
        f" DART noise"
        f" {noise_text(scale.stair_noise)})."
        f" Training: {scale.train_steps} epochs of ≤"
        f"{scale.train_batch} episodes, warm-up {scale.warmup}, window {scale.window},"
        f" model {scale.model or 'paper defaults'}, layout `{scale.layout}`."
        f" Evaluation: {scale.eval_episodes}"
        " episode(s) per cell"
        + (", commands from the data (`--command-from-data`)." if scale.command_from_data
           else ", forward command 1 m/s."),
        "",
        "Each cell: ours / the paper's (✓ = success rate ≥ 0.5 over our episodes; the paper ran"
        " one). Robots' modes: ours from the composed manifest (FS is printed as the paper's"
        " SO, our role in brackets).",
        "",
    ]
    cost_rows = ["| Setting | Episodes | Compose | Train | Eval | Agreement with paper |",
                 "|---|---:|---:|---:|---:|---:|"]
    for o in outcomes:
        lines.append(f"### Setting {o.setting}")
        lines.append("")
        if o.error:
            lines += [f"Not run: {o.error}", ""]
            cost_rows.append(f"| {o.setting} | — | — | — | — | not run |")
            continue
        if o.note:
            lines += [f"Note: {o.note}", ""]
        rows, agree, compared = setting_table(o.setting, o.results)
        lines += rows
        lines += ["", o.results.commands_note(), ""]
        episodes = open_dataset(str(o.data)).num_episodes if o.data else 0
        cost_rows.append(
            f"| {o.setting} | {episodes} | {_fmt_s(o.times.compose)} | {_fmt_s(o.times.train)}"
            f" | {_fmt_s(o.times.eval)} | {agree}/{compared} |")
    lines += ["### Cost", "", *cost_rows, ""]
    return "\n".join(lines) + "\n"
