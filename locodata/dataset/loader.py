"""Padded batches with masks, in any observation layout, for any trainer.

Three sampling modes:

- ``episodes`` (the paper): B whole trajectories padded to the longest in the batch.
- ``windows``: fixed windows of T frames cut from the episodes (non-overlapping, shuffled);
  ``is_first`` marks frames where an episode starts, for models with state.
- ``chunks`` (truncated BPTT): B lanes, each a sequence of whole episodes; batch k holds
  frames ``[kT, (k+1)T)`` of every lane, so a recurrent trainer carries its state from one
  batch to the next and resets it where ``is_first`` is true.

For custom sampling, :meth:`Loader.episodes_batch` and :meth:`Loader.windows_batch` build a
batch from chosen episodes (and window starts, which may lie before an episode's start to leave
room for a recurrent model's burn-in; those frames are masked padding).

Everything is deterministic given ``seed``; ``rank``/``world_size`` give each process of a
distributed job a disjoint share of the episodes.

On construction the loader reads the features its layout needs once and lays the layout's
observation out as one float32 table, a row per frame: every term normalised, lagged terms
holding the frames before (the "before start" value before an episode starts), the robot
encoding, and an all-zero padding row at the end; the action labels stay raw beside it. A
batch is then one ``take`` of whole rows, with no per-frame Python work. Memory:
``loader.nbytes()`` (the observation's width plus the action's, per frame).

Example:
    >>> loader = locodata.open("pool/").loader(layout="groq57", batch_size=400)  # doctest: +SKIP
    >>> batch = loader.sample()                                                 # doctest: +SKIP
    >>> batch.obs.shape, batch.mask.shape                                       # doctest: +SKIP
    ((400, 1000, 57), (400, 1000))
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from locodata.dataset.batch import Batch, put_scaled
from locodata.dataset.stats import inverse_std, layout_normalization
from locodata.errors import SelectionError
from locodata.format.layouts import ROBOT_ENCODING, Layout, get_layout

if TYPE_CHECKING:
    from locodata.dataset.reader import Dataset

Mode = Literal["episodes", "windows", "chunks"]

#: Rows normalised at a time while the table is built.
_FILL_CHUNK_ROWS = 1 << 16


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
        try:
            self.layout.widths(ds.features)
        except SelectionError as exc:
            raise SelectionError(f"{ds.uri}: {exc}") from None
        if action_feature not in ds.features:
            raise SelectionError(f"{ds.uri}: no action feature '{action_feature}'")
        order = np.random.default_rng([seed, 7]).permutation(len(ds.episodes))
        mine = np.sort(order[rank::world_size])
        ds = ds.select(episodes=ds.episode_indices[mine]) if world_size > 1 else ds
        if ds.num_episodes == 0:
            raise SelectionError(f"{ds.uri}: the selection has no episodes")
        self.ds = ds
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
            self._stats_where = f"{ds.uri}/stats.json" if stats is None else "the given stats"
            try:
                self.norm = layout_normalization(self.layout, st)
            except SelectionError as exc:
                raise SelectionError(f"{self._stats_where}: {exc}") from None
        self._samples = 0
        self._raw_columns: dict[str, np.ndarray] | None = None
        self._build_table(ds)
        ds.release()

    # ------------------------------------------------------------------------ frame table
    def _build_table(self, ds: Dataset) -> None:
        """Read the layout's features into one table laid out as the observation.

        The table holds one block per (feature, relative_to_default) the layout reads. A block
        that a current-frame term reads is stored in that term's observation columns; the
        action label has an array of its own, and blocks read only by lagged terms another.
        When normalising, every block but the label's is stored normalised with the global
        stats; the label stays raw so labels stay exact. :meth:`_materialize` then fills the
        lagged terms and the robot encoding, so each row is its frame's whole observation.
        Row ``n`` is the padding row (zeros).
        """
        widths = self.layout.widths(self.features)
        term_keys: list[tuple[str, bool] | None] = []
        # key -> (array, column, width); arrays: 0 the observation, 1 the labels, 2 the rest
        blocks: dict[tuple[str, bool], tuple[int, int, int]] = {}
        label_key = (self.action_feature, False)
        out_col = 0
        for t, w in zip(self.layout.terms, widths, strict=True):
            key = None if t.feature == ROBOT_ENCODING else (t.stored, t.relative_to_default)
            term_keys.append(key)
            if key is not None and t.lag == 0 and key != label_key and key not in blocks:
                blocks[key] = (0, out_col, w)  # stored where the observation reads it
            out_col += w
        blocks.setdefault(label_key, (1, 0, self.action_dim))
        aux = 0
        for key, w in zip(term_keys, widths, strict=True):
            if key is not None and key not in blocks:
                blocks[key] = (2, aux, w)
                aux += w
        n = int(self.lengths.sum())
        arrays = [np.zeros((n + 1, out_col), np.float32),
                  np.zeros((n + 1, self.action_dim), np.float32),
                  np.zeros((n + 1, aux), np.float32)]
        # what lagged terms read before an episode starts, per array
        before = [np.zeros(a.shape[1], np.float32) for a in arrays]

        def view(key: tuple[str, bool], rows: slice = slice(0, n)) -> np.ndarray:
            i, col, w = blocks[key]
            cols = slice(col, col + w) if self.features[key[0]].shape else col
            return arrays[i][rows, cols]

        homes: dict[str, tuple[str, bool]] = {}
        for key in blocks:
            homes.setdefault(key[0], key)
        self.starts = ds.fill_columns({f: view(k) for f, k in homes.items()})
        if any(k[1] for k in blocks):
            default = np.array([r.default_joint_pos for r in self.robot_specs], np.float32)
            row_robot = np.repeat(self.episode_robot, self.lengths)
        # per block: (mean, 1/std) of the first term reading it (lagged terms share their stats)
        norms: dict[tuple[str, bool], tuple[np.ndarray, np.ndarray]] = {}
        self._enc = np.zeros((len(self.robot_specs) + 1, 0), np.float32)
        self._enc_col = 0
        copies: list[tuple[int, int, int, int]] = []  # (lag, obs column, table column, width)
        out_col = 0
        for t, w, key in zip(self.layout.terms, widths, term_keys, strict=True):
            mean, std = self.norm[t.label] if self.norm is not None else (0.0, 1.0)
            if np.size(mean) not in (1, w):
                raise SelectionError(f"{self._stats_where}: the entry for layout term"
                                     f" '{t.label}' has {np.size(mean)} values, the term has {w}")
            mean = np.broadcast_to(np.asarray(mean, np.float32), (w,))
            inv = np.broadcast_to(inverse_std(std), (w,))
            if key is None:  # constant per robot: gathered normalised, last row = padding
                self._enc = np.zeros((len(self.robot_specs) + 1, w), np.float32)
                self._enc[:-1] = (np.array([r.encoding() for r in self.robot_specs]) - mean) * inv
                self._enc_col = out_col
            else:
                norms.setdefault(key, (mean, inv))
                copies.append((t.lag, out_col, blocks[key], w))
            out_col += w
        for key in blocks:  # every variant starts from the raw values of its feature
            if homes[key[0]] != key:
                view(key)[...] = view(homes[key[0]])
        for key in blocks:
            stored = norms.get(key) if self.norm is not None and key != label_key else None
            for lo in range(0, n, _FILL_CHUNK_ROWS):
                rows = slice(lo, min(n, lo + _FILL_CHUNK_ROWS))
                block = view(key, rows)
                if key[1]:
                    block -= default[row_robot[rows]]
                if stored is not None:
                    mean, inv = stored if block.ndim > 1 else (stored[0][0], stored[1][0])
                    block -= mean
                    block *= inv
            if stored is not None:  # a raw zero before an episode starts, normalised
                i, col, w = blocks[key]
                before[i][col : col + w] = -stored[0] * stored[1]
        self._materialize(arrays, n, copies, before, norms.get(label_key))

    def _materialize(self, arrays: list[np.ndarray], n: int, copies: list[tuple],
                     before: list[np.ndarray],
                     label_norm: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Complete each row's observation in place: the lagged terms (a row's lag-``k``
        columns hold the frame ``k`` before it in its episode, the "before start" value before
        an episode starts), terms read from the other arrays (those from the raw labels
        normalised), and the robot encoding. A batch is then one ``take`` of whole rows; row
        ``n`` stays the padding (zeros)."""
        obs = arrays[0]
        frame = np.arange(n) - np.repeat(self.starts[:-1], self.lengths)
        for lag, oc, (i, tc, _), w in copies:
            if lag == 0 and i == 0 and oc == tc:
                continue  # the block is stored in the term's own columns
            norm = None
            if i == 1 and self.norm is not None and label_norm is not None:
                mean, inv = label_norm
                norm = (inv.astype(np.float32), (-mean * inv).astype(np.float32))
            dst = obs[:n, oc : oc + w]
            put_scaled(dst[lag:], arrays[i][: n - lag, tc : tc + w], norm)
            early = np.nonzero(frame < lag)[0]
            if len(early):
                value = before[i][tc : tc + w]
                dst[early] = value if norm is None else value * norm[0] + norm[1]
        if self._enc.shape[1]:
            w = self._enc.shape[1]
            obs[:n, self._enc_col : self._enc_col + w] = self._enc[
                np.repeat(self.episode_robot, self.lengths)]
        self._obs_table, self._label_table, self._pad_row = obs, arrays[1], n

    def gather(self, flat_idx: np.ndarray, frame: np.ndarray, robot_rows: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """Observations ``[B, T, D]`` and actions ``[B, T, A]`` for flat frame indices: one
        ``take`` of whole rows of the materialised observation table (lagged terms and robot
        encodings are already in each row).

        Args:
            flat_idx: ``[B, T]`` rows of the frame table (``< 0`` = padding, gives zeros).
            frame: ``[B, T]`` frame index within the episode (each row knows its own; kept for
                callers that pass it).
            robot_rows: ``[B, T]`` index into ``robot_list`` (likewise already in the rows).
        """
        rows = np.where(flat_idx >= 0, flat_idx, self._pad_row)
        obs = np.take(self._obs_table, rows, axis=0)
        act = np.take(self._label_table, rows, axis=0)
        return obs, act

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The raw (untransformed) features the layout reads, flat ``[N, w]`` (read on demand)."""
        if self._raw_columns is None:
            needed = list(dict.fromkeys(self.layout.features + [self.action_feature]))
            self._raw_columns, _ = self.ds.columns(needed)
            self.ds.release()
        return self._raw_columns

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
        """Bytes of the frame table held in memory."""
        return int(self._obs_table.nbytes + self._label_table.nbytes)

    def set_epoch(self, epoch: int) -> None:
        """Make the next iteration epoch ``epoch`` (e.g. to resume a run)."""
        self._epoch = int(epoch)

    # ---------------------------------------------------------------------------- batches
    def _batch(self, flat_idx: np.ndarray, frame: np.ndarray, ep_row: np.ndarray) -> Batch:
        valid = flat_idx >= 0
        robot_rows = np.where(valid, self.episode_robot[np.maximum(ep_row, 0)], -1)
        obs, act = self.gather(flat_idx, frame, robot_rows)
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
        rng = rng or np.random.default_rng([self.seed, 3, self._samples])
        self._samples += 1
        n = len(self.lengths)
        rows = rng.choice(n, size=self.batch_size, replace=self.batch_size > n)
        if self.mode == "episodes":
            return self.episodes_batch(rows)
        highs = np.maximum(1, self.lengths[rows] - self.window + 1)
        return self._windows(rows, rng.integers(0, highs).astype(np.int64))

    def _windows(self, rows: np.ndarray, starts: np.ndarray) -> Batch:
        return self.windows_batch(rows, starts, self.window)

    def windows_batch(self, rows: np.ndarray, starts: np.ndarray, length: int) -> Batch:
        """Windows of ``length`` frames: row ``i`` holds frames ``starts[i] ..`` of episode
        ``rows[i]`` (a row of the selection). Frames outside the episode — past its end, or
        before its start for a negative ``starts[i]`` (room for a recurrent model's burn-in) —
        are masked padding; ``is_first`` marks the episode's frame 0 wherever it falls."""
        rows = np.asarray(rows, np.int64)
        frame = np.asarray(starts, np.int64)[:, None] + np.arange(int(length))[None, :]
        valid = (frame >= 0) & (frame < self.lengths[rows][:, None])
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
            counts = -(-self.lengths[order] // T)
            rows = np.repeat(order, counts)
            first = np.repeat(np.cumsum(counts) - counts, counts)
            starts = (np.arange(len(rows)) - first) * T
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

    def __len__(self) -> int:  # batches per epoch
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
