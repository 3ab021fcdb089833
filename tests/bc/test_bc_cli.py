"""``locodata train`` and ``locodata export``: thin, resumable, one-line errors."""

from __future__ import annotations

import json

from locodata.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_train_resume_and_export(syn_ds, tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--data", str(syn_ds.uri), "--out", str(out), "--batch", "4", "--warmup", "1",
              "--threads", "1", "--log-every", "1", "--save-every", "1"]
    code, stdout, err = run(capsys, "train", *common, "--steps", "2", "--val-fraction", "0.2",
                            "--lr-schedule", "cosine")
    assert code == 0, err
    assert "held-out action MSE" in stdout and "σ per joint" in stdout
    assert "frames/s" in err and "σ FL_abduction=" in err  # progress and per-joint σ lines
    code, stdout, err = run(capsys, "train", "--data", str(syn_ds.uri), "--out", str(out),
                            "--steps", "3", "--resume", "--json")
    assert code == 0, err
    rep = json.loads(stdout)
    assert rep["epochs"] == 3 and rep["resumed_from"] == 2
    assert rep["val_action_mse"] is not None  # the stored val split was kept on resume
    stored = json.loads((out / "config.json").read_text())["train"]
    assert stored["lr_schedule"] == "cosine"  # kept on resume without the flag
    code, stdout, err = run(capsys, "export", str(out), "--onnx", "--native")
    assert code == 0, err
    assert (out / "policy.onnx").exists() and (out / "policy_native.npz").exists()
    assert stdout.count("checked against torch") == 2


def test_errors_are_one_line(syn_ds, tmp_path, capsys, trained_run):
    cases = [
        (["train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")],
         "no locodata manifest"),
        (["train", "--data", str(syn_ds.uri), "--out", str(tmp_path / "r"), "--robot", "x1"],
         "no episodes match"),
        (["train", "--data", str(syn_ds.uri), "--out", str(trained_run)],
         "already holds a training run"),
        (["train", "--data", str(syn_ds.uri), "--out", str(tmp_path / "r"), "--layout", "nope"],
         "unknown layout"),
        (["train", "--data", str(syn_ds.uri), "--out", str(tmp_path / "r"),
          "--lr-schedule", "linear"], "lr_schedule must be one of constant, cosine"),
        (["export", str(tmp_path), "--onnx"], "not a locodata training run"),
        (["export", str(trained_run)], "--onnx, --native"),
        (["export", str(trained_run), "--onnx", "--native", "-o", str(tmp_path / "x")],
         "one format at a time"),
    ]
    for argv, message in cases:
        code, _, err = run(capsys, *argv)
        lines = [x for x in err.splitlines() if x.startswith("error:")]
        assert code == 1 and len(lines) == 1 and message in lines[0], (argv, err)
        assert "Traceback" not in err
