"""``locodata demo`` (the README's main command) and ``locodata reproduce`` (the paper's table)."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from locodata.cli.app import app
from locodata.cli.progress import stage_progress

DEMO_MARKERS = ("pool-flat", "pool-stairs", "setting-demo", "run-demo", "eval-demo", "demo.json")


class RichReporter:
    """Stage rules and one rich progress bar per stage (collect, train, eval).

    Without a terminal (a log file, CI) the bars become a plain line every tenth of a stage.
    """

    def __init__(self, console: Any) -> None:
        self.console = console
        self.live = console.is_terminal
        self._last_tenth = -1
        self._bar: Any = None
        self._task: Any = None
        self._total: int | None = None
        self._t0 = time.perf_counter()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar, self._task = None, None

    def _plain(self, label: str, done: int, total: int | None, info: str) -> None:
        tenth = int(10 * done / total) if total else done
        if tenth != self._last_tenth or (total and done == total):
            self._last_tenth = tenth
            elapsed = time.perf_counter() - self._t0
            self.console.print(f"  {label} {done}/{total or '?'} {info} (t = {elapsed:.0f} s)")

    def _update(self, label: str, done: int, total: int | None, info: str) -> None:
        if not self.live:
            self._plain(label, done, total, info)
            return
        self._ensure_bar(label, total)
        self._bar.update(self._task, completed=done, info=info)

    def _ensure_bar(self, label: str, total: int | None) -> None:
        if self._bar is not None or not self.live:
            return
        self._bar = stage_progress(self.console, label)
        self._bar.start()
        self._task = self._bar.add_task(label, total=total, info="")

    def stage(self, name: str, detail: str = "", total: int | None = None) -> None:
        self._close_bar()
        elapsed = time.perf_counter() - self._t0
        self.console.rule(f"[bold]{name}[/]  (t = {elapsed:.0f} s)")
        if detail:
            self.console.print(detail)
        self._total = total
        self._last_tenth = -1
        if total:  # show the bar (and its clock) from the stage's start
            self._ensure_bar(name.split()[0], total)

    def info(self, message: str) -> None:
        self._close_bar()
        self.console.print(message)

    def collect_progress(self, summary: Any, result: Any) -> None:
        rate = summary.episodes / max(summary.elapsed, 1e-9)
        self._update("collect", summary.skipped + summary.episodes, summary.total,
                     f"{rate:.2f} ep/s, success {summary.successes}/{summary.episodes}")

    def train_progress(self, m: dict[str, Any]) -> None:
        self._update("train", m["epoch"], self._total,
                     f"loss {m['loss']:+.4f}, {m['frames_per_s']:,.0f} frames/s"
                     + (" warm-up" if m["warmup"] else ""))

    def eval_progress(self, done: int, total: int, job: Any) -> None:
        self._update("eval", done, total, f"{job.robot_id} done")

    def close(self) -> None:
        self._close_bar()


@app.command()
def demo(
    out: Annotated[str, typer.Option("--out", help="output folder")] = "locodata-demo",
    workers: Annotated[int, typer.Option("--workers", help="worker processes")] = 2,
    seed: Annotated[int, typer.Option("--seed", help="seed of every stage")] = 0,
    fresh: Annotated[bool, typer.Option(
        "--fresh", help="delete a previous demo in --out first (else its stages are reused)")
                     ] = False,
) -> None:
    """Collect a small pool, compose a setting (flat from Go1 and Stoch3), train a small
    policy, evaluate it on seen and unseen robots (zero-shot), print the table and write the
    plots. No network; minutes on a laptop.
    """
    from locodata.cli.core import console
    from locodata.cli.evaluate import print_results
    from locodata.eval.evaluate import machine_info
    from locodata.paper.pipeline import DEMO_SETTING, SCALES, run_pipeline

    root = Path(out)
    if fresh and root.exists():
        if not any((root / m).exists() for m in DEMO_MARKERS):
            from locodata.errors import LocoDataError

            raise LocoDataError(f"{root}: not a locodata demo folder; not deleting it")
        shutil.rmtree(root)
    scale = SCALES["demo"]
    started = time.perf_counter()
    console.print(f"[bold]locodata demo[/]: {DEMO_SETTING.description}; evaluated on"
                  f" {scale.eval_robots} over {scale.eval_terrains} (Aliengo, B1 and A1 are"
                  f" unseen: zero-shot). Output: {root}/")
    outcomes, shared = run_pipeline([DEMO_SETTING], scale, root, workers=workers, seed=seed,
                                    reporter=RichReporter(console))
    o = outcomes[0]
    wall = time.perf_counter() - started
    if o.error:
        from locodata.errors import LocoDataError

        raise LocoDataError(f"demo: the setting could not be composed: {o.error}")
    console.rule("[bold]result")
    print_results(o.results, console)
    summary = {"wall_s": round(wall, 1), "collect_s": round(shared.collect, 1),
               **{f"{k}_s": round(v, 1) for k, v in vars(o.times).items()},
               "machine": machine_info(), "setting": o.to_dict()}
    (root / "demo.json").write_text(json.dumps(summary, indent=2) + "\n")
    plots = sorted((o.eval_dir / "plots").glob("*.png")) if o.eval_dir else []
    console.print(f"\n[bold]done in {wall / 60:.1f} min[/] (collect {shared.collect:.0f} s,"
                  f" train {o.times.train:.0f} s, eval {o.times.eval:.0f} s). Files:")
    for label, path in [
        ("pools (collected expert data)",
         ", ".join(str(p) for p in sorted(root.glob("pool-*")))),
        ("composed setting (view, roles)", str(o.data)),
        ("trained policy (locodata train run)", str(o.run)),
        ("results table", f"{o.eval_dir}/results.md  (.csv, .json, episodes.csv)"),
        ("plots", f"{o.eval_dir}/plots/ ({len(plots)} PNG: table, heatmap, gait, trajectory,"
                  " attention)"),
    ]:
        console.print(f"  {label:<38} {path}")
    console.print(f"next (the same table, 3 episodes per cell): locodata eval --policy {o.run}"
                  f" --setting-from {o.data} --robots {scale.eval_robots}"
                  f" --terrains {scale.eval_terrains}"
                  + (" --command-from-data" if scale.command_from_data else "")
                  + f" --episodes 3 --out {root}/eval-more")


@app.command()
def reproduce(
    settings: Annotated[str, typer.Option("--settings", help="paper settings, e.g. 1-5 or 1,3")
                        ] = "1-5",
    scale: Annotated[str, typer.Option("--scale", help="demo, small (2-core CPU) or paper")
                     ] = "small",
    out: Annotated[str | None, typer.Option("--out", help="output folder")] = None,
    workers: Annotated[int, typer.Option("--workers", help="worker processes")] = 2,
    seed: Annotated[int, typer.Option("--seed", help="seed of every stage")] = 0,
    report: Annotated[str | None, typer.Option(
        "--report", help="also write the comparison markdown here (e.g. docs/results.md)")
                      ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Collect → compose → train → eval for each of the paper's settings; our table beside
    the paper's Table 2 with the cost of the run. Interrupted runs continue where they stopped.
    """
    from locodata.cli.core import console, emit_json, err_console
    from locodata.eval.evaluate import machine_info
    from locodata.paper.pipeline import parse_settings, run_pipeline, scale_named
    from locodata.paper.report import comparison_markdown

    names = parse_settings(settings)
    sc = scale_named(scale)
    root = Path(out or f"reproduce-{sc.name}")
    command = f"locodata reproduce --settings {settings} --scale {sc.name} --workers {workers}"
    machine = machine_info()
    state: dict[str, Any] = {}

    def write_report(outcomes, shared) -> None:
        """(Re)written after every setting, so an interrupted run still leaves a report."""
        text = comparison_markdown(outcomes, shared, sc, machine, command=command)
        (root / "results.md").write_text(text)
        if report:
            Path(report).write_text(text)
        summary = {"scale": sc.name, "collect_s": round(shared.collect, 1),
                   "settings": [o.to_dict() for o in outcomes],
                   "report": str(root / "results.md")}
        (root / "reproduce.json").write_text(json.dumps(summary, indent=2) + "\n")
        state.update(text=text, summary=summary)

    reporter = RichReporter(err_console if as_json else console)  # --json: stdout is the JSON
    run_pipeline(names, sc, root, workers=workers, seed=seed, reporter=reporter,
                 on_setting=write_report)
    text, summary = state.get("text", ""), state.get("summary", {})
    if as_json:
        emit_json(summary)
        return
    console.print(text)
    console.print(f"report: {root / 'results.md'}" + (f" and {report}" if report else ""))
