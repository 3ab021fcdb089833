"""``locodata convert``: to and from LeRobot v3.0 and MCAP / ROS 2.

Examples::

    locodata convert pool/ --to lerobot pool-lerobot/
    locodata convert pool/ --to mcap pool-mcap/          # JSON-schema profile (Foxglove)
    locodata convert pool/ --to mcap-ros2 pool-ros2/     # sensor_msgs/... in CDR
    locodata convert pool-lerobot/ --from lerobot --out pool-again/
    locodata convert their-lerobot/ --from lerobot --out theirs/ --mapping map.yaml
    locodata convert bag.mcap --from mcap --out from-robot/ --mapping topics.yaml --fps 50
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Annotated, Any

import typer

from locodata.cli.app import app
from locodata.errors import LocoDataError, MissingExtraError

TARGETS = ("lerobot", "mcap", "mcap-ros2")
SOURCES = ("lerobot", "mcap")
_EXTRA_OF = {"lerobot": "lerobot", "mcap": "mcap"}


class ConvertUsageError(LocoDataError):
    """The convert command was given an impossible combination of options."""


def converter_module(name: str) -> Any:
    """Import ``locodata.converters.<name>``; a missing module or dependency is one clear line."""
    module = f"locodata.converters.{name}"
    try:
        return importlib.import_module(module)
    except MissingExtraError:
        raise
    except ImportError as exc:
        missing = exc.name or module
        if missing == module or missing.startswith("locodata"):
            raise MissingExtraError(_EXTRA_OF[name], module) from None
        raise MissingExtraError(_EXTRA_OF[name], missing.split(".")[0]) from None


def run_convert(
    src: str,
    *,
    to: str | None = None,
    dest: str | None = None,
    source_format: str | None = None,
    mapping: str | None = None,
    repo_id: str | None = None,
    fps: float = 50.0,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Do one conversion and return a summary (what ``locodata convert --json`` prints)."""
    if (to is None) == (source_format is None):
        raise ConvertUsageError("give exactly one of --to FORMAT OUT or --from FORMAT --out DIR")
    if dest is None:
        raise ConvertUsageError("missing the output: --to FORMAT OUT or --from FORMAT --out DIR")
    if to is not None:
        if to not in TARGETS:
            raise ConvertUsageError(f"--to {to!r}: choose one of {', '.join(TARGETS)}")
        if mapping is not None:
            raise ConvertUsageError("--mapping applies to --from imports only")
        if to == "lerobot":
            path = converter_module("lerobot").to_lerobot(
                src, dest, repo_id=repo_id, overwrite=overwrite
            )
            info = _lerobot_info(path)
            return {"to": to, "out": str(path), **info}
        profile = "ros2" if to == "mcap-ros2" else "json"
        files = converter_module("mcap").to_mcap(src, dest, profile=profile, overwrite=overwrite)
        return {"to": to, "out": str(dest), "files": [str(f) for f in files]}
    if source_format not in SOURCES:
        raise ConvertUsageError(f"--from {source_format!r}: choose one of {', '.join(SOURCES)}")
    if source_format == "lerobot":
        ds = converter_module("lerobot").from_lerobot(
            src, dest, mapping=mapping, overwrite=overwrite
        )
    else:
        ds = converter_module("mcap").from_mcap(
            src, dest, mapping=mapping, fps=fps, overwrite=overwrite
        )
    return {
        "from": source_format,
        "out": str(dest),
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "robots": sorted(set(ds.robot_ids.tolist())),
    }


def _lerobot_info(path: Path) -> dict[str, Any]:
    import json

    info = json.loads((Path(path) / "meta" / "info.json").read_text())
    return {
        "episodes": info["total_episodes"],
        "frames": info["total_frames"],
        "tasks": info["total_tasks"],
    }


@app.command()
def convert(
    src: Annotated[str, typer.Argument(help="input: a locodata dataset, LeRobot folder or MCAP")],
    dest: Annotated[str | None, typer.Argument(help="output of --to (or use --out)")] = None,
    to: Annotated[
        str | None, typer.Option("--to", help="export to: lerobot, mcap, mcap-ros2")
    ] = None,
    source_format: Annotated[
        str | None, typer.Option("--from", help="import from: lerobot, mcap")
    ] = None,
    out: Annotated[str | None, typer.Option("--out", help="output folder")] = None,
    mapping: Annotated[
        str | None, typer.Option("--mapping", help="YAML/JSON file mapping foreign keys/topics")
    ] = None,
    repo_id: Annotated[
        str | None, typer.Option("--repo-id", help="LeRobot repo id for the card")
    ] = None,
    fps: Annotated[
        float, typer.Option("--fps", help="control rate to resample MCAP imports to")
    ] = 50.0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="replace a non-empty output")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON summary")] = False,
) -> None:
    """Convert between locodata and LeRobot v3.0 / MCAP (ROS 2) datasets, either way.

    The output is written to a temp folder beside the target and moved into place only when
    complete, so a failed conversion leaves nothing behind.
    """
    if dest is not None and out is not None and dest != out:
        raise ConvertUsageError("give the output once: positional OUT or --out DIR")
    summary = run_convert(
        src,
        to=to,
        dest=out or dest,
        source_format=source_format,
        mapping=mapping,
        repo_id=repo_id,
        fps=fps,
        overwrite=overwrite,
    )
    if as_json:
        from locodata.cli.core import emit_json

        emit_json(summary)
        return
    if "to" in summary:
        what = {
            "lerobot": "LeRobot v3.0 dataset",
            "mcap": "MCAP (JSON schema)",
            "mcap-ros2": "MCAP (ROS 2 CDR)",
        }[summary["to"]]
        detail = (
            f"{summary['episodes']} episodes, {summary['frames']} frames"
            if "frames" in summary
            else f"{len(summary['files'])} file(s)"
        )
        typer.echo(f"wrote {what} {summary['out']} ({detail})")
    else:
        typer.echo(
            f"wrote locodata dataset {summary['out']} ({summary['episodes']} episodes, "
            f"{summary['frames']} frames, robots {', '.join(summary['robots'])})"
        )


__all__ = ["convert", "converter_module", "run_convert"]
