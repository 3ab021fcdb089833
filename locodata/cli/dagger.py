"""``locodata dagger``: student-in-the-loop rounds from an expert pool (collect, compose, train)."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from locodata.cli.app import app
from locodata.errors import LocoDataError


@app.command()
def dagger(
    pool: Annotated[str, typer.Option(help="the expert pool (written by locodata collect)")],
    out: Annotated[str, typer.Option(help="the loop's folder (round-K/pool, data, run)")],
    rounds: Annotated[int, typer.Option(help="student-in-the-loop rounds after round 0")] = 2,
    betas: Annotated[str, typer.Option(
        help="per round, the probability per step that the expert's action is applied")
                     ] = "0.5,0.25",
    episodes: Annotated[int, typer.Option(
        help="student episodes per robot × terrain in each round")] = 16,
    train: Annotated[str, typer.Option(
        help="training options as JSON (TrainConfig fields), e.g. '{\"steps\": 800, \"batch\":"
             " 8, \"layout\": \"groq57_applied\"}'")] = "{}",
    seed: Annotated[int, typer.Option(help="round K collects with seed + K")] = 1,
    workers: Annotated[int, typer.Option(help="collection worker processes")] = 1,
) -> None:
    """Train a student on POOL, let it drive while the expert labels, aggregate, retrain."""
    from locodata.errors import require

    require("torch", "bc")
    require("mujoco", "sim")
    from locodata.bc.training.config import TrainConfig
    from locodata.paper.dagger import DaggerPlan
    from locodata.paper.dagger import dagger as run_dagger

    try:
        options = json.loads(train)
        beta_list = tuple(float(b) for b in betas.split(",") if b.strip())
    except ValueError as exc:
        raise LocoDataError(f"dagger: --train must be a JSON object and --betas numbers ({exc})"
                            ) from None
    if not isinstance(options, dict):
        raise LocoDataError("dagger: --train must be a JSON object")
    plan = DaggerPlan(rounds=rounds, betas=beta_list, episodes=episodes, seed=seed)
    try:
        template = TrainConfig(data="", out="", **options)
    except TypeError as exc:
        raise LocoDataError(f"dagger: --train has an unknown option ({exc})") from None
    result = run_dagger(out, pool, plan, template, workers=workers)
    typer.echo(f"rounds 0–{rounds} trained; the last student: {result.runs[-1]}")
