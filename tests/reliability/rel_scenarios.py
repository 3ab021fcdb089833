"""The commands the kill tests interrupt: collect, compose --materialize, convert, publish.

Each scenario's ``setup(work)`` copies read-only sources into ``work`` and returns the command,
its resume command, the target and the datasets that must never change.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from rel_kill import Scenario
from rel_targets import dataset_digest

SETTING = """name: rel
flat: [go1, b2]
stair: [go1]
stair_heights: [0.13]
episodes_per_group: 2
"""
COLLECT_ARGS = ["--robots", "go1", "--terrains", "flat", "--episodes", "3", "--seconds", "0.4",
                "--seed", "5"]


def build_sources(root: Path) -> dict[str, Path]:
    """The read-only inputs of every scenario (built once)."""
    from locodata.converters.lerobot import to_lerobot
    from locodata.dataset.synthetic import make_synthetic_dataset

    root.mkdir(parents=True, exist_ok=True)
    pool = root / "pool"
    make_synthetic_dataset(pool, robots=("go1", "b2"), terrains=("flat", "stairs:0.13"),
                           episodes_per_group=3, length=(20, 40), seed=2, commit_every=4)
    old = root / "pool-v1"
    make_synthetic_dataset(old, robots=("go1", "b2"), terrains=("flat",), episodes_per_group=2,
                           length=(20, 40), seed=9, commit_every=4)
    lerobot = root / "pool-lerobot"
    to_lerobot(pool, lerobot)
    setting = root / "setting.yaml"
    setting.write_text(SETTING)
    return {"pool": pool, "pool_v1": old, "lerobot": lerobot, "setting": setting}


def _copy(src: Path, work: Path) -> Path:
    dst = work / src.name
    (shutil.copytree if src.is_dir() else shutil.copyfile)(src, dst)
    return dst


def scenarios(sources: dict[str, Path]) -> dict[str, Scenario]:
    """Every scenario by name."""
    old = dataset_digest(str(sources["pool_v1"]))

    def collect(work: Path) -> dict:
        out = work / "collected"
        argv = ["collect", *COLLECT_ARGS, "--out", str(out)]
        return {"argv": argv, "resume": [*argv, "--resume"], "target": out, "protected": []}

    def compose(work: Path) -> dict:
        pool, setting = _copy(sources["pool"], work), _copy(sources["setting"], work)
        out = work / "composed"
        argv = ["compose", "--spec", str(setting), "--source", str(pool), "--out", str(out),
                "--materialize"]
        return {"argv": argv, "resume": argv, "target": out, "protected": [pool]}

    def compose_overwrite(work: Path) -> dict:
        """compose --overwrite over an existing dataset (which must survive until replaced)."""
        spec = compose(work)
        shutil.copytree(sources["pool_v1"], spec["target"])
        spec["argv"] = spec["resume"] = [*spec["argv"], "--overwrite"]
        return spec

    def to_lerobot(work: Path) -> dict:
        pool = _copy(sources["pool"], work)
        out = work / "exported"
        argv = ["convert", str(pool), "--to", "lerobot", str(out)]
        return {"argv": argv, "resume": argv, "target": out, "protected": [pool]}

    def from_lerobot(work: Path) -> dict:
        src = _copy(sources["lerobot"], work)
        out = work / "imported"
        argv = ["convert", str(src), "--from", "lerobot", "--out", str(out)]
        return {"argv": argv, "resume": argv, "target": out, "protected": [src]}

    def publish(work: Path) -> dict:
        pool = _copy(sources["pool"], work)
        out = work / "published"
        argv = ["publish", str(pool), "--to", f"file://{out}"]
        return {"argv": argv, "resume": argv, "target": out, "protected": [pool]}

    def publish_update(work: Path) -> dict:
        """Publishing a new version over an older published one."""
        spec = publish(work)
        shutil.copytree(sources["pool_v1"], spec["target"])
        return spec

    return {
        "collect": Scenario("collect", collect, kind="resumable"),
        "compose": Scenario("compose", compose, kind="staged"),
        "compose_overwrite": Scenario("compose_overwrite", compose_overwrite, kind="replace",
                                      reference={"old": old}),
        "convert_to_lerobot": Scenario("convert_to_lerobot", to_lerobot, kind="export"),
        "convert_from_lerobot": Scenario("convert_from_lerobot", from_lerobot, kind="staged"),
        "publish": Scenario("publish", publish, kind="published"),
        "publish_update": Scenario("publish_update", publish_update, kind="published-update",
                                   reference={"old": old}),
    }
