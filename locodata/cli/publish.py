"""``locodata publish DIR --to URI``: share a dataset on the hub, in a bucket or a folder."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from locodata.cli.app import app


def parse_storage_options(items: list[str] | None) -> dict[str, object]:
    """``["endpoint_url=http://h:9000", "anon=true"]`` -> ``{"endpoint_url": …, "anon": True}``.

    Values are read as JSON when they parse (numbers, true/false, objects), else kept as text.
    """
    from locodata.errors import LocoDataError

    out: dict[str, object] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise LocoDataError(f"--storage-option '{item}': expected KEY=VALUE")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


@app.command()
def publish(
    path: Annotated[str, typer.Argument(help="dataset directory (or URL) to publish")],
    to: Annotated[str, typer.Option("--to", help="hf://datasets/ORG/NAME, s3://BUCKET/PREFIX,"
                                    " file:///PATH or any fsspec URL")],
    private: Annotated[bool, typer.Option("--private", help="create the hub repo private")] = False,
    message: Annotated[str | None, typer.Option("--message", help="hub commit message")] = None,
    storage_option: Annotated[list[str] | None, typer.Option(
        "--storage-option", "-o",
        help="filesystem option KEY=VALUE, repeatable (e.g. endpoint_url=http://h:9000)")] = None,
    large_folder: Annotated[bool | None, typer.Option(
        "--large-folder/--single-commit",
        help="hub: upload data with upload_large_folder (default: automatic above 20 GiB)")] = None,
    verify: Annotated[bool, typer.Option(
        "--verify", help="re-hash files already at the target instead of trusting its manifest"
    )] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """Publish a dataset: shards, episodes, stats, a dataset card, and the manifest last.

    Re-running skips files already at the target, so an interrupted publish is resumed.
    """
    from locodata.publish.release import publish as run_publish

    result = run_publish(path, to, private=private, message=message,
                         storage_options=parse_storage_options(storage_option),
                         large_folder=large_folder, verify=verify)
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
        return
    for w in result.warnings:
        typer.echo(w, err=True)
    how = " (materialised)" if result.materialized else ""
    typer.echo(f"published {path}{how} -> {result.uri}: uploaded {len(result.uploaded)} file(s)"
               f" ({result.uploaded_bytes / 1e6:.2f} MB), skipped {len(result.skipped)} already"
               f" there, deleted {len(result.deleted)} stale"
               + (f", commit {result.commit}" if result.commit else ""))
