"""``Term.source`` and the ``groq57_applied`` layout: previous actions read from the applied
(noisy) action in the data, fed from the policy's own outputs at deployment."""

from __future__ import annotations

import json

import numpy as np
import pytest

import locodata
from locodata.dataset.stats import layout_normalization
from locodata.dataset.synthetic import make_synthetic_dataset
from locodata.errors import SelectionError
from locodata.format.layouts import Layout, Term, get_layout


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """A synthetic dataset whose applied action differs from the clean label."""
    return make_synthetic_dataset(tmp_path_factory.mktemp("noisy") / "ds", robots=("go1", "b2"),
                                  terrains=("flat", "stairs:0.13"), length=(20, 40),
                                  privileged=True)


def test_groq57_applied_matches_groq57_but_for_the_action_history():
    plain, applied = get_layout("groq57"), get_layout("groq57_applied")
    assert applied.dim == plain.dim == 57
    for a, b in zip(plain.terms, applied.terms, strict=True):
        assert a.feature == b.feature and a.lag == b.lag  # deployment feeds the same signals
        assert b.stored == ("action_applied" if a.feature == "action" else a.feature)
    assert applied.features == ["joint_pos", "joint_vel", "action_applied", "projected_gravity",
                                "base_ang_vel", "command"]
    assert Term("action", lag=1, source="action_applied").label == "action_applied@-1"


def test_source_round_trips_and_plain_terms_stay_as_before():
    applied = get_layout("groq57_applied")
    assert Layout.from_dict(json.loads(json.dumps(applied.to_dict()))) == applied
    assert "source" not in get_layout("groq57").to_dict()["terms"][2]  # old runs read the same
    assert Layout.from_dict({"name": "x", "terms": [{"feature": "action", "lag": 1,
                                                     "relative_to_default": False}]}
                            ).terms[0].source is None


def test_loader_reads_the_applied_history_and_the_clean_label(noisy):
    ds = noisy
    loader = ds.loader(layout="groq57_applied", batch_size=2, normalize=True)
    rows = np.array([0, len(ds.lengths) - 1])
    batch = loader.episodes_batch(rows)
    st = ds.stats["global"]["action_applied"]
    mean, std = np.asarray(st["mean"]), np.asarray(st["std"])
    for b, row in enumerate(rows):
        ep = ds.episode(int(ds.episode_indices[row]))
        applied, label = ep["action_applied"], ep["action"]
        assert np.abs(applied - label).max() > 1e-3  # the two differ in this dataset
        n = len(label)
        np.testing.assert_allclose(batch.action[b, :n], label, atol=1e-6)
        np.testing.assert_allclose(batch.obs[b, 1:n, 24:36], (applied[:-1] - mean) / std,
                                   atol=1e-5)
        np.testing.assert_allclose(batch.obs[b, 2:n, 36:48], (applied[:-2] - mean) / std,
                                   atol=1e-5)
        np.testing.assert_allclose(batch.obs[b, 0, 24:48], np.tile(-mean / std, 2), atol=1e-5)


def test_layout_compute_and_stats_use_the_source(noisy):
    ds = noisy
    layout = get_layout("groq57_applied")
    norm = layout_normalization(layout, ds.stats)
    np.testing.assert_allclose(norm["action_applied@-1"][0],
                               ds.stats["global"]["action_applied"]["mean"], rtol=1e-6)
    ep = ds.episode(int(ds.episode_indices[0]))
    n = len(ep["action"])
    idx = np.arange(n)
    spec = ds.robots[ds.robot_ids[0]]
    obs = layout.compute({k: np.asarray(v) for k, v in ep.items()}, idx, idx,
                         np.zeros(n, int), [spec], ds.features)
    np.testing.assert_array_equal(obs[1:, 24:36], ep["action_applied"][:-1])
    np.testing.assert_array_equal(obs[0, 24:48], 0.0)


def test_a_dataset_without_the_source_is_refused(tmp_path):
    ds = make_synthetic_dataset(tmp_path / "clean", robots=("go1",), terrains=("flat",),
                                length=10)
    with pytest.raises(SelectionError, match="action_applied"):
        locodata.Loader(ds, layout="groq57_applied")
