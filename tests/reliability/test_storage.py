"""Disk full and read-only targets: a clear one-line error, and no partial dataset left behind.

With root (CI containers, this machine) the tests mount small tmpfs filesystems (a full one,
a read-only one); without, disk full is injected into the writer's fsync and read-only is a
``chmod 555`` folder. What must hold either way:

- the writer raises :class:`~locodata.errors.StorageError` naming the file; what was committed
  before stays a valid dataset; no temp files remain;
- ``convert`` / ``compose`` into a full or read-only place exit 1 with one line and leave no
  target and no staging folder; ``collect`` does too, and ``--resume`` completes once there
  is room.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import locodata
from locodata.errors import StorageError
from locodata.format.features import REQUIRED_FEATURES

ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


@contextlib.contextmanager
def tmpfs(path: Path, *options: str):
    """Mount a tmpfs at ``path`` (root only); yields False when mounting is not possible."""
    path.mkdir(parents=True, exist_ok=True)
    if not ROOT:
        yield False
        return
    opts = ",".join(options)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                          capture_output=True)
    if done.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill(folder: Path, leave: int) -> Path:
    """Fill the filesystem of ``folder`` up to ``leave`` free bytes with one file."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    filler = folder / "filler.bin"
    with open(filler, "wb") as f:
        f.write(b"\0" * max(0, free - leave))
    return filler


def frames(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=(n, s.width)).astype(np.float32)
            for k, s in REQUIRED_FEATURES.items()}


def write_until_full(root: Path, limit: int = 200) -> tuple[int, StorageError]:
    """Write episodes until the storage refuses; returns (episodes committed, the error)."""
    committed = 0
    try:
        with locodata.DatasetWriter(root, robots=["go1"], compute_stats=False,
                                    compact_on_close=False) as w:
            for k in range(limit):
                w.begin_episode(robot_id="go1", terrain="flat", seed=k)
                w.add_steps(**frames(400, k))
                w.end_episode(success=True)
                committed = k + 1
    except StorageError as exc:
        return committed, exc
    raise AssertionError("the storage never filled up")


def assert_committed_only(root: Path, committed: int) -> None:
    if not (root / "locodata.json").exists():
        assert committed == 0
        return
    ds = locodata.open(root)
    assert ds.num_episodes in (committed, committed - 1)  # the last one may be the one refused
    for rec, arrays in ds.iter_episodes():
        np.testing.assert_array_equal(arrays["joint_pos"], frames(400, rec["seed"])["joint_pos"])
    assert not [p for p in locodata.validate(root) if p.severity == "error"]
    assert not list(root.rglob("*.tmp"))


def test_writer_disk_full_real(tmp_path):
    with tmpfs(tmp_path / "small", "size=1m") as mounted:
        if not mounted:
            pytest.skip("needs root to mount a small tmpfs (the injected variant runs instead)")
        root = tmp_path / "small" / "ds"
        committed, err = write_until_full(root)
        assert "No space left on device" in str(err) and str(root) in str(err)
        assert "\n" not in str(err)
        assert committed > 0
        assert_committed_only(root, committed)


def test_writer_disk_full_injected(tmp_path, monkeypatch):
    """ENOSPC from fsync on the 10th durable write (works without root)."""
    import locodata.format.files as io_module

    calls = {"n": 0}
    real_fsync = os.fsync

    def failing_fsync(fd):
        calls["n"] += 1
        if calls["n"] >= 10:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_fsync(fd)

    monkeypatch.setattr(io_module.os, "fsync", failing_fsync)
    root = tmp_path / "ds"
    committed, err = write_until_full(root)
    monkeypatch.undo()
    assert "No space left on device" in str(err)
    assert_committed_only(root, committed)


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    from locodata.dataset.synthetic import make_synthetic_dataset

    root = tmp_path_factory.mktemp("storage") / "pool"
    make_synthetic_dataset(root, robots=("go1", "b2"), terrains=("flat", "stairs:0.13"),
                           episodes_per_group=3, length=(200, 300), seed=4)
    return root


def cli_fails_cleanly(argv: list[str], target: Path, capsys, *, resumable: bool = False) -> str:
    """Exit 1 with one line; no dataset at ``target`` (a publish may leave the files it
    uploaded, without a manifest: invisible to readers and skipped when re-run)."""
    from locodata.cli import main

    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert not (target / "locodata.json").exists()
    if not resumable:
        assert not (target.exists() and any(target.iterdir())), sorted(os.listdir(target))
    left = [p.name for p in target.parent.iterdir() if p.name.startswith(f".{target.name}.")]
    assert not left, left
    return err


def commands(pool: Path, setting: Path, out: Path) -> dict[str, list[str]]:
    return {
        "convert": ["convert", str(pool), "--to", "lerobot", str(out)],
        "import": ["convert", str(pool) + "-lerobot", "--from", "lerobot", "--out", str(out)],
        "compose": ["compose", "--spec", str(setting), "--source", str(pool), "--out", str(out),
                    "--materialize"],
        "publish": ["publish", str(pool), "--to", f"file://{out}"],
    }


@pytest.fixture(scope="module")
def inputs(pool):
    from rel_scenarios import SETTING

    from locodata.converters.lerobot import to_lerobot

    lerobot = pool.parent / "pool-lerobot"
    if not lerobot.exists():
        to_lerobot(pool, lerobot)
    setting = pool.parent / "setting.yaml"
    setting.write_text(SETTING)
    return pool, setting


@pytest.mark.parametrize("command", ["convert", "import", "compose", "publish"])
def test_commands_into_a_full_disk(inputs, tmp_path, capsys, command):
    pool, setting = inputs
    with tmpfs(tmp_path / "small", "size=2m") as mounted:
        if not mounted:
            pytest.skip("needs root to mount a small tmpfs")
        filler = fill(tmp_path / "small", leave=64 * 1024)
        out = tmp_path / "small" / "out"
        argv = commands(pool, setting, out)[command]
        err = cli_fails_cleanly(argv, out, capsys, resumable=command == "publish")
        assert "No space left on device" in err, err
        if command != "publish":
            assert not out.exists()
            return
        from locodata.cli import main

        filler.unlink()  # room again: re-running the publish completes it
        assert main(argv) == 0
        assert not [p for p in locodata.validate(out) if p.severity == "error"]


@pytest.mark.parametrize("command", ["convert", "import", "compose", "publish"])
def test_commands_into_a_read_only_place(inputs, tmp_path, capsys, command):
    pool, setting = inputs
    place = tmp_path / "ro"
    with tmpfs(place, "size=1m", "ro") as mounted:
        if not mounted:
            if ROOT:
                pytest.skip("root ignores file modes and mounting failed")
            place.chmod(0o555)
        out = place / "out"
        try:
            err = cli_fails_cleanly(commands(pool, setting, out)[command], out, capsys)
        finally:
            if not mounted:
                place.chmod(0o755)
        assert not out.exists()
        assert "Read-only file system" in err or "Permission denied" in err, err


def test_writer_into_a_read_only_place(tmp_path):
    place = tmp_path / "ro"
    with tmpfs(place, "size=1m", "ro") as mounted:
        if not mounted:
            if ROOT:
                pytest.skip("root ignores file modes and mounting failed")
            place.chmod(0o555)
        try:
            with pytest.raises(StorageError, match="cannot write"):
                locodata.DatasetWriter(place / "ds", robots=["go1"])
        finally:
            if not mounted:
                place.chmod(0o755)
        assert not (place / "ds").exists()


def test_collect_into_a_full_disk_then_resume(tmp_path, capsys):
    from locodata.cli import main

    args = ["collect", "--robots", "go1", "--terrains", "flat", "--episodes", "6", "--seconds",
            "2", "--seed", "1"]
    reference = tmp_path / "reference"
    assert main([*args, "--out", str(reference)]) == 0
    capsys.readouterr()
    with tmpfs(tmp_path / "small", "size=3m") as mounted:
        if not mounted:
            pytest.skip("needs root to mount a small tmpfs")
        out = tmp_path / "small" / "pool"
        filler = fill(tmp_path / "small", leave=150 * 1024)
        code = main([*args, "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 1 and err and err[-1].startswith("error: ") and "Traceback" not in err[-1]
        assert "No space left on device" in err[-1], err
        if (out / "locodata.json").exists():  # what was committed stays valid
            assert not [p for p in locodata.validate(out) if p.severity == "error"]
            assert locodata.open(out).num_episodes < 6
        filler.unlink()
        assert main([*args, "--out", str(out), "--resume"]) == 0
        from rel_targets import dataset_digest

        assert dataset_digest(str(out)) == dataset_digest(str(reference))
        assert not [p for p in locodata.validate(out) if p.severity == "error"]
    shutil.rmtree(reference)
