"""Setting composer: build the paper's uneven flat/stair training sets (or your own) from pools.

A *setting* says which robots contribute flat-walking data and which contribute stair data.
:func:`compose` selects successful episodes per robot × skill cell from one or more pools,
balanced (the same count in every cell) and seeded, and writes a derived dataset: by default a
*view* that references the pools' shards (no copy), or with ``materialize=True`` a
self-contained copy. Every registry robot gets a role (FO, SO, FS, ZS) in the manifest.

Example:
    >>> ds = locodata.compose(3, ["pool/"], "setting3/", seed=0)     # doctest: +SKIP
    >>> ds.manifest.roles["go1"], ds.manifest.roles["b1"]          # doctest: +SKIP
    ('FO', 'ZS')
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import shutil
import uuid
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from locodata import robots as registry
from locodata.compose.settings import (
    PAPER_STAIR_HEIGHTS,
    SettingSpec,
    parse_stair_heights,
    resolve_setting,
)
from locodata.dataset.commit import finalize, write_episodes_and_manifest
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.shards import check_source_unchanged, resolve_source
from locodata.dataset.writer import DatasetWriter
from locodata.errors import FormatError, RobotError, SelectionError
from locodata.format.files import (
    MANIFEST_NAME,
    remove_stale_staging,
    replace_dir,
    sha256_bytes,
    staging_prefix,
)
from locodata.format.manifest import parse_manifest
from locodata.format.models import (
    FeatureSpec,
    Provenance,
    RobotSpec,
    ShardInfo,
    Simulator,
    SourceRef,
)
from locodata.format.tables import episode_rows_to_table
from locodata.format.terrain import TerrainSpec
from locodata.version import __version__


# ------------------------------------------------------------------------------- sources
@dataclass
class _Pool:
    uri: str
    ds: Dataset
    sha256: str
    # the roots holding each of this pool's shards: (uri, manifest sha256, path in that root)
    shard_roots: list[tuple[str, str, str]] = field(default_factory=list)


def _common_simulator(pools: list[_Pool]) -> Simulator | None:
    """The physics engine the pools' data comes from; pools of two engines are refused."""
    engines: dict[str, tuple[Simulator, str]] = {}
    for pool in pools:
        sim = pool.ds.manifest.provenance.simulator if pool.ds.manifest.provenance else None
        if sim is not None:
            engines.setdefault(sim.model_dump_json(), (sim, pool.uri))
    if len(engines) > 1:
        (a, uri_a), (b, uri_b) = list(engines.values())[:2]
        raise SelectionError(
            f"the pools were simulated by different physics engines: {a.name} {a.version}"
            f" (dt {a.dt}, {a.integrator}) in {uri_a}, {b.name} {b.version} (dt {b.dt},"
            f" {b.integrator}) in {uri_b}; recollect one of them with the other's engine")
    return next(iter(engines.values()))[0] if engines else None


def _open_pool(source: str | os.PathLike | Dataset) -> _Pool:
    ds = source if isinstance(source, Dataset) else open_dataset(source)
    remote = "://" in ds.uri and not ds.uri.startswith("file://")
    uri = ds.uri if remote else ds.root
    with ds.fs.open(f"{ds.root}/{MANIFEST_NAME}", "rb") as f:
        raw = f.read()
    if parse_manifest(raw, f"{uri}/{MANIFEST_NAME}") != ds.manifest:
        raise FormatError(f"{uri}: the dataset changed while composing; try again")
    pool = _Pool(uri=uri, ds=ds, sha256=sha256_bytes(raw))
    checked: dict[int, str] = {}
    for info in ds.manifest.shards:
        if info.source is None:
            pool.shard_roots.append((uri, pool.sha256, info.path))
            continue
        src = ds.manifest.provenance.sources[info.source]
        if info.source not in checked:
            fs, root = resolve_source(ds.root, src.uri)
            check_source_unchanged(fs, root, src.uri, src.manifest_sha256, where=uri)
            checked[info.source] = src.uri if "://" in src.uri else root
        pool.shard_roots.append((checked[info.source], src.manifest_sha256, info.path))
    return pool


def _common_features(pools: list[_Pool]) -> dict[str, FeatureSpec]:
    first = pools[0].ds.manifest
    feats = dict(first.features)
    for p in pools[1:]:
        m = p.ds.manifest
        if abs(m.fps - first.fps) > 1e-9:
            raise SelectionError(
                f"{p.uri}: fps {m.fps:g} differs from {pools[0].uri} ({first.fps:g})"
            )
        for name, spec in list(feats.items()):
            if name not in m.features:
                del feats[name]
            elif m.features[name] != spec:
                raise SelectionError(f"{p.uri}: feature '{name}' differs from {pools[0].uri}'s")
    return feats


def _robot_table(pools: list[_Pool], spec: SettingSpec) -> dict[str, RobotSpec]:
    """Registry robots first (pool specs win), then other pool robots; every one gets a role."""

    found: dict[str, tuple[RobotSpec, str]] = {}
    for p in pools:
        for rid, rspec in p.ds.manifest.robots.items():
            if rid in found and found[rid][0] != rspec:
                raise RobotError(f"{p.uri}: robot '{rid}' differs from its spec in {found[rid][1]}")
            found.setdefault(rid, (rspec, p.uri))
    table = {r.id: found[r.id][0] if r.id in found else r for r in registry.list_robots()}
    for rid in sorted(found):
        table.setdefault(rid, found[rid][0])
    for rid, _ in spec.cells():
        if rid not in table:
            table[rid] = registry.get(rid)  # raises RobotError naming the known robots
    return table


# ----------------------------------------------------------------------------- selection
@dataclass
class _Cell:
    robot: str
    skill: str
    strata: dict[str, list[dict[str, Any]]]  # terrain key -> candidate episodes
    required: list[str]  # strata that must not be empty (the requested stair heights)
    failed: int = 0

    @property
    def available(self) -> int:
        return sum(len(v) for v in self.strata.values())


def _height_key(h: float) -> str:
    return f"stairs:{f'{h:.4f}'.rstrip('0').rstrip('.')}"


def _stratum(rec: dict[str, Any], skill: str, heights: list[float] | None) -> str | None:
    """The balancing key of an episode in its cell, or None when the filters exclude it."""
    if skill != "stair" or heights is None:
        return rec["terrain"]
    params = rec["terrain_params"]
    if params.get("kind") != "stairs":
        return None
    h = round(float(params.get("step_height", -1.0)), 4)
    return _height_key(h) if h in heights else None


def _gather(pools: list[_Pool], spec: SettingSpec, heights: list[float] | None,
            include_failed: bool) -> list[_Cell]:
    cells = {key: _Cell(key[0], key[1], {}, []) for key in spec.cells()}
    if heights is not None:
        for (_, skill), cell in cells.items():
            if skill == "stair":
                cell.required = [_height_key(h) for h in heights]
                cell.strata = {k: [] for k in cell.required}
    seen: set[tuple[str, str, int]] = set()  # the same frames reached through two pools
    for pi, pool in enumerate(pools):
        for rec in pool.ds.episode_rows():
            cell = cells.get((rec["robot_id"], rec["skill"]))
            if cell is None:
                continue
            key = _stratum(rec, cell.skill, heights)
            root, _, path = pool.shard_roots[rec["shard"]]
            if key is None or (root, path, rec["row_offset"]) in seen:
                continue
            seen.add((root, path, rec["row_offset"]))
            if not rec["success"] and not include_failed:
                cell.failed += 1
                continue
            rec["_pool"] = pi
            cell.strata.setdefault(key, []).append(rec)
    return list(cells.values())


def _pick(cell: _Cell, n: int, seed: int) -> list[dict[str, Any]]:
    """``n`` episodes of a cell, drawn round-robin over its strata (stair heights) in seeded
    random order, so heights stay as balanced as the data allows."""
    rng = np.random.default_rng([seed, zlib.crc32(f"{cell.robot}|{cell.skill}".encode())])
    queues = []
    for key in sorted(cell.strata):
        items = sorted(cell.strata[key], key=lambda r: (r["_pool"], r["episode_index"]))
        queues.append([items[i] for i in rng.permutation(len(items))])
    out: list[dict[str, Any]] = []
    depth = 0
    while len(out) < n:
        for q in queues:
            if depth < len(q) and len(out) < n:
                out.append(q[depth])
        depth += 1
    return out


def _missing_error(spec: SettingSpec, cells: list[_Cell], requested: int | None,
                   pools: list[_Pool], include_failed: bool) -> SelectionError | None:
    """One error naming every cell that lacks data, with the collect line that fills it."""
    complete = [c.available for c in cells if c.available and not _empty_required(c)]
    target = requested or (min(complete) if complete else _largest_group(pools))
    kind = "" if include_failed else "successful "
    base = pools[0].uri.rstrip("/")
    problems = []
    for c in cells:
        empty = _empty_required(c)
        if not empty and c.available >= (requested or 1):
            continue
        if empty:
            terrains = empty
            per_terrain = math.ceil(target / len(c.required))
            what = f"no {kind}episodes at {', '.join(empty)}"
        else:
            terrains = sorted(c.strata) or (
                ["flat"] if c.skill == "flat" else [_height_key(h) for h in PAPER_STAIR_HEIGHTS])
            per_terrain = math.ceil((target - c.available) / len(terrains))
            what = f"{c.available} {kind}episodes" + (f", need {requested}" if requested else "")
        if c.failed:
            what += f" ({c.failed} failed not counted; --include-failed counts them)"
        problems.append(
            f"{c.robot} × {c.skill}: {what} — collect it: `locodata collect --robots {c.robot}"
            f" --terrains {','.join(terrains)} --episodes {max(1, per_terrain)}"
            f" --out {base}-{c.robot}-{c.skill}`"
        )
    if not problems:
        return None
    return SelectionError(
        f"setting {spec.name}: missing data, nothing written: " + "; ".join(problems)
        + "; then pass each new folder as another --source"
    )


def _largest_group(pools: list[_Pool]) -> int:
    """The most episodes any robot × terrain has in the pools (a size hint for collecting)."""
    counts: dict[tuple[str, str], int] = {}
    for p in pools:
        for key in zip(p.ds.episodes["robot_id"].to_pylist(), p.ds.episodes["terrain"].to_pylist(),
                       strict=True):
            counts[key] = counts.get(key, 0) + 1
    return max(counts.values(), default=1)


def _empty_required(cell: _Cell) -> list[str]:
    return [k for k in cell.required if not cell.strata.get(k)]


def select_episodes(pools: list[_Pool], spec: SettingSpec, *, heights: list[float] | None,
                    episodes_per_group: int | None, seed: int, include_failed: bool,
                    balance: bool = True) -> tuple[list[dict[str, Any]], int | None]:
    """The chosen episode records (in storage order) and the per-cell count (None without
    ``balance``: every available episode of every cell)."""
    cells = _gather(pools, spec, heights, include_failed)
    error = _missing_error(spec, cells, episodes_per_group if balance else None, pools,
                           include_failed)
    if error is not None:
        raise error
    n = (episodes_per_group or min(c.available for c in cells)) if balance else None
    chosen = [rec for c in cells for rec in _pick(c, c.available if n is None else n, seed)]
    chosen.sort(key=lambda r: (r["_pool"], r["shard"], r["row_offset"]))
    return chosen, n


# ------------------------------------------------------------------------------- writing
def compose(
    setting: int | str | os.PathLike | Mapping[str, Any] | SettingSpec,
    sources: str | os.PathLike | Dataset | Sequence[str | os.PathLike | Dataset],
    out: str | os.PathLike,
    *,
    episodes_per_group: int | None = None,
    seed: int = 0,
    stair_heights: str | Sequence[float] | None = None,
    materialize: bool = False,
    include_failed: bool = False,
    name: str | None = None,
    overwrite: bool = False,
    balance: bool = True,
) -> Dataset:
    """Compose a setting from source pools into ``out`` and return it opened.

    Args:
        setting: a preset number 1-5, a custom spec (mapping, SettingSpec, or a YAML/JSON path).
        sources: one or more pools (paths, URLs or opened Datasets / selections).
        out: the folder to create (local). It is built next to itself and renamed into place,
            so a failure never leaves a partial dataset.
        episodes_per_group: episodes per robot × skill cell; default: the smallest cell.
        seed: selection seed. The same pools and seed give a byte-identical manifest.
        stair_heights: step heights (m) the stair cells draw from, e.g. ``"0.13,0.17"``;
            default: the setting's (the presets use the paper's 0.13 and 0.17).
        materialize: copy the frames into self-contained shards instead of writing a view.
        include_failed: also select unsuccessful episodes.
        name: dataset name (default ``setting-<name>``).
        overwrite: replace an existing dataset at ``out``.
        balance: draw the same number of episodes from every robot × skill cell (the paper's
            settings); False takes every available episode of every cell (an aggregation, e.g.
            DAgger rounds).

    Raises:
        SelectionError: missing data (naming every missing robot × skill and the
            ``locodata collect`` line that produces it), a bad setting or a bad argument.
    """
    spec = resolve_setting(setting)
    heights = spec.stair_heights if stair_heights is None else parse_stair_heights(stair_heights)
    requested = episodes_per_group if episodes_per_group is not None else spec.episodes_per_group
    if requested is not None and requested <= 0:
        raise SelectionError(f"episodes per group must be positive, got {requested}")
    if seed < 0:
        raise SelectionError(f"the seed must be a non-negative integer, got {seed}")
    items = [sources] if isinstance(sources, str | os.PathLike | Dataset) else list(sources)
    if not items:
        raise SelectionError("compose needs at least one source pool (--source)")
    pools: list[_Pool] = []
    for item in items:
        pool = _open_pool(item)
        if all(p.uri != pool.uri for p in pools):
            pools.append(pool)
    out_path = _check_out(out, pools, overwrite)
    features = _common_features(pools)
    robots = _robot_table(pools, spec)
    chosen, n = select_episodes(pools, spec, heights=heights, episodes_per_group=requested,
                                seed=seed, include_failed=include_failed, balance=balance)
    refs, shards, rows = _plan(chosen, pools)
    provenance = Provenance(
        sources=refs,
        tool=f"locodata.compose {__version__}",
        parameters={
            "setting": spec.model_dump(mode="json"),
            "inputs": [p.uri for p in pools],
            "seed": int(seed),
            "episodes_per_group": None if n is None else int(n),
            "stair_heights": heights,
            "include_failed": bool(include_failed),
            "materialized": bool(materialize),
        },
        simulator=_common_simulator(pools),
    )
    meta = {
        "name": name or f"setting-{spec.name}",
        "description": f"locodata setting {spec.name}: {spec.description or spec.summary()}",
        "license": " AND ".join(sorted({p.ds.manifest.license for p in pools})),
        "created": _created(pools),
        "fps": pools[0].ds.manifest.fps,
        "roles": spec.roles(robots),
        "setting": spec.name,
        "provenance": provenance,
    }

    remove_stale_staging(out_path)  # left by a killed compose
    tmp = out_path.parent / f"{staging_prefix(out_path)}{uuid.uuid4().hex[:8]}.compose.tmp"
    try:
        tmp.mkdir(parents=True)
        if materialize:
            _write_materialized(tmp, chosen, rows, pools, features, robots, meta)
        else:
            _write_view(tmp, rows, shards, features, robots, meta)
        _move_into_place(tmp, out_path, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return open_dataset(out_path)


def _created(pools: list[_Pool]) -> str:
    """The newest ``created`` among the sources, so composing again gives the same manifest."""
    def key(text: str) -> tuple[int, Any]:
        with contextlib.suppress(ValueError):
            t = _dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
            return (1, t if t.tzinfo else t.replace(tzinfo=_dt.timezone.utc))
        return (0, text)

    return max((p.ds.manifest.created for p in pools), key=key)


def _check_out(out: str | os.PathLike, pools: list[_Pool], overwrite: bool) -> Path:
    text = os.fspath(out)
    if "://" in text:
        raise SelectionError(f"{text}: compose writes to a local folder (publish it afterwards)")
    path = Path(text).resolve()
    for pool in pools:
        for root in {r for r, _, _ in pool.shard_roots} | {pool.uri}:
            if "://" not in root and (path == Path(root) or Path(root).is_relative_to(path)):
                raise SelectionError(f"{path}: the output would replace its source {root}")
    if path.exists() and not overwrite and not (path.is_dir() and not any(path.iterdir())):
        raise SelectionError(f"{path}: exists already (pass --overwrite to replace it)")
    return path


def _plan(chosen: list[dict[str, Any]], pools: list[_Pool]
          ) -> tuple[list[SourceRef], list[ShardInfo], list[dict[str, Any]]]:
    """Provenance sources, view shards and episode rows (new contiguous episode_index)."""
    source_of: dict[str, int] = {}
    refs: list[SourceRef] = []
    shard_of: dict[tuple[int, str], int] = {}
    shards: list[ShardInfo] = []
    rows: list[dict[str, Any]] = []
    for k, rec in enumerate(chosen):
        pool = pools[rec["_pool"]]
        root, sha, path = pool.shard_roots[rec["shard"]]
        if root not in source_of:
            source_of[root] = len(refs)
            refs.append(SourceRef(uri=root, manifest_sha256=sha))
        si = source_of[root]
        if (si, path) not in shard_of:
            shard_of[(si, path)] = len(shards)
            info = pool.ds.manifest.shards[rec["shard"]]
            shards.append(ShardInfo(path=path, rows=info.rows, bytes=info.bytes,
                                    sha256=info.sha256, source=si))
        via_view = pool.ds.manifest.shards[rec["shard"]].source is not None
        source_episode = rec["extra"].get("source_episode", rec["episode_index"]) if via_view \
            else rec["episode_index"]
        row = {key: v for key, v in rec.items() if not key.startswith("_")}
        row.update(episode_index=k, shard=shard_of[(si, path)],
                   extra={**rec["extra"], "source": si, "source_episode": int(source_episode)})
        rows.append(row)
    return refs, shards, rows


def _write_view(tmp: Path, rows: list[dict[str, Any]], shards: list[ShardInfo],
                features: dict[str, FeatureSpec], robots: dict[str, RobotSpec],
                meta: dict[str, Any]) -> None:
    """Commit a view: its episodes table and manifest through the commit protocol, then stats."""
    write_episodes_and_manifest(tmp, None, episode_rows_to_table(rows), shards, robots=robots,
                                meta=meta, features=features)
    finalize(tmp)


def _write_materialized(tmp: Path, chosen: list[dict[str, Any]], rows: list[dict[str, Any]],
                        pools: list[_Pool], features: dict[str, FeatureSpec],
                        robots: dict[str, RobotSpec], meta: dict[str, Any]) -> None:

    names = list(features)
    with DatasetWriter(
        tmp, fps=meta["fps"], robots=list(robots.values()), features=dict(features),
        name=meta["name"], description=meta["description"], license=meta["license"],
        mode="create", commit_every=1 << 30, provenance=meta["provenance"],
        roles=meta["roles"], setting=meta["setting"], created=meta["created"],
    ) as w:
        wanted: dict[int, list[int]] = {}
        for rec in chosen:
            wanted.setdefault(rec["_pool"], []).append(rec["episode_index"])
        selections = {pi: pools[pi].ds.select(episodes=ids) for pi, ids in wanted.items()}
        for rec, row in zip(chosen, rows, strict=True):  # storage order: each shard read once
            arrays = selections[rec["_pool"]].episode(rec["episode_index"], names + ["terminated"])
            w.begin_episode(robot_id=row["robot_id"], terrain=TerrainSpec.parse(row["terrain"]),
                            skill=row["skill"], expert=row["expert"], command=row["command"],
                            seed=row["seed"], perturbation=row["perturbation"], extra=row["extra"])
            w.add_steps(**{k: arrays[k] for k in names})
            w.end_episode(success=row["success"], termination=row["termination"],
                          terminated=bool(arrays["terminated"][-1]))
    for p in pools:
        p.ds.release()


def _move_into_place(tmp: Path, out: Path, overwrite: bool) -> None:


    if out.is_dir() and not out.is_symlink() and not any(out.iterdir()):
        out.rmdir()
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise SelectionError(f"{out}: exists already (pass --overwrite to replace it)")
    replace_dir(tmp, out)


__all__ = ["compose", "select_episodes"]
