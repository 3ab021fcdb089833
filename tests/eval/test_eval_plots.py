"""Plots: every PNG is written, from fresh results and from a saved folder."""

from __future__ import annotations

import matplotlib  # noqa: F401 - the plots extra (in dev) must be installed
import pytest

from locodata.eval.evaluate import evaluate
from locodata.eval.plots import plot_gait, plot_table, terrain_slug, write_plots
from locodata.eval.results import EvalResults

PNG = b"\x89PNG\r\n\x1a\n"


def _is_png(path) -> bool:
    return path.read_bytes()[:8] == PNG and path.stat().st_size > 2000


def test_all_plots_of_a_policy_evaluation(tiny_run, setting4, tmp_path):
    res = evaluate(tiny_run, robots="go1,b1", terrains="flat,stairs:0.13", episodes=2,
                   seconds=0.5, setting_from=setting4.root, attention="all")
    res.save(tmp_path / "out")
    paths = write_plots(EvalResults.load(tmp_path / "out"), tmp_path / "out" / "plots")
    expected = {"table", "heatmap", "gait:flat", "gait:stairs:0.13", "trajectory:stairs:0.13",
                "attention_obs:flat", "attention_gru:flat", "attention_obs:stairs:0.13",
                "attention_gru:stairs:0.13"}
    assert set(paths) == expected
    assert all(_is_png(p) for p in paths.values())
    assert paths["trajectory:stairs:0.13"].name == "trajectory_stairs-0.13.png"


def test_expert_results_have_no_attention_plots(tmp_path):
    res = evaluate("expert", robots="go1", terrains="flat", episodes=1, expert="trot",
                   seconds=1.0)
    paths = write_plots(res, tmp_path)
    assert set(paths) == {"table", "heatmap", "gait:flat"}
    assert _is_png(plot_table(res, tmp_path / "t.png", title="experts"))
    with pytest.raises(ValueError, match="no traces"):
        plot_gait(res, "stairs:0.13", tmp_path / "g.png")


def test_terrain_slug():
    assert terrain_slug("rough-slope:40") == "rough-slope-40"
    assert terrain_slug("stairs:0.17:tread=0.28") == "stairs-0.17-tread0.28"
