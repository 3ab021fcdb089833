"""Core commands: robots, info, validate."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from locodata.cli.app import app

console = Console()
#: progress and warnings of commands whose ``--json`` output owns stdout
err_console = Console(stderr=True)


def emit_json(obj: object) -> None:
    """Print one JSON object on stdout (no rich formatting)."""
    typer.echo(json.dumps(obj, indent=None, sort_keys=False, default=str))


@app.command()
def robots(as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False) -> None:
    """List the robot registry (the paper's nine robots and any registered ones)."""
    from locodata import robots as registry

    specs = registry.list_robots()
    if as_json:
        emit_json([s.model_dump(mode="json") for s in specs])
        return
    table = Table(title="locodata robots")
    for col in ("id", "name", "maker", "mass kg", "base l×w m", "thigh/calf m", "kp", "tags"):
        table.add_column(col)
    for s in specs:
        table.add_row(s.id, s.display_name, s.maker, f"{s.mass:g}",
                      f"{s.base_length:.2f}×{s.base_width:.2f}",
                      f"{s.thigh_length:.2f}/{s.calf_length:.2f}", f"{s.kp[0]:.0f}",
                      ",".join(s.tags))
    console.print(table)


def info_dict(uri: str) -> dict:
    """The object ``locodata info --json`` prints."""
    from locodata.dataset.opener import open_dataset
    from locodata.format.card import summary_groups

    ds = open_dataset(uri)
    m = ds.manifest
    return {
        "name": m.name,
        "format_version": m.format_version,
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "fps": m.fps,
        "robots": sorted(m.robots),
        "features": list(m.features),
        "shards": len(m.shards),
        "view": m.is_view,
        "setting": m.setting,
        "groups": summary_groups(ds.episodes),
        "roles": m.roles,
        "simulator": (m.provenance.simulator.model_dump(mode="json")
                      if m.provenance and m.provenance.simulator else None),
    }


@app.command()
def info(
    path: Annotated[str, typer.Argument(help="dataset directory or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Show what a dataset holds: counts per robot × terrain × skill, success rates, roles."""
    d = info_dict(path)
    if as_json:
        emit_json(d)
        return
    console.print(f"[bold]{d['name']}[/] locodata {d['format_version']} · {d['episodes']} episodes"
                  f" · {d['frames']} frames · {d['fps']:g} Hz · {d['shards']} shard(s)"
                  + (" · view" if d["view"] else ""))
    if d["simulator"]:
        sim = d["simulator"]
        console.print(f"simulated with {sim['name']} {sim['version']} (dt {sim['dt']:g} s ×"
                      f" {sim['decimation']}, {sim['integrator']})")
    table = Table()
    for col in ("robot", "terrain", "skill", "episodes", "frames", "success"):
        table.add_column(col)
    for g in d["groups"]:
        table.add_row(g["robot"], g["terrain"], g["skill"], str(g["episodes"]), str(g["frames"]),
                      f"{g['success_rate']:.0%}")
    console.print(table)
    if d["roles"]:
        roles = Table(title=f"roles (setting {d['setting']})" if d["setting"] else "roles")
        roles.add_column("robot")
        roles.add_column("role")
        for rid, role in d["roles"].items():
            roles.add_row(rid, role)
        console.print(roles)


@app.command()
def validate(
    path: Annotated[str, typer.Argument(help="dataset directory or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    deep: Annotated[bool, typer.Option("--deep", help="also re-derive stats and compare")] = False,
    replay: Annotated[int, typer.Option(
        "--replay", metavar="N",
        help="also re-simulate N sim episodes from their seed and applied actions and compare"
             " the observations (needs the sim extra)")] = 0,
) -> None:
    """Check a dataset against the format spec; exit 1 with one line per problem."""
    from locodata.dataset.validate import validate as run_validate

    problems = run_validate(path, deep=deep)
    if replay > 0:
        from locodata.dataset.validate import Problem
        from locodata.errors import LocoDataError, require

        require("mujoco", "sim")
        from locodata.sim.replay import check_replay

        try:
            problems += check_replay(path, episodes=replay)
        except LocoDataError as exc:  # e.g. the dataset does not open at all
            problems.append(Problem("error", path, f"cannot replay: {exc}"))
    errors = [p for p in problems if p.severity == "error"]
    if as_json:
        emit_json({"ok": not errors, "problems": [p.to_dict() for p in problems]})
    else:
        for p in problems:
            typer.echo(str(p), err=p.severity == "error")
        if not errors:
            typer.echo(f"ok: {path} is a valid locodata dataset"
                       + (f" ({len(problems)} warning(s))" if problems else ""))
    if errors:
        raise typer.Exit(1)


@app.command()
def doctor(
    path: Annotated[str, typer.Argument(help="dataset directory or URL")],
    as_json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
    max_episodes: Annotated[int | None, typer.Option(
        help="check the first N episodes only [all]")] = None,
) -> None:
    """Report training hazards a valid dataset can still hold; exit 1 on an error finding."""
    from locodata.dataset.doctor import doctor as run_doctor

    report = run_doctor(path, max_episodes=max_episodes)
    if as_json:
        emit_json(report.to_dict())
    else:
        table = Table(title=f"{report.uri}: {report.episodes_checked} of"
                            f" {report.episodes_total} episodes checked")
        for column in ("robot", "terrain", "episodes", "frames", "success", "terminations",
                       "command vx"):
            table.add_column(column)
        for g in report.groups:
            table.add_row(g.robot, g.terrain, str(g.episodes), str(g.frames),
                          f"{g.successes}/{g.episodes}",
                          ", ".join(f"{k} {v}" for k, v in sorted(g.terminations.items())),
                          f"{g.command_vx[0]:g}–{g.command_vx[1]:g}")
        Console().print(table)
        for finding in report.findings:
            typer.echo(str(finding), err=finding.severity == "error")
        if not report.findings:
            typer.echo("no findings")
    if not report.ok:
        raise typer.Exit(1)
