"""``locodata collect``: expert demonstrations in simulation (thin wrapper over
:func:`locodata.collect.collection.collect`)."""

from __future__ import annotations

import contextlib
import json
import sys
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from locodata.cli.app import app
from locodata.cli.progress import stage_progress

console = Console(stderr=True)


@app.command()
def collect(
    out: Annotated[str, typer.Option(help="output dataset directory")],
    robots: Annotated[str | None, typer.Option(
        help="ids, 'all', 'training' or 'random:<n>[@seed]' (with --resume and without"
             " --robots/--terrains: the stored run's)")] = None,
    terrains: Annotated[str | None, typer.Option(
        help="flat, stairs:<m>, slope:<deg>, rough-slope:<deg> (comma-separated)")] = None,
    episodes: Annotated[int, typer.Option(help="episodes per robot × terrain")] = 10,
    seconds: Annotated[float, typer.Option(help="episode time limit (s)")] = 20.0,
    expert: Annotated[str, typer.Option(
        help="auto | trot | stairs | onnx:PATH | torchscript:PATH")] = "auto",
    workers: Annotated[int, typer.Option(help="worker processes")] = 1,
    seed: Annotated[int, typer.Option(help="run seed")] = 0,
    resume: Annotated[bool, typer.Option("--resume", help="complete an interrupted run")] = False,
    noise: Annotated[float | None, typer.Option(
        help="DART noise std on the applied action, for every task (0 = off); default: each"
             " expert's own (trot 0.2, 0.05 in its stairs mode; stairs 0.05; policy files"
             " 0.2)",
        show_default="expert default")] = None,
    pushes: Annotated[bool, typer.Option("--pushes", help="random trunk pushes")] = False,
    successful_only: Annotated[bool, typer.Option(
        "--successful-only", help="store only successful episodes")] = False,
    command_vx: Annotated[str, typer.Option(
        help="forward command (m/s): V or LO:HI drawn per episode")] = "1.0",
    expert_options: Annotated[str | None, typer.Option(
        help="the expert's options as a JSON object, e.g. '{\"stair_gait\": {\"clearance\":"
             " 0.15}}'")] = None,
    student: Annotated[str | None, typer.Option(
        help="student-in-the-loop: a training run that drives while the expert labels every"
             " state")] = None,
    beta: Annotated[float, typer.Option(
        help="with --student: the probability per step that the expert's action is applied")
                    ] = 1.0,
    height_scan: Annotated[bool, typer.Option(
        "--height-scan", help="record a height_scan feature (terrain heights around the robot;"
        " default grid 1.6 m x 1.0 m at 10 cm)")] = False,
    scan_grid: Annotated[str | None, typer.Option(
        help="the height scan's grid as JSON (implies --height-scan), e.g. '{\"x_min\": -0.3,"
             " \"x_max\": 0.9, \"y_min\": -0.2, \"y_max\": 0.2, \"spacing\": 0.1}'")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the summary as JSON")] = False,
    backend: Annotated[str, typer.Option(
        help="local (--workers processes here) or ray (Ray tasks on a cluster)")] = "local",
    address: Annotated[str | None, typer.Option(
        help="Ray cluster: auto, HOST:PORT or ray://HOST:10001 [RAY_ADDRESS, else a local"
             " instance]")] = None,
) -> None:
    """Collect expert episodes for robots × terrains into a locodata dataset."""
    from locodata.cli.core import emit_json
    from locodata.errors import require

    require("mujoco", "sim")
    from locodata.collect.collection import collect as run_collect
    from locodata.collect.config import CollectConfig, CollectError
    from locodata.collect.summary import summary_dict

    options = None
    if expert_options is not None:
        try:
            options = json.loads(expert_options)
        except ValueError as exc:
            raise CollectError(f"--expert-options is not JSON ({exc})") from None
    grid: bool | dict | None = height_scan or None
    if scan_grid is not None:
        try:
            grid = json.loads(scan_grid)
        except ValueError as exc:
            raise CollectError(f"--scan-grid is not JSON ({exc})") from None
    if robots is None and terrains is None and resume:
        config = CollectConfig.resumed_from(out)
    elif robots is None or terrains is None:
        raise CollectError("collect needs --robots and --terrains (or --resume of a stored run)")
    else:
        config = CollectConfig.build(robots, terrains, episodes=episodes, seconds=seconds,
                                     expert=expert, seed=seed, noise=noise, pushes=pushes,
                                     successful_only=successful_only, command_vx=command_vx,
                                     expert_options=options, student=student, beta=beta,
                                     height_scan=grid)

    progress = stage_progress(console, "collect")
    bar = None

    def on_episode(summary, result) -> None:
        nonlocal bar
        if bar is None:
            bar = progress.add_task("collect", total=summary.total, completed=summary.skipped,
                                    info="")
            progress.start()
        rate = summary.episodes / max(summary.elapsed, 1e-9)
        progress.update(bar, completed=summary.skipped + summary.episodes,
                        info=f"{rate:.2f} ep/s · success {summary.successes}/{summary.episodes}")
        progress.refresh()

    # Ray prints its cluster messages (e.g. a worker died) on stdout: keep stdout for results
    quiet = contextlib.redirect_stdout(sys.stderr) if backend == "ray" else contextlib.nullcontext()
    try:
        with quiet:
            summary = run_collect(out, config, workers=workers, resume=resume,
                                  progress=on_episode, backend=backend, address=address)
    except KeyboardInterrupt:
        progress.stop()
        console.print(f"interrupted: finished episodes are saved in {out};"
                      " rerun with --resume to complete the run")
        raise typer.Exit(130) from None
    progress.stop()
    if as_json:
        emit_json(summary_dict(summary))
        return
    table = Table(title=f"collected into {out}")
    for col in ("robot", "terrain", "episodes", "success", "falls", "mean vx m/s", "written",
                "frames"):
        table.add_column(col)
    for row in summary.rows():
        table.add_row(row["robot"], row["terrain"], str(row["episodes"]),
                      f"{100 * row['success_rate']:.0f}%", str(row["falls"]),
                      f"{row['mean_vx']:.2f}", str(row["written"]), str(row["frames"]))
    Console().print(table)
    rate = summary.sim_steps / max(summary.elapsed, 1e-9)
    Console().print(f"{summary.episodes} episodes in {summary.elapsed:.1f} s"
                    f" ({rate:.0f} physics steps/s); {summary.skipped} were done before")
