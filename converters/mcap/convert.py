"""MCAP and ROS 2 converters: locodata datasets to MCAP files and back.

Export writes **one MCAP file per episode** (``out/episode_NNNNNN.mcap``, zstd chunks, summary
section with chunk/message/metadata indexes) in one of two profiles:

- ``json``: JSON-schema channels that Foxglove opens directly (joint states, IMU, command,
  action, ``foxglove.FrameTransform``/``foxglove.PoseInFrame`` base pose);
- ``ros2``: standard ROS 2 messages (``sensor_msgs/msg/JointState``, ``sensor_msgs/msg/Imu``,
  ``geometry_msgs/msg/Twist`` …) in CDR, as rosbag2 writes them.

Import reads our own exports back losslessly (arrays bit-equal, metadata equal), or a
rosbag2 recording from a real robot through a topic-mapping file (see
:mod:`locodata.converters.mcap.mapping`), resampled to the control rate.

Example:
    >>> from locodata.converters.mcap.convert import to_mcap, from_mcap
    >>> files = to_mcap("pool/", "pool-mcap/", profile="ros2")        # doctest: +SKIP
    >>> ds = from_mcap("pool-mcap/", "pool-again/")                     # doctest: +SKIP
    >>> ds = from_mcap("go1_run.mcap", "go1-real/", mapping="go1.yaml")  # doctest: +SKIP
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from locodata.converters.mcap.common import (
    McapConversionError,
    mcap_files,
    require_mcap,
)
from locodata.converters.mcap.exporter import export_mcap
from locodata.converters.mcap.importer import (
    is_locodata_export,
    open_episode_file,
    read_episode,
    read_metadata,
)
from locodata.converters.mcap.mapping import load_mapping
from locodata.converters.mcap.rosbag import resample
from locodata.converters.staging import check_target, staged_output
from locodata.dataset.commit import write_manifest
from locodata.dataset.opener import open_dataset
from locodata.dataset.reader import Dataset
from locodata.dataset.writer import DatasetWriter
from locodata.errors import LocoDataError
from locodata.format.card import render_card
from locodata.format.features import REQUIRED_FEATURES
from locodata.format.files import CARD_NAME, MANIFEST_NAME, atomic_write_bytes
from locodata.format.manifest import load_manifest
from locodata.format.models import FeatureSpec, Manifest, Provenance, RobotSpec
from locodata.version import __version__

__all__ = ["from_mcap", "to_mcap"]


def to_mcap(
    src: str | os.PathLike | Dataset,
    out: str | os.PathLike,
    *,
    profile: str = "json",
    overwrite: bool = False,
) -> list[Path]:
    """Export a dataset (or a selection of it) as one MCAP file per episode.

    Args:
        src: dataset path/URL or an opened (possibly selected) :class:`~locodata.Dataset`.
        out: output folder; must not exist or be empty unless ``overwrite``.
        profile: ``json`` (Foxglove JSON schemas) or ``ros2`` (ROS 2 messages in CDR).
        overwrite: replace an existing non-empty ``out`` (only once the export succeeded).

    Returns:
        The written files, ``out/episode_NNNNNN.mcap`` by source episode index.

    Example:
        >>> to_mcap("pool/", "pool-mcap/", profile="ros2")[0].name   # doctest: +SKIP
        'episode_000000.mcap'
    """
    return sorted(export_mcap(src, out, profile=profile, overwrite=overwrite))


def from_mcap(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    mapping: str | os.PathLike | dict[str, Any] | None = None,
    fps: float = 50.0,
    overwrite: bool = False,
) -> Dataset:
    """Import MCAP files into a new locodata dataset at ``out``.

    Args:
        src: one ``.mcap`` file or a folder of them (each file is one episode).
        out: dataset folder to create; must not exist or be empty unless ``overwrite``.
        mapping: ``None`` for files written by :func:`to_mcap` (lossless; their own fps is
            used), or a topic-mapping file/dict for rosbag2 recordings of a real robot.
        fps: control rate to resample foreign recordings to (ignored for our own files).
        overwrite: replace an existing non-empty ``out`` once the import succeeded.

    Returns:
        The new dataset, opened.

    Raises:
        McapConversionError: truncated/corrupt files, missing topics or channels, wrong
            shapes, non-monotonic time, a bad mapping. Nothing is written at ``out`` then.
    """
    require_mcap()
    files = mcap_files(src)
    out_path = Path(out)
    check_target(out_path, overwrite=overwrite)
    if mapping is None:
        _import_exports(files, out_path, overwrite)
    else:
        if not fps > 0:
            raise McapConversionError(f"fps must be positive, got {fps}")
        _import_recordings(files, mapping, float(fps), out_path, overwrite)
    return open_dataset(out_path)


def _import_exports(files: list[Path], out: Path, overwrite: bool) -> None:

    episodes = []
    for path in files:
        meta = read_metadata(path)
        if not is_locodata_export(meta):
            raise McapConversionError(
                f"{path}: not a locodata MCAP export (no 'locodata.episode' metadata); "
                "pass mapping=<topic-mapping file> to import a rosbag2 recording"
            )
        episodes.append(open_episode_file(path, meta))
    first = episodes[0]
    for ep in episodes[1:]:
        if ep.export_id != first.export_id:
            raise McapConversionError(
                f"{ep.path}: comes from a different export than {first.path.name} "
                "(import one export at a time)"
            )
    episodes.sort(key=lambda e: int(e.record["episode_index"]))
    seen: dict[int, Path] = {}
    for ep in episodes:
        idx = int(ep.record["episode_index"])
        if idx in seen:
            raise McapConversionError(f"{ep.path}: episode {idx} also in {seen[idx].name}")
        seen[idx] = ep.path
    m = first.manifest
    robots = {rid: RobotSpec.model_validate(v) for rid, v in m["robots"].items()}
    for ep in episodes:
        if robots.get(ep.record["robot_id"]) != ep.robot:
            raise McapConversionError(
                f"{ep.path}: robot record '{ep.robot.id}' differs from the dataset's robot "
                f"'{ep.record['robot_id']}'"
            )
    features = {k: FeatureSpec.model_validate(v) for k, v in m["features"].items()}
    provenance = Provenance.model_validate(m["provenance"]) if m.get("provenance") else None
    with staged_output(out, overwrite=overwrite) as tmp:
        with DatasetWriter(
            tmp, fps=float(m["fps"]), robots=list(robots.values()), features=features,
            name=m["name"], description=m.get("description", ""),
            license=m.get("license", "CC-BY-4.0"), provenance=provenance,
            extra=m.get("extra") or {}, commit_every=64,
        ) as writer:
            for ep in episodes:
                arrays = read_episode(ep)
                rec = ep.record
                try:
                    writer.begin_episode(
                        robot_id=rec["robot_id"], terrain=rec["terrain"], skill=rec["skill"],
                        expert=rec["expert"], command=rec["command"], seed=rec["seed"],
                        perturbation=rec["perturbation"], extra=rec["extra"],
                    )
                    writer.add_steps(**arrays)
                    writer.end_episode(success=rec["success"], termination=rec["termination"],
                                       terminated=rec.get("terminated"))
                except LocoDataError as exc:
                    writer.abort_episode()
                    raise McapConversionError(f"{ep.path}: {exc}") from None
        _restore_manifest_fields(tmp, m)


def _restore_manifest_fields(root: Path, source: dict[str, Any]) -> None:
    """Put back what DatasetWriter sets itself: creation time, roles and setting."""

    manifest = load_manifest(root / MANIFEST_NAME)
    body = manifest.model_dump(mode="json")
    body.update(created=source["created"], roles=source.get("roles"),
                setting=source.get("setting"))
    manifest = Manifest.model_validate(body)
    write_manifest(root, manifest)
    atomic_write_bytes(root / CARD_NAME,
                       render_card(manifest, open_dataset(root).episodes).encode())


def _import_recordings(
    files: list[Path], mapping: Any, fps: float, out: Path, overwrite: bool
) -> None:

    tm = load_mapping(mapping)
    optional = [f for f in tm.features if f not in REQUIRED_FEATURES]
    ep = tm.episode
    provenance = Provenance(
        tool=f"locodata {__version__} converters.mcap.from_mcap",
        parameters={"mapping": tm.as_dict(), "fps": fps, "files": [p.name for p in files]},
    )
    with staged_output(out, overwrite=overwrite) as tmp:
        with DatasetWriter(
            tmp, fps=fps, robots=[tm.robot], features=optional,
            name=tm.dataset.get("name", out.name),
            description=tm.dataset.get("description", "imported from rosbag2 MCAP recordings"),
            license=tm.dataset.get("license", "CC-BY-4.0"), provenance=provenance,
        ) as writer:
            for path in files:
                rec = resample(path, tm, fps)
                try:
                    writer.begin_episode(
                        robot_id=tm.robot.id, terrain=ep.get("terrain", "flat"),
                        skill=ep.get("skill"), expert=str(ep.get("expert", "rosbag2")),
                        command=rec.arrays["command"][0],
                        extra={"source": path.name, "start_time_ns": rec.start_ns},
                    )
                    writer.add_steps(**rec.arrays)
                    writer.end_episode(success=bool(ep.get("success", True)),
                                       termination=str(ep.get("termination", "time_limit")))
                except LocoDataError as exc:
                    writer.abort_episode()
                    raise McapConversionError(f"{path}: {exc}") from None
