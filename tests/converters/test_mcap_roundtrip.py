"""locodata → MCAP → locodata is lossless in both profiles (arrays bit-equal, metadata equal)."""

from __future__ import annotations

import mcap  # noqa: F401 - the mcap extra (in dev) must be installed
import mcap_ros2  # noqa: F401 - the mcap extra (in dev) must be installed
import numpy as np
import pytest

import locodata
from locodata.converters.mcap import from_mcap, to_mcap
from locodata.dataset.commit import write_manifest
from locodata.dataset.synthetic import make_synthetic_dataset, synthetic_episode
from locodata.format.files import MANIFEST_NAME
from locodata.format.manifest import load_manifest
from locodata.format.models import FeatureSpec
from locodata.format.terrain import TerrainSpec

PROFILES = ["json", "ros2"]
_META_FIELDS = ("name", "description", "license", "created", "fps", "features", "robots",
                "provenance", "roles", "setting", "extra", "counts", "format_version")


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint8)


def assert_same_dataset(a: locodata.Dataset, b: locodata.Dataset, renumbered: bool = False):
    """Every array bit-equal with the same dtype, every record and manifest field equal."""
    ma, mb = a.manifest.model_dump(mode="json"), b.manifest.model_dump(mode="json")
    for key in _META_FIELDS:
        if key == "counts" and renumbered:
            continue
        assert ma[key] == mb[key], key
    assert list(a.features) == list(b.features)
    rows_a = a.episode_rows()
    rows_b = b.episode_rows()
    assert len(rows_a) == len(rows_b)
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for key in ra:
            if key in ("shard", "row_offset") or (renumbered and key == "episode_index"):
                continue
            assert ra[key] == rb[key], key
        ea, eb = a.episode(ra["episode_index"]), b.episode(rb["episode_index"])
        assert ea.keys() == eb.keys()
        for key in ea:
            if renumbered and key == "episode_index":
                continue
            assert ea[key].dtype == eb[key].dtype, key
            assert ea[key].shape == eb[key].shape, key
            assert np.array_equal(_bits(ea[key]), _bits(eb[key])), key


@pytest.fixture(scope="module")
def privileged_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("mcap-priv") / "src"
    return make_synthetic_dataset(root, robots=["go1", "b2"], terrains=["flat", "stairs:0.17"],
                                  episodes_per_group=1, length=(30, 60), privileged=True,
                                  success_rate=0.5, seed=3)


@pytest.fixture(scope="module")
def custom_ds(tmp_path_factory):
    """Odd dtypes and values: float64/int64/bool custom features, extreme float32 numbers."""
    root = tmp_path_factory.mktemp("mcap-custom") / "src"
    feats = {
        "joint_torque": locodata.format.features.OPTIONAL_FEATURES["joint_torque"],
        "base_pos": locodata.format.features.OPTIONAL_FEATURES["base_pos"],
        "gait_phase": FeatureSpec(dtype="float64", shape=[], kind="info", unit="rad"),
        "step_count": FeatureSpec(dtype="int64", shape=[], kind="info"),
        "feet_down": FeatureSpec(dtype="bool", shape=[4], kind="privileged",
                                 names=["FL", "FR", "RL", "RR"]),
    }
    rng = np.random.default_rng(7)
    spec = locodata.robots.get("aliengo")
    f32 = np.finfo(np.float32)
    specials = np.array([f32.max, -f32.max, f32.tiny, f32.smallest_subnormal, -0.0, 0.1,
                         1 / 3, 1e-7, -2.5e-12, 123456.789, np.pi, -np.e], np.float32)
    with locodata.DatasetWriter(root, robots=[spec], features=feats, name="odd",
                                description="odd values", extra={"note": "ünïcode ✓"}) as w:
        for e in range(3):
            length = 25 + e
            arr = synthetic_episode(spec, TerrainSpec.parse("slope:10"), length, rng)
            arr["joint_pos"][0] = specials
            arr["joint_vel"][1] = rng.standard_normal(12).astype(np.float32) * 1e30
            arr["joint_torque"] = rng.standard_normal((length, 12)).astype(np.float32)
            arr["base_pos"] = rng.standard_normal((length, 3)).astype(np.float32)
            arr["gait_phase"] = rng.standard_normal(length) * np.pi
            arr["step_count"] = (np.arange(length) * 2**58 + 3).astype(np.int64)  # > 2**53
            arr["feet_down"] = rng.random((length, 4)) < 0.5
            w.begin_episode(robot_id=spec.id, terrain="slope:10", skill="climb", expert="x",
                            command=(0.3, -0.1, 0.2), seed=None if e == 0 else e,
                            perturbation={"push": [1.0, 2.0]}, extra={"e": e})
            w.add_steps(**arr)
            w.end_episode(success=e != 1, termination="fall" if e == 1 else "time_limit")
    manifest = load_manifest(root / MANIFEST_NAME)
    write_manifest(root, manifest.model_copy(update={"roles": {"aliengo": "FO"},
                                                     "setting": "2"}))
    return locodata.open(root)


@pytest.mark.parametrize("profile", PROFILES)
def test_roundtrip_privileged(privileged_ds, tmp_path, profile):
    files = to_mcap(privileged_ds.uri, tmp_path / "mcap", profile=profile)
    assert [f.name for f in files] == [
        f"episode_{i:06d}.mcap" for i in sorted(privileged_ds.episode_indices)
    ]
    assert all(f.is_file() for f in files)
    back = from_mcap(tmp_path / "mcap", tmp_path / "back")
    assert_same_dataset(privileged_ds, back)
    assert locodata.validate(back.uri, deep=True) == []


@pytest.mark.parametrize("profile", PROFILES)
def test_roundtrip_custom_dtypes_roles_and_extreme_floats(custom_ds, tmp_path, profile):
    to_mcap(custom_ds, tmp_path / "mcap", profile=profile)
    back = from_mcap(tmp_path / "mcap", tmp_path / "back")
    assert_same_dataset(custom_ds, back)
    assert back.manifest.roles == {"aliengo": "FO"} and back.manifest.setting == "2"
    assert back.episode(0)["joint_pos"][0].view(np.uint32)[4] == np.float32(-0.0).view(np.uint32)


def test_selection_exports_only_selected_and_single_file_imports(privileged_ds, tmp_path):
    sel = privileged_ds.select(robot="b2")
    files = to_mcap(sel, tmp_path / "mcap", profile="ros2")
    assert [f.name for f in files] == [f"episode_{i:06d}.mcap" for i in sel.episode_indices]
    back = from_mcap(tmp_path / "mcap", tmp_path / "back")
    assert_same_dataset(sel, back, renumbered=True)
    one = from_mcap(files[-1], tmp_path / "one")
    assert one.num_episodes == 1
    src_ep = privileged_ds.episode(int(sel.episode_indices[-1]))
    assert np.array_equal(one.episode(0)["action_applied"], src_ep["action_applied"])
