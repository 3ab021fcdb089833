"""The house keeps its shape: no import circle, arrows only downward between wings, the core free
of the wings around it, one address per name, and ruff (with the in-function import rule)
clean."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from import_graph import REPO, Module, bad_arrows, build, circles, reexports


@pytest.fixture(scope="module")
def modules():
    return build()


def test_no_import_circle(modules):
    assert circles(modules) == []


def test_arrows_point_down_and_the_core_imports_no_wing_around_it(modules):
    assert bad_arrows(modules) == []


def test_one_address_per_name(modules):
    assert reexports(modules) == []


def test_every_wing_is_known(modules):
    from import_graph import FLOORS, wing_of

    assert {wing_of(name) for name in modules} <= set(FLOORS)


def fake(edges: dict[str, set[str]]) -> dict[str, Module]:
    return {name: Module(name, Path(name), 1, set(targets)) for name, targets in edges.items()}


def test_the_checks_catch_a_circle_an_upward_arrow_and_the_facade():
    graph = fake({
        "locodata.dataset.reader": {"locodata.dataset.remote"},
        "locodata.dataset.remote": {"locodata.dataset.reader"},
        "locodata.format.models": {"locodata.sim.env"},      # the core reaching up
        "locodata.sim.env": {"locodata.format.models"},
        "locodata.bc.deploy.policy": {"locodata.sim.env"},   # sideways on one floor
        "locodata.eval.evaluate": {"locodata"},              # the public facade
        "locodata": set(),
    })
    assert sorted(circles(graph)) == [["locodata.dataset.reader", "locodata.dataset.remote"],
                                      ["locodata.format.models", "locodata.sim.env"]]
    arrows = bad_arrows(graph)
    assert [a.split(" ")[0] for a in arrows] == ["locodata.format.models",
                                                 "locodata.bc.deploy.policy",
                                                 "locodata.eval.evaluate"]


def test_the_graph_sees_imports_inside_functions(tmp_path, monkeypatch):
    import import_graph

    pkg = tmp_path / "locodata"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from locodata.b import g\n    return g\n")
    (pkg / "b.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from locodata.a import f\n\ndef g():\n    return 1\n")
    monkeypatch.setattr(import_graph, "REPO", tmp_path)
    monkeypatch.setattr(import_graph, "SOURCES", {"locodata": "locodata"})
    graph = import_graph.build()
    assert graph["locodata.a"].imports == {"locodata.b"} and graph["locodata.a"].inner == 1
    assert graph["locodata.b"].imports == set()  # type-only imports never run


@pytest.mark.skipif(shutil.which("ruff") is None and not (Path(sys.executable).parent / "ruff")
                    .exists(), reason="ruff is part of the dev extra")
def test_ruff_is_clean_with_the_in_function_import_rule():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    proc = subprocess.run([ruff, "check", "--output-format", "concise", "."], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:]
    config = (REPO / "pyproject.toml").read_text()
    assert '"PLC0415"' in config and '"TID253"' in config


def test_a_name_taken_through_a_re_exporting_module_is_found(tmp_path, monkeypatch):
    import import_graph

    pkg = tmp_path / "locodata"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from locodata.c import f\n")  # a package's API: fine
    (pkg / "c.py").write_text("def f():\n    return 1\n")
    (pkg / "b.py").write_text("from locodata.c import f\n")
    (pkg / "a.py").write_text("from locodata.b import f\nfrom locodata import f as g\n")
    monkeypatch.setattr(import_graph, "REPO", tmp_path)
    monkeypatch.setattr(import_graph, "SOURCES", {"locodata": "locodata"})
    assert import_graph.reexports() == ["locodata.a: f from locodata.b, which imports it"]


def test_every_module_imports_first(modules):
    """Each module imports as the first locodata module of a process: package ``__init__``
    files that export names cannot form an import-time circle the graph does not draw."""
    names = sorted(n for n in modules if not n.endswith("__main__"))
    code = (
        "import importlib, sys\n"
        f"names = {names!r}\n"
        "failed = []\n"
        "for name in names:\n"
        "    for loaded in [m for m in sys.modules if m == 'locodata' or"
        " m.startswith('locodata.')]:\n"
        "        del sys.modules[loaded]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError as exc:\n"
        "        failed.append(f'{name}: {exc}')\n"
        "print('\\n'.join(failed))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == ""
