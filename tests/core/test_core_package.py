"""Package hygiene: the core imports no heavy optional dependency; schemas match the models."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import locodata
from locodata.format import schemas

HEAVY = ("torch", "mujoco", "lerobot", "mcap", "datasets", "gymnasium", "onnxruntime")


def test_core_import_stays_light():
    code = ("import sys, locodata, locodata.cli\n"
            "import locodata.dataset.synthetic, locodata.dataset.validate,"
            " locodata.dataset.stats, locodata.format.schemas\n"
            "ds = locodata.dataset.synthetic.make_synthetic_dataset(sys.argv[1], robots=['go1'],"
            " terrains=['flat'], episodes_per_group=2, length=5)\n"
            "ds.loader(batch_size=2, normalize=True).sample(); locodata.validate(sys.argv[1])\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))\n")
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-c", code, f"{tmp}/ds"], capture_output=True,
                              text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_schemas_have_not_drifted():
    problems = schemas.check_schemas()
    assert problems == [], "run `python -m locodata.format.schemas`: " + "; ".join(problems)
    proc = subprocess.run([sys.executable, "-m", "locodata.format.schemas", "--check"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_schema_check_detects_drift(tmp_path):
    schemas.write_schemas(tmp_path)
    assert schemas.check_schemas(tmp_path) == []
    path = tmp_path / "robot.schema.json"
    obj = json.loads(path.read_text())
    obj["properties"].pop("mass")
    path.write_text(json.dumps(obj))
    (tmp_path / "feature.schema.json").unlink()
    problems = schemas.check_schemas(tmp_path)
    assert len(problems) == 2
    assert schemas.main(["--check", "--dir", str(tmp_path)]) == 1


def test_real_manifest_validates_against_the_json_schema(pool):
    import jsonschema
    manifest = json.loads((pool / "locodata.json").read_text())
    jsonschema.validate(manifest, schemas.schemas()["manifest"])
    jsonschema.validate(manifest["robots"]["go1"], schemas.schemas()["robot"])
    jsonschema.validate(manifest["features"]["joint_pos"], schemas.schemas()["feature"])
    manifest["robots"]["go1"]["mass"] = -1
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(manifest, schemas.schemas()["manifest"])


def test_public_api():
    for name in ("open", "DatasetWriter", "Loader", "Batch", "validate", "Layout", "Term",
                 "get_layout", "register_layout", "FORMAT_VERSION", "robots"):
        assert hasattr(locodata, name), name
    assert locodata.FORMAT_VERSION == "1.1"


def test_require_names_the_extra_or_the_import_failure(tmp_path, monkeypatch):
    from locodata.errors import BrokenDependencyError, MissingExtraError, require

    with pytest.raises(MissingExtraError, match=r"pip install 'locodata\[sim\]'"):
        require("locodata_no_such_module", "sim")
    (tmp_path / "locodata_broken_module.py").write_text("raise AttributeError('no GL')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(BrokenDependencyError, match=r"'locodata_broken_module' is installed but"
                                                    r" failed to import \(AttributeError: no GL\)"):
        require("locodata_broken_module", "sim")


def test_the_check_reads_content_not_formatting_and_the_schema_requires_the_version(tmp_path,
                                                                                   pool):
    import jsonschema

    schemas.write_schemas(tmp_path)
    path = tmp_path / "robot.schema.json"
    path.write_text(json.dumps(json.loads(path.read_text())))  # same content, other layout
    assert schemas.check_schemas(tmp_path) == []
    manifest = json.loads((pool / "locodata.json").read_text())
    for field, bad in (("format_version", "1"), ("format_version", None)):
        broken = dict(manifest)
        if bad is None:
            broken.pop(field)
        else:
            broken[field] = bad
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(broken, schemas.schemas()["manifest"])
