"""Fuzz cases for every reader: how a case is built on disk and what its outcome must be.

Shared by tests/reliability (small counts, derandomised) and benchmarks/soak.py (large counts).
A case is ``(file, kind, seed, rehash)`` applied to a template folder; :func:`check_outcome`
is the oracle: a LocoDataError with a one-line message naming a file, or success; never another
exception, a hang or a dead worker; failed imports leave nothing at the target; and a dataset
that ``validate --deep`` calls clean reads back exactly the template's data.
"""

from __future__ import annotations

import json
import random
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
from hypothesis import strategies as st
from rel_mutate import (
    BYTES_KINDS,
    JSON_KINDS,
    TABLE_KINDS,
    dump_json,
    mutate_bytes,
    mutate_json,
    mutate_table,
    read_parquet_bytes,
    table_bytes,
)
from rel_sandbox import Outcome, Sandbox
from rel_templates import Template

from locodata.format.files import sha256_bytes
from locodata.format.tables import SHARD_EPISODES_KEY

FILE_WORDS = ("locodata.json", "episodes.parquet", "stats.json", "shard-", "data/", "meta/",
              "info.json", ".mcap", ".yaml", ".json", ".parquet")


class CaseFailure(AssertionError):
    """A fuzz case broke a promise (the message says which, and how to replay it)."""


@dataclass(frozen=True)
class Case:
    """One mutation of one file of a template."""

    file: str
    kind: str
    seed: int
    rehash: bool = False

    def __str__(self) -> str:
        return f"{self.file} {self.kind} seed={self.seed}" + (" rehash" if self.rehash else "")


def kinds_for(rel: str) -> tuple[str, ...]:
    if rel.endswith(".mcap"):
        from rel_templates import mcap_kinds

        return mcap_kinds()
    if rel.endswith(".parquet"):
        return BYTES_KINDS + TABLE_KINDS
    if rel.endswith((".yaml", ".yml")):
        return BYTES_KINDS + JSON_KINDS + ("alias_bomb",)
    if rel.endswith(".json"):
        return BYTES_KINDS + JSON_KINDS
    return BYTES_KINDS


def case_strategy(files: list[str], *, rehash: bool = False) -> st.SearchStrategy[Case]:
    """Hypothesis strategy of cases over ``files`` (rehash: also re-sign in the manifest)."""

    @st.composite
    def build(draw):
        rel = draw(st.sampled_from(files))
        kind = draw(st.sampled_from(kinds_for(rel)))
        seed = draw(st.integers(0, 2**32 - 1))
        re = draw(st.booleans()) if rehash and rel != "locodata.json" else False
        return Case(rel, kind, seed, re)

    return build()


def random_case(files: list[str], rng: random.Random, *, rehash: bool = False) -> Case:
    """The same distribution without hypothesis (used to pre-plan soak batches)."""
    rel = rng.choice(files)
    return Case(rel, rng.choice(kinds_for(rel)), rng.randrange(2**32),
                rehash and rel != "locodata.json" and rng.random() < 0.5)


# ------------------------------------------------------------------------------ building
def mutate_file(path: Path, case: Case) -> tuple[bytes, bytes]:
    """Apply ``case`` to the file at ``path``; returns (old bytes, new bytes)."""
    rng = random.Random(case.seed)
    old = path.read_bytes()
    if case.kind in BYTES_KINDS:
        new = mutate_bytes(old, case.kind, rng)
    elif case.kind == "alias_bomb":
        new = alias_bomb(old, rng)
    elif path.suffix == ".mcap":
        from rel_templates import mutate_mcap

        new = mutate_mcap(old, case.kind, rng)
    elif case.kind in JSON_KINDS:
        try:
            doc = json.loads(old) if not path.suffix.startswith(".y") else _yaml_load(old)
        except ValueError:
            doc = {}
        mutated = mutate_json(doc, case.kind, rng)
        new = dump_json(mutated, rng) if not path.suffix.startswith(".y") else _yaml_dump(
            mutated, rng)
    else:
        new = table_bytes(mutate_table(read_parquet_bytes(old), case.kind, rng,
                                       SHARD_EPISODES_KEY))
    path.write_bytes(new)
    return old, new


def alias_bomb(old: bytes, rng: random.Random) -> bytes:
    """Replace one value of a YAML mapping by an alias expanding to 9**9 strings."""
    import yaml

    doc = _yaml_load(old)
    if not isinstance(doc, dict) or not doc:
        doc = {"x": 1}
    doc[rng.choice(list(doc))] = "__BOMB__"
    lines = ["_lol:", '- &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    names = "abcdefghi"
    for prev, name in zip(names, names[1:], strict=False):
        lines.append(f"- &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    body = yaml.safe_dump(doc, sort_keys=False).replace("__BOMB__", "*i")
    return ("\n".join(lines) + "\n" + body).encode()


def _yaml_load(data: bytes) -> Any:
    import yaml

    return yaml.safe_load(data)


def _yaml_dump(obj: Any, rng: random.Random) -> bytes:
    import yaml

    text = dump_json(obj, rng).decode()  # JSON is YAML; keeps the deep-nesting expansion
    if rng.random() < 0.3:
        try:
            text = yaml.safe_dump(obj)
        except yaml.YAMLError:
            pass
    return text.encode()


def rehash_in_manifest(root: Path, rel: str, data: bytes) -> None:
    """Make the manifest vouch for ``rel``'s new bytes (so checks past the checksum run)."""
    mpath = root / "locodata.json"
    m = json.loads(mpath.read_text())
    rows = None
    if rel.endswith(".parquet"):
        try:
            rows = len(read_parquet_bytes(data))
        except (pa.ArrowException, OSError):
            rows = None
    entries = [s for s in m.get("shards", []) if s.get("path") == rel]
    if m.get("episodes_file", {}).get("path") == rel:
        entries.append(m["episodes_file"])
    for e in entries:
        e.update(bytes=len(data), sha256=sha256_bytes(data))
        if rows is not None:
            e["rows"] = rows
    if (m.get("stats") or {}).get("path") == rel:
        m["stats"]["sha256"] = sha256_bytes(data)
    mpath.write_text(json.dumps(m, indent=2))


def build_case(template: Path, case_root: Path, case: Case) -> bool:
    """Copy ``template`` to ``case_root`` and mutate one file; True if its bytes changed."""
    if case_root.exists():
        shutil.rmtree(case_root)
    shutil.copytree(template, case_root)
    old, new = mutate_file(case_root / case.file, case)
    if case.rehash:
        rehash_in_manifest(case_root, case.file, new)
    return old != new


# -------------------------------------------------------------------------------- oracle
def check_message(out: Outcome, case: Any, names: tuple[str, ...] = ()) -> None:
    """An ``error`` outcome must be one non-empty line that names a file."""
    msg = out.message
    if not msg.strip() or "\n" in msg:
        raise CaseFailure(f"[{case}] error message is not one line: {msg!r}")
    if not any(w in msg for w in FILE_WORDS + tuple(names)):
        raise CaseFailure(f"[{case}] error message names no file: {msg!r}")


def check_outcome(out: Outcome, case: Any, names: tuple[str, ...] = ()) -> None:
    """``ok`` or a well-formed LocoDataError; anything else is a failure of the case."""
    if out.status == "ok":
        return
    if out.status != "error":
        raise CaseFailure(f"[{case}] {out.describe()}")
    check_message(out, case, names)


def run_dataset_case(sandbox: Sandbox, template: Template, work: Path, case: Case) -> str:
    """Build and check one dataset case; returns the read outcome's status."""
    from rel_targets import tree_digest

    root = work / "case"
    changed = build_case(template.root, root, case)
    before = tree_digest(str(root))
    read = sandbox.run("rel_targets:read_dataset", str(root))
    check_outcome(read, case, (root.name,))
    val = sandbox.run("rel_targets:validate_dataset", str(root), True)
    if val.status != "ok":
        raise CaseFailure(f"[{case}] validate itself failed: {val.describe()}")
    for sev, file, message in val.value:
        if "validation stopped early" in message or "\n" in message:
            raise CaseFailure(f"[{case}] validate: {sev} {file}: {message}")
    errors = [p for p in val.value if p[0] == "error"]
    if not errors and changed:
        if read.status != "ok":
            raise CaseFailure(f"[{case}] validate finds nothing, but reading fails:"
                              f" {read.message}")
        if not read.value["structure_ok"]:
            raise CaseFailure(f"[{case}] validate --deep is clean but episodes read back with"
                              " wrong rows (episode_index / frame_index)")
        if not case.rehash and read.value["digest"] != template.digest:
            raise CaseFailure(f"[{case}] silent corruption: validate --deep is clean but the"
                              " data read differs from what the manifest vouches for")
    if tree_digest(str(root)) != before:
        raise CaseFailure(f"[{case}] a reader modified the dataset")
    shutil.rmtree(root)
    return read.status


def run_import_case(sandbox: Sandbox, template: Template, work: Path, case: Case,
                    target: str) -> str:
    """Build and check one converter-import case (``target``: a rel_targets function).

    A failed import must leave nothing at the target (no folder, no staging leftovers); a
    successful one must produce a dataset that validates.
    """
    from rel_targets import leftovers

    src = work / "src"
    build_case(template.root, src, case)
    out = work / "out"
    if out.exists():
        shutil.rmtree(out)
    entry = src / template.entry if template.entry else src
    mapping = template.extra.get("mapping")
    if mapping is not None and not Path(mapping).is_absolute():
        mapping = str(src / mapping)
    res = sandbox.run(f"rel_targets:{target}", str(entry), str(out), mapping)
    check_outcome(res, case, (src.name,))
    if res.status == "ok" and res.value["errors"]:
        raise CaseFailure(f"[{case}] the import succeeded but its output does not validate:"
                          f" {res.value['errors'][:3]}")
    if res.status == "error" and out.exists():
        raise CaseFailure(f"[{case}] failed import left a partial target: {res.message}")
    left = leftovers(str(work), "out")
    if left:
        raise CaseFailure(f"[{case}] staging leftovers beside the target: {left}")
    shutil.rmtree(src)
    shutil.rmtree(out, ignore_errors=True)
    return res.status


def run_spec_case(sandbox: Sandbox, template: Template, work: Path, case: Case,
                  target: str) -> str:
    """Build and check one spec-file case (a template holding one file)."""
    src = work / "spec"
    build_case(template.root, src, case)
    res = sandbox.run(f"rel_targets:{target}", str(src / template.entry), timeout=30)
    check_outcome(res, case, (template.entry,))
    shutil.rmtree(src)
    return res.status
