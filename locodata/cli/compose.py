"""``locodata compose``: build a paper setting (or a custom one) from collected pools."""

from __future__ import annotations

from typing import Annotated

import typer

from locodata.cli.app import app


@app.command()
def compose(
    source: Annotated[list[str], typer.Option("--source", help="a pool to draw from (repeatable)")],
    out: Annotated[str, typer.Option("--out", help="folder of the composed dataset")],
    setting: Annotated[
        str | None, typer.Option("--setting", help="the paper's setting: 1, 2, 3, 4 or 5")
    ] = None,
    spec: Annotated[
        str | None, typer.Option("--spec", help="a custom setting (YAML or JSON file)")
    ] = None,
    episodes_per_group: Annotated[
        int | None,
        typer.Option("--episodes-per-group", help="episodes per robot × skill (default: smallest)"),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="selection seed")] = 0,
    stair_heights: Annotated[
        str | None,
        typer.Option("--stair-heights", help="step heights in m (presets: 0.13,0.17)"),
    ] = None,
    materialize: Annotated[
        bool, typer.Option("--materialize", help="copy frames instead of writing a view")
    ] = False,
    include_failed: Annotated[
        bool, typer.Option("--include-failed", help="also select unsuccessful episodes")
    ] = False,
    all_episodes: Annotated[
        bool, typer.Option("--all-episodes", help="every episode of every robot × skill cell, no"
                           " balancing (an aggregation of pools, e.g. DAgger rounds)")
    ] = False,
    name: Annotated[str | None, typer.Option("--name", help="dataset name")] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="replace --out if it exists")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Select balanced, seeded robot × skill data from pools into a view (or copy) with roles.

    Example: locodata compose --setting 3 --source pool/ --out setting3/ --episodes-per-group 50
    """
    from locodata.cli.core import console, emit_json, info_dict
    from locodata.compose.composer import compose as run_compose
    from locodata.compose.settings import paper_label
    from locodata.errors import SelectionError

    if (setting is None) == (spec is None):
        raise SelectionError("give exactly one of --setting 1..5 or --spec FILE")
    ds = run_compose(
        setting if setting is not None else spec, source, out,
        episodes_per_group=episodes_per_group, seed=seed, stair_heights=stair_heights,
        materialize=materialize, include_failed=include_failed, name=name, overwrite=overwrite,
        balance=not all_episodes,
    )
    params = ds.manifest.provenance.parameters
    if as_json:
        emit_json({**info_dict(ds.root), "path": ds.root,
                   "episodes_per_group": params["episodes_per_group"]})
        return
    from rich.table import Table

    m = ds.manifest
    kind = "copy" if params["materialized"] else "view"
    console.print(f"setting {m.setting} ({kind}) -> {ds.root}: {ds.num_episodes} episodes,"
                  f" {ds.num_frames} frames, {params['episodes_per_group']} per robot × skill")
    table = Table(title="roles")
    for col in ("robot", "role", "paper label", "flat episodes", "stair episodes"):
        table.add_column(col)
    skills = ds.episodes["skill"].to_pylist()
    robots = ds.robot_ids.tolist()
    for rid, role in (m.roles or {}).items():
        counts = [sum(1 for r, s in zip(robots, skills, strict=True) if r == rid and s == k)
                  for k in ("flat", "stair")]
        table.add_row(rid, role, paper_label(role), *(str(c) for c in counts))
    console.print(table)
