"""The demo / reproduce commands' fast paths: progress lines without a terminal, guards."""

from __future__ import annotations

from types import SimpleNamespace

from rich.console import Console

from locodata.cli import main
from locodata.cli.demo import RichReporter


def test_plain_progress_lines_without_a_terminal(tmp_path):
    path = tmp_path / "log.txt"
    with open(path, "w") as f:
        rep = RichReporter(Console(file=f, force_terminal=False, width=100))
        rep.stage("train setting 3", "40 epochs", total=40)
        for epoch in range(1, 41):
            rep.train_progress({"epoch": epoch, "loss": -1.0, "frames_per_s": 1000.0,
                                "warmup": epoch < 5})
        rep.stage("eval setting 3", total=2)
        job = SimpleNamespace(robot_id="go1", records=[])
        rep.eval_progress(1, 2, job)
        rep.eval_progress(2, 2, job)
        rep.close()
    text = path.read_text()
    lines = [line for line in text.splitlines() if line.strip().startswith("train ")]
    assert 5 <= len(lines) <= 12 and "train 40/40" in lines[-1]
    assert "eval 2/2 go1 done" in text and "train setting 3" in text


def test_demo_fresh_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "precious.txt").write_text("keep me")
    code = main(["demo", "--out", str(tmp_path), "--fresh"])
    assert code == 1 and "not a locodata demo folder" in capsys.readouterr().err
    assert (tmp_path / "precious.txt").exists()


def test_reproduce_rejects_bad_settings_and_scales(capsys):
    assert main(["reproduce", "--settings", "9"]) == 1
    assert "unknown setting '9'" in capsys.readouterr().err
    assert main(["reproduce", "--scale", "huge"]) == 1
    assert "unknown scale 'huge'" in capsys.readouterr().err
