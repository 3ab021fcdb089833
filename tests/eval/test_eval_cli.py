"""``locodata eval`` end to end on a short expert cell: JSON summary and the files."""

from __future__ import annotations

import json

from locodata.cli import main


def test_eval_cli_json_and_files(tmp_path, capsys):
    import matplotlib  # noqa: F401 - the plots extra (in dev) must be installed
    out = tmp_path / "eval"
    code = main(["eval", "--policy", "expert", "--expert", "trot", "--robots", "go1",
                 "--terrains", "flat,stairs:0.13", "--seconds", "1.0", "--episodes", "1",
                 "--out", str(out), "--json"])
    assert code == 0
    d = json.loads(capsys.readouterr().out)  # stdout is the JSON object and nothing else
    assert [c["terrain"] for c in d["cells"]] == ["flat", "stairs:0.13"]
    assert d["config"]["expert"] == "trot" and d["config"]["seconds"] == 1.0
    for name in ("results.md", "results.csv", "episodes.csv", "results.json", "traces.npz"):
        assert (out / name).exists(), name
    plots = {p.name for p in (out / "plots").glob("*.png")}
    assert {"table.png", "success_heatmap.png", "gait_flat.png",
            "trajectory_stairs-0.13.png"} <= plots
    assert set(d["files"]["plots"]) >= {"table", "heatmap"}


def test_eval_cli_json_stays_pure_when_a_warning_is_printed(tmp_path, capsys, monkeypatch):
    from locodata.eval import frames as eval_frames

    # a machine without EGL/OSMesa: the filmstrips are skipped with a warning
    monkeypatch.setattr(eval_frames, "render_filmstrips", lambda *a, **k: ([], "no GL context"))
    code = main(["eval", "--policy", "expert", "--expert", "trot", "--robots", "go1",
                 "--terrains", "flat", "--seconds", "0.2", "--out", str(tmp_path / "e"),
                 "--frames", "--no-plots", "--json"])
    captured = capsys.readouterr()
    assert code == 0 and json.loads(captured.out)["files"]["frames_skipped"] == "no GL context"
    assert "frames skipped" in captured.err


def test_eval_cli_table_output(tmp_path, capsys):
    code = main(["eval", "--policy", "expert", "--expert", "trot", "--robots", "a1",
                 "--terrains", "flat", "--seconds", "1.0", "--out", str(tmp_path / "e"),
                 "--no-plots"])
    out = capsys.readouterr().out
    assert code == 0
    assert "Built-in experts" in out and "a1" in out and "results in" in out
    assert not (tmp_path / "e" / "plots").exists()
