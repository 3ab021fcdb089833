"""Custom setting specs (YAML, JSON) and the ``locodata compose`` command."""

from __future__ import annotations

import json

import pytest

import locodata
from locodata.cli import main
from locodata.compose.settings import load_setting_file, resolve_setting
from locodata.errors import SelectionError

YAML_SPEC = """\
description: flat from Go1 and B2; stairs from Stoch3
flat: [go1, b2]
stair: [stoch3]
stair_heights: [0.13]
episodes_per_group: 2
"""


def test_yaml_and_json_specs_compose_the_same_dataset(pool, tmp_path):
    yaml_file = tmp_path / "mix.yaml"
    yaml_file.write_text(YAML_SPEC)
    json_file = tmp_path / "mix.json"
    json_file.write_text(json.dumps({"name": "mix", "flat": ["go1", "b2"], "stair": ["stoch3"],
                                     "stair_heights": [0.13], "episodes_per_group": 2,
                                     "description": "flat from Go1 and B2; stairs from Stoch3"}))
    from_yaml = locodata.compose(yaml_file, pool.uri, tmp_path / "y", seed=2)
    from_json = locodata.compose(str(json_file), pool.uri, tmp_path / "j", seed=2)
    assert from_yaml.manifest.setting == from_json.manifest.setting == "mix"  # the stem
    assert from_yaml.manifest.roles["go1"] == "FO" and from_yaml.manifest.roles["stoch3"] == "SO"
    assert from_yaml.manifest.roles["aliengo"] == "ZS"
    assert (tmp_path / "y" / "locodata.json").read_bytes() == \
        (tmp_path / "j" / "locodata.json").read_bytes()
    assert len(from_yaml) == 6
    assert set(from_yaml.select(skill="stair").episodes["terrain"].to_pylist()) == {"stairs:0.13"}


def test_spec_without_stair_heights_takes_any_height(pool, tmp_path):
    ds = locodata.compose({"name": "any", "stair": ["b2"]}, pool.uri, tmp_path / "a")
    assert len(ds) == 6  # both heights, 3 each
    assert ds.manifest.roles["b2"] == "SO"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("flat: [go1]\ncolour: red\n", "setting field 'colour'"),
        ("flat: [go1, go1]\n", "listed twice"),
        ("stair: [go1]\nstair_heights: [0.9]\n", "stair heights"),
        ("name: '3'\nflat: [go1]\n", "reserved for the paper's setting 3"),
        ("description: nothing\n", "names no flat or stair robots"),
        ("- go1\n", "must be a mapping"),
        ("flat: [go1\n", "not valid YAML"),
    ],
)
def test_bad_spec_files(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(SelectionError, match=message) as err:
        load_setting_file(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_resolve_setting_forms():
    assert resolve_setting(2).flat == ["go1", "stoch3"]
    assert resolve_setting("5").stair == ["aliengo", "b2", "stoch3"]
    assert resolve_setting({"name": "x", "flat": ["A1"]}).flat == ["a1"]
    with pytest.raises(SelectionError, match="unknown setting"):
        resolve_setting("seven")


def test_cli_compose_exit_codes_and_output(pool, tmp_path, capsys):
    out = tmp_path / "s3"
    assert main(["compose", "--setting", "3", "--source", pool.uri, "--out", str(out),
                 "--seed", "1", "--episodes-per-group", "2"]) == 0
    printed = capsys.readouterr().out
    assert "setting 3 (view)" in printed and "6 episodes" in printed and "2 per robot" in printed

    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["roles"]["go1"] == "FO" and info["roles"]["b1"] == "ZS" and info["setting"] == "3"
    assert main(["validate", str(out)]) == 0
    capsys.readouterr()

    assert main(["compose", "--setting", "3", "--source", pool.uri, "--out", str(out)]) == 1
    assert "exists already" in capsys.readouterr().err

    assert main(["compose", "--source", pool.uri, "--out", str(tmp_path / "x")]) == 1
    assert "exactly one of --setting" in capsys.readouterr().err

    assert main(["compose", "--setting", "1", "--source", pool.uri, "--out", str(tmp_path / "x"),
                 "--episodes-per-group", "9"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: setting 1: missing data")
    assert not (tmp_path / "x").exists()

    assert main(["compose", "--setting", "1", "--out", str(tmp_path / "x")]) == 2  # usage


def test_cli_spec_materialize_two_sources_json(pool, tmp_path, capsys):
    from locodata.dataset.synthetic import make_synthetic_dataset

    extra = make_synthetic_dataset(tmp_path / "extra", robots=["b1"], terrains=["stairs:0.13"],
                                   episodes_per_group=2, length=20, seed=9)
    spec = tmp_path / "with-b1.yaml"
    spec.write_text("flat: [go1]\nstair: [b1]\n")
    out = tmp_path / "copy"
    assert main(["compose", "--spec", str(spec), "--source", pool.uri, "--source", extra.uri,
                 "--out", str(out), "--materialize", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["view"] is False and info["episodes"] == 4 and info["episodes_per_group"] == 2
    assert info["setting"] == "with-b1" and info["roles"]["b1"] == "SO"
    ds = locodata.open(out)
    assert [s.uri for s in ds.manifest.provenance.sources] == [pool.root, extra.root]
    assert locodata.validate(out, deep=True) == []
