"""The pipeline pieces of demo / reproduce that do not need long simulations."""

from __future__ import annotations

import pytest

from locodata.errors import SelectionError
from locodata.eval.results import CellResult, EvalResults
from locodata.paper.pipeline import (
    SCALES,
    Reporter,
    compose_setting,
    needed_cells,
    parse_settings,
    scale_named,
)
from locodata.paper.report import comparison_markdown, setting_table


def test_parse_settings():
    assert parse_settings("1-5") == ["1", "2", "3", "4", "5"]
    assert parse_settings("3,1,3") == ["3", "1"]
    with pytest.raises(SelectionError, match="unknown setting '7'"):
        parse_settings("7")
    with pytest.raises(SelectionError, match="bad settings"):
        parse_settings("5-1")


def test_needed_cells_cover_every_setting():
    cells = needed_cells(["1", "2", "3", "4", "5"])
    assert cells == {"flat": ["aliengo", "b2", "go1", "stoch3"],
                     "stair": ["aliengo", "b2", "go1", "stoch3"]}
    assert needed_cells(["4"]) == {"flat": ["stoch3"], "stair": ["go1"]}


def test_scales():
    assert scale_named("small", train_steps=5).train_steps == 5
    assert SCALES["paper"].train_batch == 400
    with pytest.raises(SelectionError, match="unknown scale 'huge'"):
        scale_named("huge")


def _results(marks: dict[tuple[str, str], bool], roles: dict[str, str]) -> EvalResults:
    cells = []
    for (robot, terrain), ok in marks.items():
        c = CellResult(robot=robot, terrain=terrain, role=roles[robot], label=roles[robot],
                       command=[1.0, 0.0, 0.0], command_source="--command-vx", seconds=10.0)
        c.episodes, c.successes = 1, int(ok)
        cells.append(c)
    return EvalResults(config={}, cells=cells, episodes=[])


def test_setting_table_compares_with_the_paper():
    # setting 4 in the paper: go1 (SO) climbs 13 and 17 cm, not 21
    res = _results({("go1", "stairs:0.13"): True, ("go1", "stairs:0.17"): False,
                    ("go1", "stairs:0.21"): False, ("go1", "flat"): True},
                   {"go1": "SO"})
    rows, agree, compared = setting_table("4", res)
    assert rows[0] == "| Robot | Mode (ours) | Mode (paper) | 13 cm | 17 cm | 21 cm | flat |"
    assert rows[2].startswith("| go1 | SO | SO | ✓ / ✓ | ✗ / ✓ | ✗ / ✗ | ✓")
    assert (agree, compared) == (2, 3)


def test_setting_table_keeps_stair_heights_the_paper_did_not_test():
    res = _results({("go1", "stairs:0.13"): True, ("go1", "stairs:0.15"): False,
                    ("go1", "flat"): True}, {"go1": "SO"})
    rows, agree, compared = setting_table("4", res)
    assert rows[0] == "| Robot | Mode (ours) | Mode (paper) | 13 cm | stairs:0.15 | flat |"
    assert rows[2].startswith("| go1 | SO | SO | ✓ / ✓ | ✗ | ✓")
    assert (agree, compared) == (1, 1)


def test_report_prints_a_command_range():
    from locodata.paper.pipeline import SettingOutcome, StageTimes

    res = _results({("go1", "flat"): True}, {"go1": "FS"})
    outcome = SettingOutcome(setting="4", results=res, times=StageTimes(train=61.0))
    text = comparison_markdown([outcome], StageTimes(collect=5.0), SCALES["demo"],
                               {"cpu": "x", "cores": 2})
    assert "(trot, command 0.8:1.2 m/s, DART noise σ=0.2)" in text
    assert "| 4 | 0 |" in text
    ranged = scale_named("small", stair_command_vx="0.05:0.15")
    assert "recorded command 0.05:0.15 m/s" in comparison_markdown([outcome], StageTimes(),
                                                                  ranged, {})
    # the stair pools collect at each stair expert's own default noise (crawl 0.02, trot 0.05)
    assert all(scale.stair_noise is None for scale in SCALES.values())
    assert "DART noise σ per expert (its default))" in text
    fixed = scale_named("small", stair_noise=0.05)
    assert "DART noise σ=0.05)." in comparison_markdown([outcome], StageTimes(), fixed, {})
    constant = scale_named("small", flat_command_vx=0.9, command_from_data=False)
    text = comparison_markdown([outcome], StageTimes(), constant, {})
    assert "(trot, command 0.9 m/s," in text and ", forward command 1 m/s." in text


def test_compose_falls_back_to_the_heights_with_data(tmp_path):
    from locodata.dataset.synthetic import make_synthetic_dataset

    flat = make_synthetic_dataset(tmp_path / "flat", robots=["stoch3"], terrains=["flat"],
                                  episodes_per_group=2, length=(20, 30))
    stairs = make_synthetic_dataset(tmp_path / "stairs", robots=["go1"],
                                    terrains=["stairs:0.13"], episodes_per_group=2,
                                    length=(20, 30))
    scale = scale_named("demo", stair_heights=(0.13, 0.17))
    out, note = compose_setting("4", [flat.root, stairs.root], tmp_path, scale, seed=0,
                                reporter=Reporter())
    assert note == ("stairs at 0.13 m only (the stair expert produced no successful episode at"
                    " 0.17 m for go1)")
    import locodata

    ds = locodata.open(str(out))
    assert ds.manifest.roles["go1"] == "SO" and ds.num_episodes == 4


def test_a_pool_from_other_settings_is_refused_with_the_way_out(tmp_path):
    from locodata.paper.pipeline import ExperimentError, collect_pools

    scale = scale_named("demo", flat_episodes=1, flat_seconds=0.2)
    cells = {"flat": ["go1"], "stair": []}
    collect_pools(tmp_path, cells, scale, workers=0, seed=0, reporter=Reporter())
    with pytest.raises(ExperimentError, match=r"pool-flat: holds a pool collected with other"
                                              r" settings \(seed\).*--fresh"):
        collect_pools(tmp_path, cells, scale, workers=0, seed=1, reporter=Reporter())


def test_speed_error_does_not_let_opposite_errors_cancel():
    from locodata.eval.results import EpisodeRecord

    def episode(vx):
        return EpisodeRecord(robot="go1", terrain="flat", episode=0, seed=0,
                             command=[1.0, 0.0, 0.0], seconds=10.0, success=True,
                             termination="time_limit", steps=500, duration=10.0,
                             mean_velocity=[vx, 0.0, 0.0])

    cell = CellResult(robot="go1", terrain="flat", role="FS", label="SO",
                      command=[1.0, 0.0, 0.0], command_source="--command-vx", seconds=10.0)
    cell.add([episode(0.8), episode(1.2)])
    assert cell.mean_vx == pytest.approx(1.0) and cell.speed_error == pytest.approx(0.2)
