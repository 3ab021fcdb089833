"""Helpers for the hub tests (a module with a unique name: several test folders have a conftest)."""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


def make_view(source: Path, out: Path, robot: str) -> Path:
    """A hand-built view of ``source``'s episodes of ``robot`` (shards stay in the source)."""
    from locodata.format.files import EPISODES_NAME, MANIFEST_NAME, atomic_write_bytes, sha256_bytes
    from locodata.format.manifest import load_manifest
    from locodata.format.models import Counts, FileInfo, Manifest, Provenance, SourceRef
    from locodata.format.tables import EPISODE_SCHEMA

    src = load_manifest(source / MANIFEST_NAME)
    episodes = pq.read_table(source / EPISODES_NAME)
    rows = [r for r in episodes.to_pylist() if r["robot_id"] == robot]
    used = sorted({r["shard"] for r in rows})
    shards = [src.shards[i].model_copy(update={"source": 0}) for i in used]
    for new_index, r in enumerate(rows):
        r["episode_index"] = new_index
        r["shard"] = used.index(r["shard"])
    table = pa.Table.from_pylist(rows, schema=EPISODE_SCHEMA)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    ep_bytes = sink.getvalue().to_pybytes()
    out.mkdir(parents=True)
    atomic_write_bytes(out / EPISODES_NAME, ep_bytes)
    manifest = Manifest(
        name=f"{robot}-view", created=src.created, generator="test", fps=src.fps,
        features=src.features, robots={robot: src.robots[robot]},
        counts=Counts(episodes=len(rows), frames=sum(r["length"] for r in rows)),
        episodes_file=FileInfo(path=EPISODES_NAME, rows=len(rows), bytes=len(ep_bytes),
                               sha256=sha256_bytes(ep_bytes)),
        shards=shards,
        provenance=Provenance(sources=[SourceRef(
            uri=os.path.relpath(source, out),
            manifest_sha256=sha256_bytes((source / MANIFEST_NAME).read_bytes()))], tool="test"),
        roles={robot: "FS"}, setting="custom",
    )
    atomic_write_bytes(out / MANIFEST_NAME, manifest.model_dump_json(indent=2).encode())
    return out
