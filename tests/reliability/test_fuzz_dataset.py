"""Fuzzing the dataset reader and validator: manifest, episodes table, shards, stats.

Each case mutates one file of a small valid dataset (truncation, bit flips, random bytes, huge
and negative sizes, wrong types, missing keys, NaN/inf, duplicated or reordered rows, paths
escaping the dataset, deeply nested JSON), optionally re-signing it in the manifest so the
checks behind the checksum run too. The oracle is :func:`rel_fuzz.run_dataset_case`.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from rel_fuzz import Case, CaseFailure, case_strategy, run_dataset_case
from rel_settings import COUNTS, fuzz_settings, record


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz-dataset")


def test_template_reads_clean(sandbox, dataset_template, work):
    """The unmutated template reads back and validates clean (the oracle's baseline)."""
    out = sandbox.run("rel_targets:read_dataset", str(dataset_template.root))
    assert out.status == "ok", out.describe()
    assert out.value["digest"] == dataset_template.digest and out.value["structure_ok"]
    val = sandbox.run("rel_targets:validate_dataset", str(dataset_template.root), True)
    assert val.status == "ok" and not [p for p in val.value if p[0] == "error"], val.value
    assert len(dataset_template.files) >= 6  # manifest, episodes, stats and >= 3 shards


def test_fuzz_dataset_files(sandbox, dataset_template, work):
    @fuzz_settings("dataset")
    @given(case=case_strategy(dataset_template.files, rehash=True))
    def run(case: Case) -> None:
        record("dataset", run_dataset_case(sandbox, dataset_template, work, case))

    run()
    assert COUNTS["dataset"].get("error", 0) > 0  # the mutations reach the error paths


def test_oracle_catches_a_silent_corruption(sandbox, dataset_template, work, monkeypatch):
    """The oracle itself can fail: a reader that hides a LocoDataError is reported."""
    import rel_fuzz

    from locodata.format.tables import SHARD_EPISODES_KEY  # noqa: F401  (same imports as the worker)

    case = Case("locodata.json", "truncate", 1)
    fake = rel_fuzz.Outcome("crash", error_type="KeyError", message="'x'")
    monkeypatch.setattr(sandbox, "run", lambda *a, **k: fake)
    with pytest.raises(CaseFailure, match="crash: KeyError"):
        run_dataset_case(sandbox, dataset_template, work, case)
