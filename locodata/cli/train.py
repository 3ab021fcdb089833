"""``locodata train`` (GRoQ-LoCO behaviour cloning) and ``locodata export RUN --onnx|--native``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from locodata.cli.app import app
from locodata.cli.core import emit_json
from locodata.cli.progress import stage_progress
from locodata.errors import LocoDataError

console = Console(stderr=True)

def _sigma_line(names: list[str], sigma: list[float]) -> str:
    return " ".join(f"{n}={s:.3f}" for n, s in zip(names, sigma, strict=False))


class _ProgressView:
    """Rich progress: a bar with loss / action MSE / frames/s, and a σ line every log interval."""

    def __init__(self, total: int, start: int, log_every: int, names: list[str]) -> None:
        self.names, self.log_every = names, log_every
        self.progress = stage_progress(console, "train")
        self.task = self.progress.add_task("train", total=total, completed=start, info="")

    def __enter__(self) -> _ProgressView:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def __call__(self, m: dict[str, Any]) -> None:
        warm = " warm-up" if m["warmup"] else ""
        info = (f"loss {m['loss']:+.4f}  mse {m['action_mse']:.4f}  "
                f"{m['frames_per_s']:,.0f} frames/s{warm}")
        self.progress.update(self.task, completed=m["epoch"], info=info)
        if m["epoch"] % self.log_every == 0:
            self.progress.console.print(f"epoch {m['epoch']}: loss {m['loss']:+.4f}  σ "
                                        + _sigma_line(self.names, m["sigma"]))


def _report_table(rep: dict[str, Any]) -> Table:
    table = Table(title=f"run {rep['run']}")
    table.add_column("metric")
    table.add_column("value")
    rows = [
        ("epochs (sampled batches)", f"{rep['epochs']}"
         + (f" (resumed at {rep['resumed_from']})" if rep["resumed_from"] else "")),
        ("updates (Adam steps)", str(rep["updates"])),
        ("frames trained", f"{rep['frames']:,}"),
        ("time", f"{rep['seconds']:.1f} s"),
        ("frames/s", f"{rep['frames_per_s']:,.0f}"),
        ("loss first → last", f"{rep['loss_first']:+.4f} → {rep['loss_last']:+.4f}"),
    ]
    if rep.get("val_action_mse") is not None:
        ratio = rep["val_baseline_mse"] / max(rep["val_action_mse"], 1e-12)
        rows.append(("held-out action MSE", f"{rep['val_action_mse']:.5f}"))
        rows.append(("mean-action baseline MSE", f"{rep['val_baseline_mse']:.5f} ({ratio:.1f}×)"))
    rows.append(("σ per joint", _sigma_line(rep["action_names"], rep["sigma"])))
    if rep.get("constant_inputs"):
        rows.append(("constant in the data (ignored by the policy)",
                     ", ".join(rep["constant_inputs"])))
    for k, v in rows:
        table.add_row(k, v)
    return table


@app.command()
def train(
    data: Annotated[str, typer.Option("--data", help="dataset directory or URL")],
    out: Annotated[Path, typer.Option("--out", help="run directory to write")],
    steps: Annotated[int, typer.Option(help="epochs (one sampled batch each, as in the paper)")
                     ] = 1000,
    batch: Annotated[int | None, typer.Option(help="episodes per batch [400]")] = None,
    window: Annotated[int | None, typer.Option(help="attention window W [100]")] = None,
    tbptt: Annotated[int | None, typer.Option(help="steps per update / BPTT truncation [20]")
                     ] = None,
    warmup: Annotated[int | None, typer.Option(help="epochs resetting the state after each"
                                               " update [50]")] = None,
    lr: Annotated[float | None, typer.Option(help="Adam learning rate [1e-3]")] = None,
    lr_schedule: Annotated[str | None, typer.Option(
        help="constant (the paper) or cosine (decays to --lr-final over --steps; a lower,"
             " steadier held-out error on stair-crawl data) [constant]")] = None,
    lr_final: Annotated[float | None, typer.Option(help="cosine schedule's last rate [1e-5]")
                        ] = None,
    sampling: Annotated[str | None, typer.Option(
        help="episodes (the paper: walk whole episodes, an update per --tbptt chunk) or windows"
             " (an epoch = one update on --batch random windows after --burn-in frames)"
             " [episodes]")] = None,
    burn_in: Annotated[int | None, typer.Option(
        help="windows: frames run without gradient before the trained ones [--window]")] = None,
    oversample_level_changes: Annotated[float | None, typer.Option(
        help="windows: draw windows where a foot changes level (crosses a riser) this many times"
             " as often [1]")] = None,
    model: Annotated[str | None, typer.Option(
        help="model sizes as JSON, e.g. '{\"emb_dim\": 32, \"gru_hidden\": 32,"
             " \"mlp_hidden\": 128}' [the paper's]")] = None,
    seed: Annotated[int | None, typer.Option(help="seed [0]")] = None,
    robot_encoding: Annotated[bool, typer.Option(
        "--robot-encoding", help="append the robot encoding (appendix-B ablation)")] = False,
    layout: Annotated[str | None, typer.Option(help="observation layout [groq57]")] = None,
    robot: Annotated[str | None, typer.Option(help="train on these robots only (a,b)")] = None,
    terrain: Annotated[str | None, typer.Option(help="these terrains only (a,b)")] = None,
    skill: Annotated[str | None, typer.Option(help="these skills only (a,b)")] = None,
    val_fraction: Annotated[float | None, typer.Option(
        help="hold out this fraction of episodes and report their action MSE [0]")] = None,
    save_every: Annotated[int | None, typer.Option(help="epochs between checkpoints [50]")
                          ] = None,
    log_every: Annotated[int | None, typer.Option(help="epochs between σ lines [10]")] = None,
    threads: Annotated[int | None, typer.Option(help="torch CPU threads")] = None,
    device: Annotated[str, typer.Option(
        help="cpu, cuda (under torchrun: each rank's LOCAL_RANK GPU) or auto")] = "cpu",
    dist_backend: Annotated[str, typer.Option(
        help="under torchrun: auto (nccl on a GPU, gloo on the CPU), gloo or nccl")] = "auto",
    resume: Annotated[bool, typer.Option("--resume", help="continue the run in --out")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print the report as JSON")] = False,
) -> None:
    """Train a GRoQ-LoCO policy on a dataset; RUN/ gets config, weights, stats, layout.

    Under ``torchrun`` every process trains on its own share of the episodes and rank 0 writes
    the run (see docs/scale.md).
    """
    from locodata.errors import require

    require("torch", "bc")
    from locodata.bc import checkpoint as ck
    from locodata.bc.training import distributed as dd
    from locodata.bc.training.config import TrainConfig
    from locodata.bc.training.trainer import Trainer

    given = {k: v for k, v in {
        "batch": batch, "window": window, "tbptt": tbptt, "warmup": warmup, "lr": lr,
        "lr_schedule": lr_schedule, "lr_final": lr_final, "sampling": sampling,
        "burn_in": burn_in, "oversample_level_changes": oversample_level_changes,
        "model": _model_overrides(model),
        "seed": seed, "layout": layout, "robot": robot, "terrain": terrain, "skill": skill,
        "val_fraction": val_fraction, "save_every": save_every, "log_every": log_every,
    }.items() if v is not None}
    ctx = dd.init_distributed(dist_backend, device) if dd.launched_by_torchrun() else None
    finished = False
    try:
        options = dict(data=data, out=str(out), steps=steps, threads=threads,
                       robot_encoding=robot_encoding,
                       rank=ctx.rank if ctx else 0, world_size=ctx.world_size if ctx else 1,
                       device=ctx.device if ctx else dd.resolve_device(device), **given)
        stored = resume and (out / ck.CONFIG_NAME).exists()
        cfg = TrainConfig.resumed_from(out, **options) if stored else TrainConfig(**options)
        trainer = Trainer(cfg, resume=resume)
        if cfg.rank != 0:  # rank 0 reports for the job
            trainer.fit()
            finished = True
            return
        with _ProgressView(cfg.steps, min(trainer.epoch, cfg.steps), cfg.log_every,
                           trainer.action_names) as view:
            rep = trainer.fit(view).to_dict()
        finished = True
    finally:
        if ctx is not None:
            dd.shutdown(wait_for_peers=finished)
    if as_json:
        emit_json(rep)
    else:
        Console().print(_report_table(rep))


@app.command()
def export(
    run: Annotated[Path, typer.Argument(help="training run directory")],
    onnx: Annotated[bool, typer.Option("--onnx", help="write a single-step ONNX graph")] = False,
    native: Annotated[bool, typer.Option(
        "--native", help="write the compiled (numba) step's weights")] = False,
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="file to write [RUN/policy.onnx, RUN/policy_native.npz]; with"
        " one format only")] = None,
) -> None:
    """Export a trained policy for deployment (``--onnx``: state-in, state-out step graph;
    ``--native``: weights for ``Policy.load(RUN, backend="numba")``)."""
    from locodata.errors import LocoDataError

    if not (onnx or native):
        raise LocoDataError("choose an export format: --onnx, --native (or both)")
    if onnx and native and output is not None:
        raise LocoDataError("--output names one file: export one format at a time with it")
    if onnx:
        from locodata.bc.deploy.export import export_onnx

        typer.echo(f"wrote {export_onnx(run, output)} (checked against torch)")
    if native:
        from locodata.bc.deploy.native import export_native

        typer.echo(f"wrote {export_native(run, output)} (checked against torch)")


def _model_overrides(text: str | None) -> dict | None:
    """``--model``'s JSON object (None when not given)."""
    if text is None:
        return None
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise LocoDataError(f"--model is not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise LocoDataError(f"--model must be a JSON object, got {text!r}")
    return value
