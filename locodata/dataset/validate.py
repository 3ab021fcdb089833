"""Dataset validation: every rule of docs/format.md, every problem reported in one run.

Example:
    >>> problems = locodata.validate("pool/")            # doctest: +SKIP
    >>> [str(p) for p in problems if p.severity == "error"]  # doctest: +SKIP
    []
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from locodata.dataset.opener import open_dataset
from locodata.dataset.shards import resolve_source
from locodata.dataset.stats import compute_stats
from locodata.dataset.writer import TERMINAL_REASONS
from locodata.errors import LocoDataError
from locodata.format.episodes import load_episodes, read_episodes_table
from locodata.format.features import FRAME_COLUMNS, REQUIRED_FEATURES, standard_mismatch
from locodata.format.files import DATA_DIR, MANIFEST_NAME, check_relative, sha256_bytes, split_uri
from locodata.format.manifest import newer_minor, parse_manifest, unknown_fields
from locodata.format.models import FORMAT_VERSION, Manifest
from locodata.format.tables import arrow_to_numpy, arrow_type, conformed
from locodata.format.terrain import TerrainSpec

TIMESTAMP_TOL = 1e-6
MAX_REPORTED_PER_RULE = 20


@dataclass(frozen=True)
class Problem:
    """One validation finding."""

    severity: str  # "error" | "warning"
    file: str
    message: str
    episode: int | None = None
    column: str | None = None

    def __str__(self) -> str:
        where = self.file
        if self.episode is not None:
            where += f" episode {self.episode}"
        if self.column:
            where += f" column {self.column}"
        return f"{self.severity.upper()} {where}: {self.message}"

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if v is not None}


class _Report:
    def __init__(self) -> None:
        self.problems: list[Problem] = []
        self._counts: dict[tuple[str, str], int] = {}

    def add(self, severity: str, file: str, message: str, **kw: Any) -> None:
        message = " ".join(str(message).split())  # one line, whatever a library said
        key = (file, message.split(":")[0])
        self._counts[key] = self._counts.get(key, 0) + 1
        if self._counts[key] <= MAX_REPORTED_PER_RULE:
            self.problems.append(Problem(severity, file, message, **kw))

    def error(self, file: str, message: str, **kw: Any) -> None:
        self.add("error", file, message, **kw)

    def warn(self, file: str, message: str, **kw: Any) -> None:
        self.add("warning", file, message, **kw)


def _read_bytes(fs: Any, path: str) -> bytes:
    with fs.open(path, "rb") as f:
        return f.read()


def validate(uri: str | os.PathLike, *, deep: bool = False) -> list[Problem]:
    """Check a dataset; returns every problem found (empty list = clean).

    Args:
        uri: dataset directory or fsspec URL.
        deep: also re-derive stats.json and compare it with the stored one.
    """
    rep = _Report()
    text = os.fspath(uri)
    try:
        fs, root = split_uri(text)
    except Exception as exc:  # noqa: BLE001
        return [Problem("error", text, f"cannot open: {exc}")]
    mpath = f"{root}/{MANIFEST_NAME}"
    try:
        raw = _read_bytes(fs, mpath)
    except FileNotFoundError:
        return [Problem("error", MANIFEST_NAME, "missing: this is not a locodata dataset")]
    except OSError as exc:
        return [Problem("error", MANIFEST_NAME, f"unreadable: {exc}")]
    try:
        manifest = parse_manifest(raw, MANIFEST_NAME)
    except LocoDataError as exc:
        return [Problem("error", MANIFEST_NAME, str(exc).split(": ", 1)[-1])]
    _check_newer_minor(rep, raw)
    try:
        _check_all(rep, fs, root, manifest, deep)
    except Exception as exc:  # noqa: BLE001 - a validator never crashes on bad data
        rep.error(MANIFEST_NAME, f"validation stopped early: {type(exc).__name__}: {exc}")
    return rep.problems


def _check_all(rep: _Report, fs: Any, root: str, manifest: Manifest, deep: bool) -> None:
    _check_manifest(rep, manifest)
    episodes = _episodes_table(rep, fs, root, manifest)
    if episodes is None:
        return
    _check_episodes(rep, manifest, episodes)
    sources = _check_sources(rep, manifest, root)
    for i in range(len(manifest.shards)):
        _check_shard(rep, fs, root, manifest, episodes, i, sources)
    _check_stats(rep, fs, root, manifest, deep)
    _check_unlisted_files(rep, fs, root, manifest)


def _check_newer_minor(rep: _Report, raw: bytes) -> None:
    obj = json.loads(raw)
    version = obj.get("format_version")
    if newer_minor(version):
        ignored = unknown_fields(obj, Manifest)
        rep.warn(MANIFEST_NAME, f"format_version {version} is newer than this locodata"
                 f" ({FORMAT_VERSION}); fields it does not know are ignored"
                 + (f": {', '.join(ignored)}" if ignored else ""))


def _check_manifest(rep: _Report, manifest: Manifest) -> None:
    """Rules on the manifest alone: required features, names, robot keys and model paths."""
    for name in REQUIRED_FEATURES:
        if name not in manifest.features:
            rep.error(MANIFEST_NAME, f"required feature '{name}' is missing from the feature table")
    for name, have in manifest.features.items():
        if name in FRAME_COLUMNS:
            rep.error(MANIFEST_NAME, f"feature name '{name}' is reserved for a frame column")
        kind = "required" if name in REQUIRED_FEATURES else "standard"
        problem = standard_mismatch(name, have)
        if problem is not None:
            rep.error(MANIFEST_NAME, f"{kind} feature '{name}' {problem}", column=name)
        if have.names is not None and len(have.names) != have.width:
            rep.error(MANIFEST_NAME, f"feature '{name}' has {len(have.names)} names for"
                      f" {have.width} values", column=name)
    for key, spec in manifest.robots.items():
        if key != spec.id:
            rep.error(MANIFEST_NAME, f"robots['{key}'] holds the spec of robot '{spec.id}'")
        if spec.model.path is not None:
            try:
                check_relative(spec.model.path, what=f"robot '{key}' model")
            except LocoDataError as exc:
                rep.error(MANIFEST_NAME, str(exc))


def _episodes_table(rep: _Report, fs: Any, root: str, manifest: Manifest) -> pa.Table | None:
    """The episodes table to check against; recovered from the shards after an interrupted
    commit (a warning), else read from disk even if it does not match (an error)."""
    ep_path = manifest.episodes_file.path
    try:
        table, problem = load_episodes(fs, root, manifest, strict=False)
    except LocoDataError as exc:
        rep.error(ep_path, str(exc).split(": ", 1)[-1])
        try:  # a mismatching file may still be checked against the shards
            return read_episodes_table(fs, f"{root}/{ep_path}", manifest, strict=False)
        except LocoDataError:
            return None
    if problem is not None:
        rep.warn(ep_path, f"{problem}; recovered the committed episodes from the records in"
                 " the shards (reopening with DatasetWriter(path, mode='append') rewrites it)")
    return table


def _check_unlisted_files(rep: _Report, fs: Any, root: str, manifest: Manifest) -> None:
    """Shards and temp files the manifest does not list (left by an interrupted writer)."""
    listed = {s.path for s in manifest.shards if s.source is None}
    try:
        names = [p.rsplit("/", 1)[-1] for p in fs.ls(f"{root}/{DATA_DIR}", detail=False)]
    except (FileNotFoundError, NotADirectoryError, OSError):
        return
    for name in sorted(names):
        if f"{DATA_DIR}/{name}" not in listed and (name.endswith(".parquet") or
                                                   name.endswith(".tmp")):
            rep.warn(f"{DATA_DIR}/{name}", "not listed in the manifest (left by an interrupted"
                     " writer; readers ignore it, the next writer removes it)")


def _check_episodes(rep: _Report, manifest: Manifest, episodes: pa.Table) -> None:
    f = manifest.episodes_file.path
    idx = episodes["episode_index"].to_numpy()
    if len(idx) and int(idx.min()) < 0:
        rep.error(f, f"episode_index {int(idx.min())} is negative")
    if len(np.unique(idx)) != len(idx):
        rep.error(f, "episode_index values are not unique")
    if len(idx) and np.any(np.diff(idx) <= 0):
        rep.error(f, "episodes are not sorted by episode_index")
    lengths = episodes["length"].to_numpy()
    if int(lengths.sum()) != manifest.counts.frames:
        rep.error(f, f"lengths sum to {int(lengths.sum())} frames, the manifest says"
                  f" {manifest.counts.frames}")
    for i, rid in zip(idx, episodes["robot_id"].to_pylist(), strict=False):
        if rid not in manifest.robots:
            rep.error(f, f"robot '{rid}' is not defined in the manifest", episode=int(i))
    for col in ("terrain_params", "perturbation", "extra"):
        for i, v in zip(idx, episodes[col].to_pylist(), strict=False):
            try:
                if not isinstance(json.loads(v or "{}"), dict):
                    raise ValueError
            except ValueError:
                rep.error(f, f"'{col}' is not a JSON object", episode=int(i), column=col)
    for i, terrain in zip(idx, episodes["terrain"].to_pylist(), strict=False):
        try:
            TerrainSpec.parse(terrain)
        except LocoDataError as exc:
            rep.error(f, f"terrain {terrain!r} is not a terrain string ({exc})", episode=int(i),
                      column="terrain")
    if manifest.roles:
        for rid in manifest.roles:
            if rid not in manifest.robots:
                rep.error(MANIFEST_NAME, f"role given for undefined robot '{rid}'")
        unroled = sorted(set(episodes["robot_id"].to_pylist()) - set(manifest.roles))
        if unroled:
            rep.error(MANIFEST_NAME, f"roles give no role to robot(s) with episodes:"
                      f" {', '.join(unroled)}")
    local = [i for i, s in enumerate(manifest.shards) if s.source is None]
    shard_col = episodes["shard"].to_numpy()
    for i in local:
        covered = int(lengths[shard_col == i].sum())
        if covered != manifest.shards[i].rows:
            rep.error(manifest.shards[i].path,
                      f"episodes cover {covered} of its {manifest.shards[i].rows} rows")


def _check_sources(rep: _Report, manifest: Manifest, root: str) -> dict[int, tuple[Any, str]]:
    out: dict[int, tuple[Any, str]] = {}
    if manifest.provenance is None:
        return out
    used = {s.source for s in manifest.shards if s.source is not None}
    for i, src in enumerate(manifest.provenance.sources):
        if i not in used:
            continue
        try:
            sfs, sroot = resolve_source(root, src.uri)
            data = _read_bytes(sfs, f"{sroot}/{MANIFEST_NAME}")
        except (FileNotFoundError, OSError, ValueError):
            rep.error(MANIFEST_NAME, f"source {src.uri} is unreachable (no manifest there)")
            continue
        if sha256_bytes(data) != src.manifest_sha256:
            rep.error(MANIFEST_NAME, f"source {src.uri} has changed since this view was composed"
                      " (manifest hash mismatch); compose again or use --materialize")
            continue
        out[i] = (sfs, sroot)
    return out


def _check_shard(
    rep: _Report,
    fs: Any,
    root: str,
    manifest: Manifest,
    episodes: pa.Table,
    i: int,
    sources: dict[int, tuple[Any, str]],
) -> None:
    info = manifest.shards[i]
    name = info.path
    if info.source is not None:
        if info.source not in sources:
            return
        sfs, sroot = sources[info.source]
        path = f"{sroot}/{info.path}"
        name = f"{manifest.provenance.sources[info.source].uri}/{info.path}"
    else:
        sfs, path = fs, f"{root}/{info.path}"
    try:
        data = _read_bytes(sfs, path)
    except FileNotFoundError:
        rep.error(name, "missing")
        return
    except OSError as exc:  # a folder where the file should be, no permission ...
        rep.error(name, f"unreadable ({exc.strerror or type(exc).__name__})")
        return
    if len(data) != info.bytes:
        rep.error(name, f"{len(data)} bytes, the manifest says {info.bytes}")
    if sha256_bytes(data) != info.sha256:
        rep.error(name, "sha256 does not match the manifest")
        return
    try:
        table = pq.read_table(pa.BufferReader(data), use_threads=False)
    except Exception as exc:  # noqa: BLE001
        rep.error(name, f"not a readable parquet file ({exc})")
        return
    if len(table) != info.rows:
        rep.error(name, f"{len(table)} rows, the manifest says {info.rows}")
    specs = {**FRAME_COLUMNS, **manifest.features}
    for col, spec in specs.items():
        if col not in table.column_names:
            rep.error(name, "missing column", column=col)
            continue
        if table[col].null_count:
            rep.error(name, "null values", column=col)
        same = conformed(table[col], spec) if not table[col].null_count else table[col]
        if same is None:
            rep.error(name,
                      f"type {table[col].type}, expected {arrow_type(spec)} (shape {spec.shape})",
                      column=col)
        elif same is not table[col]:
            table = table.set_column(table.column_names.index(col), col, same)
    if any(p.file == name and p.severity == "error" for p in rep.problems):
        return
    cols = {c: arrow_to_numpy(table[c], s) for c, s in specs.items()}
    for c, s in manifest.features.items():
        if s.dtype.startswith("float"):
            bad = ~np.isfinite(cols[c])
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                episode = int(cols["episode_index"][row])
                rep.error(name, f"non-finite value at row {row} (episode {episode})",
                          column=c)
    sel = episodes.filter(pa.compute.equal(episodes["shard"], i))
    for ep, off, L, why in zip(sel["episode_index"].to_pylist(), sel["row_offset"].to_pylist(),
                               sel["length"].to_pylist(), sel["termination"].to_pylist(),
                               strict=False):
        sl = slice(off, off + L)
        eidx = cols["episode_index"][sl]
        if len(eidx) != L:
            rep.error(name, f"rows {off}..{off + L - 1} run past the end of the shard", episode=ep)
            continue
        if info.source is None and np.any(eidx != ep):
            rep.error(name, f"rows {off}..{off + L - 1} are not contiguous rows of this episode",
                      episode=ep, column="episode_index")
        elif info.source is not None and np.any(eidx != eidx[0]):
            rep.error(name, "view rows mix several source episodes", episode=ep,
                      column="episode_index")
        fidx = cols["frame_index"][sl]
        if np.any(fidx != np.arange(L)):
            rep.error(name, f"frame_index is not 0..{L - 1}", episode=ep, column="frame_index")
        ts = cols["timestamp"][sl]
        if np.any(np.abs(ts - fidx / manifest.fps) > TIMESTAMP_TOL + 1e-9 * np.abs(ts)):
            rep.error(name, f"timestamps are not frame_index / fps ({manifest.fps:g} Hz)",
                      episode=ep, column="timestamp")
        ends = cols["terminated"][sl] | cols["truncated"][sl]
        if L and (not ends[-1] or ends[:-1].any()):
            rep.warn(name, "terminated/truncated should be set on the last frame only", episode=ep)
        if L and why in TERMINAL_REASONS and cols["truncated"][sl][-1]:
            rep.error(name, f"an episode that ended by '{why}' (a terminal condition) is flagged"
                      " truncated", episode=ep, column="truncated")
        if L and why == "time_limit" and cols["terminated"][sl][-1]:
            rep.error(name, "an episode that ended at its time limit is flagged terminated",
                      episode=ep, column="terminated")


def _check_stats(rep: _Report, fs: Any, root: str, manifest: Manifest, deep: bool) -> None:
    if manifest.stats is None:
        if manifest.counts.episodes:
            rep.warn("stats.json",
                     "no stats recorded (reopen and close the writer to compute them)")
        return
    path = manifest.stats.path
    try:
        data = _read_bytes(fs, f"{root}/{path}")
    except FileNotFoundError:
        rep.error(path, "missing")
        return
    except OSError as exc:
        rep.error(path, f"unreadable ({exc.strerror or type(exc).__name__})")
        return
    if sha256_bytes(data) != manifest.stats.sha256:
        rep.error(path, "sha256 does not match the manifest")
        return
    if manifest.stats.frames != manifest.counts.frames:
        rep.warn(path, f"stale: computed over {manifest.stats.frames} frames, the dataset has"
                 f" {manifest.counts.frames} (an interrupted writer; append/close to refresh)")
    try:
        stats = json.loads(data)
    except (ValueError, RecursionError):
        rep.error(path, "not valid JSON")
        return
    glob = stats.get("global") if isinstance(stats, dict) else None
    if not isinstance(glob, dict):
        rep.error(path, "not a stats document (an object with a 'global' object)")
        return
    for feat, spec in manifest.features.items():
        if spec.dtype.startswith("float") and manifest.counts.frames and glob.get(feat) is None:
            rep.error(path, "no global entry", column=feat)
    if deep and manifest.counts.frames:
        _rederive_stats(rep, root, path, stats)


STATS_KEYS = ("count", "mean", "std", "min", "max", "q01", "q99")
STATS_RTOL, STATS_ATOL = 1e-4, 1e-5


def _rederive_stats(rep: _Report, root: str, path: str, stored: dict[str, Any]) -> None:
    """Recompute stats.json from the frames and report every entry that differs."""

    try:
        fresh = compute_stats(open_dataset(root))
    except LocoDataError as exc:
        rep.error(path, f"cannot re-derive the stats: {exc}")
        return
    for key in ("frames", "episodes"):
        if stored.get(key) != fresh[key]:
            rep.error(path, f"stored '{key}' is {stored.get(key)!r}, the data has {fresh[key]}")
    for section in ("global", "per_robot", "derived"):
        have = stored.get(section)
        if not isinstance(have, dict):
            rep.error(path, f"'{section}' is missing or not an object")
            continue
        groups = fresh[section].items() if section == "per_robot" else [(None, fresh[section])]
        for robot, entries in groups:
            old_group = have.get(robot) if robot is not None else have
            where = f"{section}.{robot}" if robot is not None else section
            if not isinstance(old_group, dict):
                rep.error(path, f"'{where}' is missing or not an object")
                continue
            for extra in sorted(set(old_group) - set(entries)):
                rep.error(path, f"'{where}.{extra}' has no matching data", column=str(extra))
            for feat, entry in entries.items():
                for key in _stats_differences(old_group.get(feat), entry):
                    rep.error(path, f"{where}: stored {key} differs from the data (re-derived)",
                              column=feat)


def _stats_differences(old: Any, new: dict[str, Any]) -> list[str]:
    """The keys of one stats entry that are missing or differ from the recomputed one."""
    if not isinstance(old, dict):
        return ["entry (missing or not an object)"]
    bad = []
    for key in STATS_KEYS:
        try:
            a = np.asarray(old[key], np.float64)
            b = np.asarray(new[key], np.float64)
            same = a.shape == b.shape and np.allclose(a, b, rtol=STATS_RTOL, atol=STATS_ATOL)
        except (KeyError, TypeError, ValueError):
            same = False
        if not same:
            bad.append(key)
    return bad
