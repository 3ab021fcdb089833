"""Vector features stored as other Parquet list forms (what a writer without Arrow's schema
footer writes) read as the same frames; a list of the wrong length or with nulls is refused."""

from __future__ import annotations

import hashlib
import io
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import locodata
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.errors import FormatError


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("forms") / "ds", robots=["go1"],
                                  terrains=["flat"], episodes_per_group=3, length=(20, 30),
                                  seed=2)


def rewritten(source, tmp_path, edit, *, store_schema=True):
    """A copy of ``source`` whose first shard is rewritten by ``edit`` (manifest re-signed)."""
    root = tmp_path / "copy"
    shutil.copytree(source.root, root)
    rel = source.manifest.shards[0].path
    table = edit(pq.read_table(root / rel))
    sink = io.BytesIO()
    pq.write_table(table, sink, store_schema=store_schema)
    data = sink.getvalue()
    (root / rel).write_bytes(data)
    manifest = json.loads((root / "locodata.json").read_text())
    manifest["shards"][0].update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    (root / "locodata.json").write_text(json.dumps(manifest))
    return root


def frames(root):
    ds = locodata.open(root)
    return [ds.episode(i, ["joint_pos", "action"]) for i in range(ds.num_episodes)]


def relisted(table, name, kind):
    column = table[name].combine_chunks()
    values = column.flatten()
    n = column.type.list_size
    offsets = pa.array(np.arange(len(column) + 1) * n, pa.int32() if kind == "list" else
                       pa.int64())
    cls = pa.ListArray if kind == "list" else pa.LargeListArray
    return table.set_column(table.column_names.index(name), name, cls.from_arrays(offsets, values))


def test_a_shard_without_the_arrow_footer_reads_the_same_frames(source, tmp_path):
    root = rewritten(source, tmp_path, lambda t: t, store_schema=False)
    stored = pq.read_table(root / source.manifest.shards[0].path)
    assert pa.types.is_list(stored["joint_pos"].type)  # no footer: a plain Parquet list
    for a, b in zip(frames(root), frames(source.root), strict=True):
        assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not [p for p in locodata.validate(root) if p.severity == "error"]


@pytest.mark.parametrize("kind", ["list", "large_list"])
def test_list_forms_of_the_right_length_are_read(source, tmp_path, kind):
    root = rewritten(source, tmp_path, lambda t: relisted(t, "joint_pos", kind))
    for a, b in zip(frames(root), frames(source.root), strict=True):
        assert np.array_equal(a["joint_pos"], b["joint_pos"])
    assert not [p for p in locodata.validate(root) if p.severity == "error"]


def test_a_fixed_size_list_of_non_null_elements_is_read(source, tmp_path):
    def non_null(t):
        column = t["joint_pos"].combine_chunks()
        kind = pa.list_(pa.field("element", pa.float32(), nullable=False), 12)
        return t.set_column(t.column_names.index("joint_pos"), "joint_pos",
                            pa.FixedSizeListArray.from_arrays(column.flatten(), type=kind))

    root = rewritten(source, tmp_path, non_null)
    for a, b in zip(frames(root), frames(source.root), strict=True):
        assert np.array_equal(a["joint_pos"], b["joint_pos"])


def test_lists_of_another_length_or_with_nulls_are_refused(source, tmp_path):
    def short(t):
        column = t["joint_pos"].combine_chunks()
        values = pa.array(np.asarray(column.flatten())[: 11 * len(column)])
        offsets = pa.array(np.arange(len(column) + 1) * 11, pa.int32())
        return t.set_column(t.column_names.index("joint_pos"), "joint_pos",
                            pa.ListArray.from_arrays(offsets, values))

    root = rewritten(source, tmp_path, short)
    with pytest.raises(FormatError, match="column 'joint_pos' has type list"):
        frames(root)
    errors = [p for p in locodata.validate(root) if p.severity == "error"]
    assert any("expected fixed_size_list" in p.message for p in errors)

    def holes(t):
        column = t["joint_pos"].combine_chunks()
        values = np.asarray(column.flatten()).astype(object)
        values[5] = None
        offsets = pa.array(np.arange(len(column) + 1) * 12, pa.int32())
        return t.set_column(t.column_names.index("joint_pos"), "joint_pos",
                            pa.ListArray.from_arrays(offsets, pa.array(values, pa.float32())))

    root2 = tmp_path / "holes"
    root2.mkdir()
    with pytest.raises(FormatError, match="joint_pos"):
        frames(rewritten(source, root2, holes))
