"""Padded batches with masks, in any observation layout, for any trainer.

Three sampling modes:

- ``episodes`` (the paper): B whole trajectories padded to the longest in the batch.
- ``windows``: fixed windows of T frames cut from the episodes (non-overlapping, shuffled);
  ``is_first`` marks frames where an episode starts, for models with state.
- ``chunks`` (truncated BPTT): B lanes, each a sequence of whole episodes; batch k holds
  frames ``[kT, (k+1)T)`` of every lane, so a recurrent trainer carries its state from one
  batch to the next and resets it where ``is_first`` is true.

Everything is deterministic given ``seed``; ``rank``/``world_size`` give each process of a
distributed job a disjoint share of the episodes.

Example:
    >>> loader = locodata.open("pool/").loader(layout="groq57", batch_size=400)  # doctest: +SKIP
    >>> batch = loader.sample()                                                 # doctest: +SKIP
    >>> batch.obs.shape, batch.mask.shape                                       # doctest: +SKIP
    ((400, 1000, 57), (400, 1000))
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from locodata.errors import SelectionError
from locodata.layouts import Layout, get_layout
from locodata.stats import layout_normalization

if TYPE_CHECKING:
    from locodata.reader import Dataset

Mode = Literal["episodes", "windows", "chunks"]


@dataclass
class Batch:
    """One padded batch. Padding entries have ``mask == False`` and zero obs/action."""

    obs: np.ndarray  # [B, T, D] float32
    action: np.ndarray  # [B, T, A] float32
    mask: np.ndarray  # [B, T] bool
    is_first: np.ndarray  # [B, T] bool: frame 0 of an episode (reset recurrent state here)
    frame_index: np.ndarray  # [B, T] int64 (-1 on padding)
    lengths: np.ndarray  # [B] valid steps per row
    episode_index: np.ndarray  # [B] episode of the row's first valid step (-1 if none)
    robot_ids: np.ndarray  # [B] object: robot of the row's first valid step ("" if none)
    robot_index: np.ndarray  # [B, T] int64 index into loader.robot_list (-1 on padding)

    @property
    def num_frames(self) -> int:
        return int(self.mask.sum())

    def to_torch(self, device: Any = None) -> dict[str, Any]:
        """The arrays as torch tensors (imports torch lazily; ``robot_ids`` stays a list)."""
        from locodata.errors import require

        torch = require("torch", "bc")
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if v.dtype == object else torch.from_numpy(v).to(device)
        return out

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Loader:
    """Batches from a Dataset (see the module docstring for the modes).

    Args:
        ds: an opened Dataset or selection.
        layout: observation layout name or :class:`Layout`.
        batch_size: B.
        mode: ``episodes``, ``windows`` or ``chunks``.
        window: T for ``windows`` and ``chunks``.
        seed: shuffling seed (same seed, same batches).
        normalize: normalise observations with the global stats (``stats`` or the dataset's).
        stats: a stats.json-like dict to normalise with (e.g. the training set's).
        shuffle: shuffle episode order each epoch.
        drop_last: drop a final partial batch in ``episodes``/``windows`` mode.
        rank, world_size: take only this rank's share of the episodes.
        action_feature: the feature used as the action label.
    """

    def __init__(
        self,
        ds: Dataset,
        *,
        layout: str | Layout = "groq57",
        batch_size: int = 400,
        mode: Mode = "episodes",
        window: int | None = None,
        seed: int = 0,
        normalize: bool = False,
        stats: Mapping[str, Any] | None = None,
        shuffle: bool = True,
        drop_last: bool = False,
        rank: int = 0,
        world_size: int = 1,
        action_feature: str = "action",
    ) -> None:
        if mode not in ("episodes", "windows", "chunks"):
            raise SelectionError(f"unknown loader mode '{mode}' (episodes, windows, chunks)")
        if mode != "episodes" and (window is None or window <= 0):
            raise SelectionError(f"mode '{mode}' needs a positive window length")
        if batch_size <= 0:
            raise SelectionError("batch_size must be positive")
        if not 0 <= rank < world_size:
            raise SelectionError(f"rank {rank} is outside world_size {world_size}")
        self.layout = get_layout(layout)
        self.mode = mode
        self.window = window
        self.batch_size = batch_size
        self.seed = seed
        self.shuffle = shuffle
        self.drop_last = drop_last
        self.action_feature = action_feature
        self._epoch = 0
        self.features = ds.features
        self.layout.widths(ds.features)
        if action_feature not in ds.features:
            raise SelectionError(f"{ds.uri}: no action feature '{action_feature}'")
        order = np.random.default_rng([seed, 7]).permutation(len(ds.episodes))
        mine = np.sort(order[rank::world_size])
        ds = ds.select(episodes=ds.episode_indices[mine]) if world_size > 1 else ds
        if ds.num_episodes == 0:
            raise SelectionError(f"{ds.uri}: the selection has no episodes")
        self.ds = ds
        needed = list(dict.fromkeys(self.layout.features + [action_feature]))
        self.columns, self.starts = ds.columns(needed)
        ds.release()
        self.lengths = ds.lengths.astype(np.int64)
        self.episode_ids = ds.episode_indices.astype(np.int64)
        self.robot_list = sorted(set(ds.robot_ids.tolist()))
        self.robot_specs = [ds.robots[r] for r in self.robot_list]
        lookup = {r: i for i, r in enumerate(self.robot_list)}
        self.episode_robot = np.array([lookup[r] for r in ds.robot_ids], np.int64)
        self.norm = None
        if normalize:
            st = stats if stats is not None else ds.stats
            if st is None:
                raise SelectionError(f"{ds.uri}: normalize=True but the dataset has no stats.json")
            self.norm = layout_normalization(self.layout, st)

    # ----------------------------------------------------------------------------- basics
    @property
    def obs_dim(self) -> int:
        return sum(self.layout.widths(self.features))

    @property
    def action_dim(self) -> int:
        return self.features[self.action_feature].width

    @property
    def num_frames(self) -> int:
        return int(self.lengths.sum())

    def nbytes(self) -> int:
        """Bytes of the raw columns held in memory."""
        return int(sum(a.nbytes for a in self.columns.values()))

    # ---------------------------------------------------------------------------- batches
    def _batch(self, flat_idx: np.ndarray, frame: np.ndarray, ep_row: np.ndarray) -> Batch:
        valid = flat_idx >= 0
        robot_rows = np.where(valid, self.episode_robot[np.maximum(ep_row, 0)], -1)
        obs = self.layout.compute(
            self.columns, flat_idx, frame, np.maximum(robot_rows, 0), self.robot_specs,
            self.features, self.norm,
        )
        act = self.columns[self.action_feature][np.maximum(flat_idx, 0)]
        act = np.where(valid[..., None], act, 0.0).astype(np.float32, copy=False)
        first_col = np.argmax(valid, axis=1)
        any_valid = valid.any(axis=1)
        rows = np.arange(len(flat_idx))
        first_ep = np.where(any_valid, ep_row[rows, first_col], -1)
        return Batch(
            obs=obs,
            action=act,
            mask=valid,
            is_first=valid & (frame == 0),
            frame_index=np.where(valid, frame, -1),
            lengths=valid.sum(axis=1).astype(np.int64),
            episode_index=np.where(first_ep >= 0, self.episode_ids[np.maximum(first_ep, 0)], -1),
            robot_ids=np.array(
                [self.robot_list[self.episode_robot[e]] if e >= 0 else "" for e in first_ep],
                dtype=object,
            ),
            robot_index=robot_rows,
        )

    def episodes_batch(self, rows: np.ndarray, max_len: int | None = None) -> Batch:
        """Whole episodes (rows of the selection) padded to the longest (or ``max_len``)."""
        rows = np.asarray(rows, np.int64)
        lens = self.lengths[rows]
        T = int(lens.max()) if max_len is None else int(max_len)
        t = np.arange(T)
        valid = t[None, :] < np.minimum(lens, T)[:, None]
        flat = np.where(valid, self.starts[rows][:, None] + t[None, :], -1)
        frame = np.broadcast_to(t, flat.shape).copy()
        ep_row = np.broadcast_to(rows[:, None], flat.shape).copy()
        return self._batch(flat, frame, ep_row)

    def sample(self, rng: np.random.Generator | None = None) -> Batch:
        """The paper's sampling: B episodes drawn at random (without replacement when possible)."""
        rng = rng or np.random.default_rng([self.seed, self._epoch])
        self._epoch += 1
        n = len(self.lengths)
        rows = rng.choice(n, size=self.batch_size, replace=self.batch_size > n)
        if self.mode == "episodes":
            return self.episodes_batch(rows)
        T = self.window
        starts = np.array(
            [rng.integers(0, max(1, self.lengths[r] - T + 1)) for r in rows], np.int64
        )
        return self._windows(rows, starts)

    def _windows(self, rows: np.ndarray, starts: np.ndarray) -> Batch:
        T = self.window
        t = np.arange(T)
        frame = starts[:, None] + t[None, :]
        valid = frame < self.lengths[rows][:, None]
        flat = np.where(valid, self.starts[rows][:, None] + frame, -1)
        ep_row = np.broadcast_to(rows[:, None], flat.shape).copy()
        return self._batch(flat, frame, ep_row)

    def _order(self, epoch: int) -> np.ndarray:
        n = len(self.lengths)
        if not self.shuffle:
            return np.arange(n)
        return np.random.default_rng([self.seed, 1, epoch]).permutation(n)

    def __iter__(self) -> Iterator[Batch]:
        epoch = self._epoch
        self._epoch += 1
        order = self._order(epoch)
        B = self.batch_size
        if self.mode == "episodes":
            for i in range(0, len(order), B):
                rows = order[i : i + B]
                if len(rows) < B and self.drop_last:
                    break
                yield self.episodes_batch(rows)
        elif self.mode == "windows":
            T = self.window
            rows = np.repeat(order, -(-self.lengths[order] // T))
            starts = np.concatenate([np.arange(0, self.lengths[r], T) for r in order])
            perm = np.random.default_rng([self.seed, 2, epoch]).permutation(len(rows))
            if not self.shuffle:
                perm = np.arange(len(rows))
            rows, starts = rows[perm], starts[perm]
            for i in range(0, len(rows), B):
                if len(rows[i : i + B]) < B and self.drop_last:
                    break
                yield self._windows(rows[i : i + B], starts[i : i + B])
        else:
            yield from self._chunks(order)

    def lanes(self, order: np.ndarray) -> list[list[int]]:
        """Assign episodes to B lanes, longest-processing-time first, keeping ``order`` within."""
        B = min(self.batch_size, len(order))
        totals = np.zeros(B, np.int64)
        lanes: list[list[int]] = [[] for _ in range(B)]
        for r in order:
            k = int(np.argmin(totals))
            lanes[k].append(int(r))
            totals[k] += self.lengths[r]
        return lanes

    def _chunks(self, order: np.ndarray) -> Iterator[Batch]:
        T = self.window
        lanes = self.lanes(order)
        B = len(lanes)
        lane_len = np.array([self.lengths[lane].sum() for lane in lanes], np.int64)
        total = int(lane_len.max())
        flat = np.full((B, total), -1, np.int64)
        frame = np.zeros((B, total), np.int64)
        ep_row = np.full((B, total), -1, np.int64)
        for b, lane in enumerate(lanes):
            pos = 0
            for r in lane:
                L = int(self.lengths[r])
                flat[b, pos : pos + L] = self.starts[r] + np.arange(L)
                frame[b, pos : pos + L] = np.arange(L)
                ep_row[b, pos : pos + L] = r
                pos += L
        for k in range(0, total, T):
            sl = slice(k, k + T)
            f, fr, er = flat[:, sl], frame[:, sl], ep_row[:, sl]
            if f.shape[1] < T:
                pad = T - f.shape[1]
                f = np.pad(f, ((0, 0), (0, pad)), constant_values=-1)
                fr = np.pad(fr, ((0, 0), (0, pad)))
                er = np.pad(er, ((0, 0), (0, pad)), constant_values=-1)
            yield self._batch(f, fr, er)

    def __len__(self) -> int:
        B = self.batch_size
        if self.mode == "episodes":
            n = len(self.lengths)
            return n // B if self.drop_last else -(-n // B)
        if self.mode == "windows":
            n = int((-(-self.lengths // self.window)).sum())
            return n // B if self.drop_last else -(-n // B)
        lanes = self.lanes(self._order(0))
        longest = max(int(self.lengths[lane].sum()) for lane in lanes)
        return -(-longest // self.window)
