"""``locodata eval``: closed-loop evaluation of a trained policy or the built-in experts."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated, Any

import typer

from locodata.cli.app import app
from locodata.cli.progress import stage_progress

DEFAULT_ROBOTS = "go1,stoch5,b1,b2,aliengo,stoch3"


def progress_printer(console: Any, total_hint: str = "episodes"):
    """A rich progress bar and the callback that advances it (episodes, running success)."""
    bar = stage_progress(console, "eval")
    state = {"task": None, "ok": 0, "n": 0}

    def update(done: int, total: int, job) -> None:
        if state["task"] is None:
            state["task"] = bar.add_task(total_hint, total=total, info="")
        state["ok"] += sum(r.success for r in job.records)
        state["n"] += len(job.records)
        bar.update(state["task"], completed=done,
                   info=f"{job.robot_id}: success so far {state['ok']}/{state['n']}")

    return bar, update


def write_outputs(results, out: Path, *, plots: bool, frames: bool, console: Any
                  ) -> dict[str, Any]:
    """Save results (md, csv, json, traces) and plots / frames; returns ``{name: path}``."""
    files: dict[str, Any] = {k: str(v) for k, v in results.save(out).items()}
    if plots:
        from locodata.errors import MissingExtraError

        try:
            from locodata.eval.plots import write_plots

            files["plots"] = {k: str(v) for k, v in write_plots(results, out / "plots").items()}
        except MissingExtraError as exc:
            console.print(f"[yellow]plots skipped[/]: {exc}")
    if frames:
        from locodata.eval.frames import render_filmstrips

        paths, problem = render_filmstrips(out, out / "plots")
        if problem:
            console.print(f"[yellow]frames skipped[/]: rendering unavailable ({problem})")
            files["frames_skipped"] = problem
        else:
            files["frames"] = [str(p) for p in paths]
    return files


@app.command("eval")
def eval_command(
    policy: Annotated[str, typer.Option("--policy", help="a training run folder, or 'expert'")],
    out: Annotated[str, typer.Option("--out", help="output folder (md, csv, json, plots)")],
    robots: Annotated[str, typer.Option("--robots", help="ids, all, training, random:<n>")
                      ] = DEFAULT_ROBOTS,
    terrains: Annotated[str, typer.Option("--terrains", help="comma-separated terrains")
                        ] = "stairs:0.13,stairs:0.17,stairs:0.21,stairs:0.25,stairs:0.29,"
                          "slope:25,rough-slope:40,flat",
    episodes: Annotated[int, typer.Option("--episodes", help="episodes per robot × terrain")
                        ] = 1,
    setting_from: Annotated[str | None, typer.Option(
        "--setting-from", help="composed dataset: roles (ZS/FO/SO/FS) and data speeds")] = None,
    workers: Annotated[int, typer.Option("--workers", help="worker processes")] = 1,
    command_vx: Annotated[float, typer.Option("--command-vx", help="forward command m/s")
                          ] = 1.0,
    command_from_data: Annotated[bool, typer.Option(
        "--command-from-data", help="command each terrain at its training skill's speed")
                                 ] = False,
    seconds: Annotated[float | None, typer.Option(
        "--seconds", help="one time limit for every cell (default: fits the command)")] = None,
    seed: Annotated[int, typer.Option("--seed", help="evaluation seed")] = 0,
    batch: Annotated[int, typer.Option("--batch", help="episodes run in lockstep per job")
                     ] = 8,
    expert: Annotated[str, typer.Option("--expert", help="expert for --policy expert")
                      ] = "auto",
    attention: Annotated[str, typer.Option(
        "--attention", help="terrains with attention plots: auto, all, none or a list")
                         ] = "auto",
    backend: Annotated[str, typer.Option(
        "--backend", help="step the policy with torch, or its export: onnx, numba")] = "torch",
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="write PNG plots")] = True,
    frames: Annotated[bool, typer.Option(
        "--frames", help="also render filmstrips (needs EGL/OSMesa)")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Run a policy (or the experts) on robots × terrains; write the paper-style table.

    Example: locodata eval --policy runs/s3 --setting-from setting3/ --episodes 3 --out eval-s3
    """
    from locodata.cli.core import console, emit_json, err_console
    from locodata.eval.config import EvalConfig
    from locodata.eval.evaluate import evaluate

    cfg = EvalConfig.build(
        policy, robots, terrains, episodes=episodes, seed=seed, workers=workers, batch=batch,
        command_vx=command_vx, command_from_data=command_from_data, setting_from=setting_from,
        seconds=seconds, expert=expert, attention=attention, record_qpos=frames, backend=backend)

    quiet = as_json
    if as_json:  # stdout carries the JSON only
        console = err_console
    bar, update = progress_printer(console)
    if quiet:
        update = None
    out_dir = Path(out)
    with bar if not quiet else contextlib.nullcontext():
        results = evaluate(cfg, progress=update)
    files = write_outputs(results, out_dir, plots=plots, frames=frames, console=console)
    if as_json:
        emit_json({**results.to_dict(), "files": files})
        return
    print_results(results, console)
    console.print(f"results in {out_dir}/ : {Path(files['markdown']).name},"
                  f" {Path(files['csv']).name}, {Path(files['json']).name}"
                  + (f", plots/ ({len(files['plots'])} PNG)" if "plots" in files else ""))


def print_results(results, console: Any) -> None:
    """The ✓/✗ table and the commands line, in the terminal."""
    from rich.table import Table

    table = Table(title=results.config.get("title", "evaluation"))
    for col in ("Robot", "Mode", *results.terrains):
        table.add_column(col, justify="center")
    for r in results.robots:
        row = [r, results.role(r) or "—"]
        for t in results.terrains:
            c = results.cell(r, t)
            color = "green" if c.passed else "red"
            text = f"[{color}]{c.mark()}[/]"
            if t == "flat":
                text += f" {c.mean_vx:.2f}m/s"
            row.append(text)
        table.add_row(*row)
    console.print(table)
    console.print(results.commands_note())
    console.print(f"{len(results.episodes)} episodes in {results.elapsed_s:.1f} s"
                  f" ({results.config['sim_steps']} physics steps)")
