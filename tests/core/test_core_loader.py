"""Loader padding and masks in all three modes, exact values, layouts, global normalisation,
determinism and distributed shares.

The tagged dataset has a scalar feature ``tag = episode_index * 1000 + frame_index``; a layout
that appends it to groq57 lets every test recover which frame each batch position holds.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from core_helpers import TAG, episode_arrays

import locodata
from locodata.errors import SelectionError
from locodata.format.layouts import Layout, Term, get_layout

LENGTHS = [1, 2, 3, 5, 17, 40, 8, 23, 2, 31, 12, 6, 9, 1, 14]
ROBOTS = ("go1", "b2", "a1")
TAGGED = Layout("groq57+tag", tuple(get_layout("groq57").terms) + (Term("tag"),))


@pytest.fixture(scope="module")
def tagged(tmp_path_factory):
    root = tmp_path_factory.mktemp("tagged") / "ds"
    with locodata.DatasetWriter(root, robots=ROBOTS, features={"tag": TAG}, commit_every=4,
                                shard_size_mb=0.004) as w:
        for i, length in enumerate(LENGTHS):
            w.begin_episode(robot_id=ROBOTS[i % 3], terrain="flat", seed=i)
            w.add_steps(**episode_arrays(i, length, w.features, tag_base=1000.0 * i))
            w.end_episode(success=i % 4 != 0)
    ds = locodata.open(root)
    assert len(ds.manifest.shards) > 1  # episodes come from several shards
    return ds


@pytest.fixture(scope="module")
def raw(tagged):
    return {int(i): tagged.episode(int(i)) for i in tagged.episode_indices}


def expected_obs(raw, ep: int, f: int) -> np.ndarray:
    """groq57 + tag for frame f of episode ep, written out by hand from the raw signals."""
    r = raw[ep]
    zero = np.zeros(12, np.float32)
    return np.concatenate([r["joint_pos"][f], r["joint_vel"][f],
                           r["action"][f - 1] if f >= 1 else zero,
                           r["action"][f - 2] if f >= 2 else zero,
                           r["projected_gravity"][f], r["base_ang_vel"][f], r["command"][f],
                           [r["tag"][f]]])


def decode(batch):
    tag = batch.obs[..., -1]
    return (tag // 1000).astype(int), (tag % 1000).astype(int)


def check_batch(loader, batch, raw) -> list[tuple[int, int]]:
    """Every invariant of one batch; returns the (episode, frame) of its valid positions."""
    B, T, D = batch.obs.shape
    assert batch.action.shape == (B, T, 12) and batch.mask.shape == (B, T)
    assert batch.obs.dtype == np.float32 and batch.mask.dtype == bool
    valid = batch.mask
    assert (batch.lengths == valid.sum(1)).all()
    # padding: zeros and sentinels
    assert not batch.obs[~valid].any() and not batch.action[~valid].any()
    assert (batch.frame_index[~valid] == -1).all() and (batch.robot_index[~valid] == -1).all()
    assert not batch.is_first[~valid].any()
    ep, fr = decode(batch)
    seen = []
    for b, t in zip(*np.nonzero(valid), strict=True):
        e, f = int(ep[b, t]), int(fr[b, t])
        np.testing.assert_array_equal(batch.obs[b, t], expected_obs(raw, e, f))
        np.testing.assert_array_equal(batch.action[b, t], raw[e]["action"][f])
        assert batch.frame_index[b, t] == f
        assert batch.is_first[b, t] == (f == 0)
        assert loader.robot_list[batch.robot_index[b, t]] == ROBOTS[e % 3]
        seen.append((e, f))
    for b in range(B):
        cols = np.nonzero(valid[b])[0]
        if len(cols):
            assert batch.episode_index[b] == ep[b, cols[0]]
            assert batch.robot_ids[b] == ROBOTS[int(ep[b, cols[0]]) % 3]
        else:
            assert batch.episode_index[b] == -1 and batch.robot_ids[b] == ""
    return seen


def all_frames(ds) -> list[tuple[int, int]]:
    return sorted((int(e), f) for e, L in zip(ds.episode_indices, ds.lengths, strict=True)
                  for f in range(int(L)))


def assert_exactly_once(seen, ds):
    counts = Counter(seen)
    assert max(counts.values()) == 1
    assert sorted(counts) == all_frames(ds)


# ---------------------------------------------------------------------------- the modes
@pytest.mark.parametrize("batch_size", [1, 4, 15, 32])
def test_episodes_mode_epoch(tagged, raw, batch_size):
    loader = tagged.loader(layout=TAGGED, batch_size=batch_size, mode="episodes", seed=1)
    seen = []
    batches = list(loader)
    assert len(batches) == len(loader) == -(-len(LENGTHS) // batch_size)
    for batch in batches:
        seen += check_batch(loader, batch, raw)
        # one whole episode per row, from frame 0, padded to the longest in the batch
        assert batch.obs.shape[1] == batch.lengths.max()
        for b in range(len(batch.lengths)):
            L = batch.lengths[b]
            assert batch.mask[b, :L].all() and not batch.mask[b, L:].any()
            assert batch.frame_index[b, :L].tolist() == list(range(L))
            assert L == len(raw[int(batch.episode_index[b])]["tag"])
    assert_exactly_once(seen, tagged)


@pytest.mark.parametrize("window", [1, 4, 7, 50])
def test_windows_mode_epoch(tagged, raw, window):
    loader = tagged.loader(layout=TAGGED, batch_size=6, mode="windows", window=window, seed=2)
    seen = []
    batches = list(loader)
    assert len(batches) == len(loader)
    for batch in batches:
        assert batch.obs.shape[1] == window
        seen += check_batch(loader, batch, raw)
        ep, fr = decode(batch)
        for b in range(len(batch.lengths)):
            L = batch.lengths[b]
            assert batch.mask[b, :L].all() and not batch.mask[b, L:].any()
            assert len(set(ep[b, :L].tolist())) == 1  # a window stays inside one episode
            assert fr[b, 0] % window == 0 and (np.diff(fr[b, :L]) == 1).all()
    assert_exactly_once(seen, tagged)


def test_windows_batch_may_start_before_the_episode(tagged, raw):
    loader = tagged.loader(layout=TAGGED, batch_size=4, mode="episodes")
    lengths = loader.lengths
    rows = np.array([4, 4, 5, 0])  # 17, 17, 40 and 1 frames
    starts = np.array([-3, 10, 30, -2])
    batch = loader.windows_batch(rows, starts, 12)
    check_batch(loader, batch, raw)  # padding zeroed, every valid frame exact
    ep, fr = decode(batch)
    for b, (r, s0) in enumerate(zip(rows, starts, strict=True)):
        frames = s0 + np.arange(12)
        inside = (frames >= 0) & (frames < lengths[r])
        assert (batch.mask[b] == inside).all()
        assert (fr[b][inside] == frames[inside]).all()
        assert batch.is_first[b].tolist() == (frames == 0).tolist()
    assert batch.is_first[0, 3] and batch.is_first[3, 2] and not batch.is_first[1].any()


@pytest.mark.parametrize("batch_size, window", [(3, 5), (4, 16), (15, 2), (40, 9)])
def test_chunks_mode_epoch_is_continuous_per_lane(tagged, raw, batch_size, window):
    loader = tagged.loader(layout=TAGGED, batch_size=batch_size, mode="chunks", window=window,
                           seed=3)
    batches = list(loader)
    assert len(batches) == len(loader)
    seen = []
    lanes = min(batch_size, len(LENGTHS))
    lane_frames: list[list[tuple[int, int]]] = [[] for _ in range(lanes)]
    for batch in batches:
        assert batch.obs.shape[:2] == (lanes, window)
        seen += check_batch(loader, batch, raw)
        ep, fr = decode(batch)
        for b in range(lanes):
            lane_frames[b] += [(int(ep[b, t]), int(fr[b, t]))
                               for t in np.nonzero(batch.mask[b])[0]]
    assert_exactly_once(seen, tagged)
    for frames in lane_frames:  # whole episodes back to back, frames in order
        for (e0, f0), (e1, f1) in zip(frames, frames[1:], strict=False):
            assert (e1 == e0 and f1 == f0 + 1) or (f1 == 0 and f0 == len(raw[e0]["tag"]) - 1)
        assert not frames or frames[0][1] == 0
    # padding only at the end of each lane: once a lane runs out it stays empty
    for b in range(lanes):
        lens = [int(batch.lengths[b]) for batch in batches]
        full = [n == window for n in lens]
        assert full == sorted(full, reverse=True)


def test_paper_sample_draws_whole_episodes(tagged, raw):
    loader = tagged.loader(layout=TAGGED, batch_size=10, seed=4)
    batch = loader.sample()
    assert len(set(batch.episode_index.tolist())) == 10  # without replacement
    check_batch(loader, batch, raw)
    assert batch.obs.shape[1] == batch.lengths.max()
    big = tagged.loader(layout=TAGGED, batch_size=40, seed=4).sample()  # more than there are
    assert len(big.episode_index) == 40
    check_batch(loader, big, raw)


def test_windowed_sample(tagged, raw):
    loader = tagged.loader(layout=TAGGED, batch_size=12, mode="windows", window=6, seed=5)
    batch = loader.sample()
    check_batch(loader, batch, raw)
    for b in range(12):  # a random window inside one episode, as full as the episode allows
        ep = int(batch.episode_index[b])
        assert batch.lengths[b] == min(6, len(raw[ep]["tag"]))


def test_drop_last(tagged):
    loader = tagged.loader(layout=TAGGED, batch_size=4, drop_last=True)
    batches = list(loader)
    assert len(batches) == len(loader) == len(LENGTHS) // 4
    assert all(len(b.lengths) == 4 for b in batches)


# ------------------------------------------------------------------------------- layouts
def test_builtin_layouts_match_layout_compute(tagged):
    """The loader's gathered table against Layout.compute, the reference implementation."""
    for name in ("groq57", "groq57_rel", "groq57_robot", TAGGED):
        for normalize in (False, True):
            loader = tagged.loader(layout=name, batch_size=5, normalize=normalize, seed=6)
            cols = loader.columns
            batch = loader.sample()
            rows = np.array([loader.ds._row(int(e)) for e in batch.episode_index])
            T = batch.obs.shape[1]
            t = np.arange(T)
            valid = t[None] < loader.lengths[rows][:, None]
            flat = np.where(valid, loader.starts[rows][:, None] + t, -1)
            ref = loader.layout.compute(cols, flat, np.broadcast_to(t, flat.shape),
                                        np.where(valid, loader.episode_robot[rows][:, None], 0),
                                        loader.robot_specs, loader.features, loader.norm)
            np.testing.assert_allclose(batch.obs, ref, rtol=1e-5, atol=1e-5, err_msg=str(name))


@pytest.mark.parametrize("mode, window", [("windows", 4), ("windows", 7), ("chunks", 5),
                                          ("chunks", 1), ("episodes", None)])
@pytest.mark.parametrize("layout", ["groq57", "groq57_rel", "groq57_robot", Layout(
    "both", (Term("joint_pos"), Term("joint_pos", relative_to_default=True),
             Term("joint_pos", lag=1, relative_to_default=True), Term("action", lag=3),
             Term("command"), Term("action")))])
def test_every_mode_matches_layout_compute_normalised(tagged, mode, window, layout):
    """Same seed, same positions: decode frames from the tagged loader, then compare the
    normalised loader's batches with Layout.compute at exactly those frames."""
    kw = dict(batch_size=4, mode=mode, window=window, seed=13)
    plain = tagged.loader(layout=TAGGED, **kw)
    normed = tagged.loader(layout=layout, normalize=True, **kw)
    row_of = {int(e): i for i, e in enumerate(plain.episode_ids)}
    for p, q in zip(plain, normed, strict=True):
        ep, fr = decode(p)
        rows = np.vectorize(row_of.get)(np.where(p.mask, ep, plain.episode_ids[0]))
        flat = np.where(p.mask, normed.starts[rows] + fr, -1)
        ref = normed.layout.compute(normed.columns, flat, np.where(p.mask, fr, 0),
                                    np.where(p.mask, normed.episode_robot[rows], 0),
                                    normed.robot_specs, normed.features, normed.norm)
        np.testing.assert_allclose(q.obs, ref, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(q.action, p.action)
        np.testing.assert_array_equal(q.mask, p.mask)


def test_relative_layout_subtracts_each_robots_default(tagged, raw):
    loader = tagged.loader(layout="groq57_rel", batch_size=len(LENGTHS), seed=7)
    batch = loader.sample()
    for b in range(len(LENGTHS)):
        e = int(batch.episode_index[b])
        default = np.asarray(locodata.robots.get(ROBOTS[e % 3]).default_joint_pos, np.float32)
        L = batch.lengths[b]
        np.testing.assert_allclose(batch.obs[b, :L, :12], raw[e]["joint_pos"] - default,
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(batch.obs[b, :L, 12:24], raw[e]["joint_vel"])
        assert not batch.obs[b, L:].any()


def test_robot_encoding_layout(tagged):
    loader = tagged.loader(layout="groq57_robot", batch_size=len(LENGTHS), seed=8)
    assert loader.obs_dim == 63
    batch = loader.sample()
    for b in range(len(LENGTHS)):
        spec = locodata.robots.get(batch.robot_ids[b])
        L = batch.lengths[b]
        np.testing.assert_allclose(batch.obs[b, :L, 57:], np.tile(spec.encoding(), (L, 1)),
                                   rtol=1e-6)
        assert not batch.obs[b, L:, 57:].any()


def test_previous_actions_zero_filled_at_episode_start(tagged, raw):
    loader = tagged.loader(layout="groq57", batch_size=len(LENGTHS), seed=9)
    batch = loader.sample()
    for b in range(len(LENGTHS)):
        e, L = int(batch.episode_index[b]), int(batch.lengths[b])
        a = raw[e]["action"]
        assert not batch.obs[b, 0, 24:48].any()
        if L > 1:
            np.testing.assert_array_equal(batch.obs[b, 1, 24:36], a[0])
            assert not batch.obs[b, 1, 36:48].any()
        if L > 2:
            np.testing.assert_array_equal(batch.obs[b, 2:L, 24:36], a[1 : L - 1])
            np.testing.assert_array_equal(batch.obs[b, 2:L, 36:48], a[: L - 2])


def test_custom_layout_and_missing_feature(tagged):
    layout = Layout("mini", (Term("command"), Term("joint_vel", lag=3), Term("tag", lag=1)))
    loader = tagged.loader(layout=layout, batch_size=3, mode="windows", window=4, seed=1)
    assert loader.obs_dim == 3 + 12 + 1
    batch = next(iter(loader))
    assert batch.obs.shape[-1] == 16
    with pytest.raises(SelectionError, match="needs feature 'foot_contact'"):
        tagged.loader(layout=Layout("feet", (Term("foot_contact"),)))
    with pytest.raises(SelectionError, match="unknown layout 'groq99'"):
        tagged.loader(layout="groq99")


# --------------------------------------------------------------------------- normalisation
def test_normalisation_uses_global_stats(tagged, raw):
    stats = tagged.stats
    everything = np.concatenate([raw[e]["joint_pos"] for e in raw])
    np.testing.assert_allclose(stats["global"]["joint_pos"]["mean"], everything.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["global"]["joint_pos"]["std"], everything.std(0), rtol=1e-4)
    per_robot = np.asarray(stats["per_robot"]["go1"]["joint_pos"]["mean"])
    assert not np.allclose(per_robot, stats["global"]["joint_pos"]["mean"])

    loader = tagged.loader(layout="groq57", batch_size=len(LENGTHS), normalize=True, seed=10)
    batch = loader.sample()
    order = ("joint_pos", "joint_vel", "action", "action", "projected_gravity",
             "base_ang_vel", "command")
    mean = np.concatenate([stats["global"][f]["mean"] for f in order])
    std = np.maximum(np.concatenate([stats["global"][f]["std"] for f in order]), 1e-6)
    for b in range(len(LENGTHS)):
        e, L = int(batch.episode_index[b]), int(batch.lengths[b])
        want = (np.stack([expected_obs(raw, e, f)[:57] for f in range(L)]) - mean) / std
        np.testing.assert_allclose(batch.obs[b, :L], want, rtol=1e-4, atol=1e-5)
        assert not batch.obs[b, L:].any()  # padding stays zero after normalisation
        np.testing.assert_array_equal(batch.action[b, :L], raw[e]["action"])  # labels raw


def test_normalisation_with_given_stats(tagged, raw):
    import copy

    stats = copy.deepcopy(tagged.stats)
    for entry in stats["global"].values():
        entry["mean"] = [1.0] * len(entry["mean"])
        entry["std"] = [2.0] * len(entry["std"])
    loader = tagged.loader(layout="groq57", batch_size=3, normalize=True, stats=stats, seed=11)
    batch = loader.sample()
    e, L = int(batch.episode_index[0]), int(batch.lengths[0])
    want = (np.stack([expected_obs(raw, e, f)[:57] for f in range(L)]) - 1.0) / 2.0
    np.testing.assert_allclose(batch.obs[0, :L], want, rtol=1e-5, atol=1e-6)


def test_normalize_without_stats(tmp_path):
    root = tmp_path / "nostats"
    with locodata.DatasetWriter(root, robots=["go1"], compute_stats=False) as w:
        w.begin_episode(robot_id="go1", seed=0)
        w.add_steps(**episode_arrays(0, 5))
        w.end_episode(success=True)
    with pytest.raises(SelectionError, match="normalize=True but the dataset has no stats"):
        locodata.open(root).loader(normalize=True)


# ------------------------------------------------------------------ determinism, sharding
def batches_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a.as_dict().values(), b.as_dict().values(),
                                                    strict=True))


@pytest.mark.parametrize("mode, window", [("episodes", None), ("windows", 5), ("chunks", 4)])
def test_deterministic_given_a_seed(tagged, mode, window):
    def run(seed):
        loader = tagged.loader(layout=TAGGED, batch_size=4, mode=mode, window=window, seed=seed)
        return [loader.sample() for _ in range(2)] + list(loader) + list(loader)

    first, again, other = run(0), run(0), run(1)
    assert len(first) == len(again)
    assert all(batches_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not all(batches_equal(a, b) for a, b in zip(first, other, strict=False))


def test_epochs_reshuffle_and_set_epoch(tagged):
    loader = tagged.loader(layout=TAGGED, batch_size=15, seed=0)
    e0 = next(iter(loader)).episode_index.tolist()
    e1 = next(iter(loader)).episode_index.tolist()
    assert sorted(e0) == sorted(e1) and e0 != e1
    loader.sample()  # sampling does not move the epoch counter
    loader.set_epoch(1)
    assert next(iter(loader)).episode_index.tolist() == e1
    fixed = tagged.loader(layout=TAGGED, batch_size=15, shuffle=False)
    assert next(iter(fixed)).episode_index.tolist() == tagged.episode_indices.tolist()


@pytest.mark.parametrize("world_size", [2, 3, 4])
def test_rank_shares_are_disjoint_and_cover_everything(tagged, raw, world_size):
    shares = []
    for rank in range(world_size):
        loader = tagged.loader(layout=TAGGED, batch_size=3, mode="chunks", window=5, seed=12,
                               rank=rank, world_size=world_size)
        seen = [fe for batch in loader for fe in check_batch(loader, batch, raw)]
        mine = set(loader.episode_ids.tolist())
        assert {e for e, _ in seen} == mine
        assert len(seen) == len(set(seen)) == int(loader.lengths.sum())
        shares.append(mine)
    assert sum(len(s) for s in shares) == len(LENGTHS)
    assert set().union(*shares) == set(tagged.episode_indices.tolist())
    with pytest.raises(SelectionError, match="rank 3 is outside world_size 3"):
        tagged.loader(rank=3, world_size=3)


def test_selection_loader(tagged, raw):
    sub = tagged.select(robot="b2")
    loader = sub.loader(layout=TAGGED, batch_size=8)
    seen = [fe for batch in loader for fe in check_batch(loader, batch, raw)]
    assert {e % 3 for e, _ in seen} == {1}
    assert_exactly_once(seen, sub)
    with pytest.raises(SelectionError, match="the selection has no episodes"):
        tagged.select(robot="x30").loader()


def test_argument_errors(tagged):
    with pytest.raises(SelectionError, match="unknown loader mode 'random'"):
        tagged.loader(mode="random")
    with pytest.raises(SelectionError, match="mode 'chunks' needs a positive window"):
        tagged.loader(mode="chunks")
    with pytest.raises(SelectionError, match="batch_size must be positive"):
        tagged.loader(batch_size=0)
    with pytest.raises(SelectionError, match="no action feature 'action_applied'"):
        tagged.loader(action_feature="action_applied")


def test_to_torch(tagged):
    import torch
    batch = tagged.loader(batch_size=3, seed=0).sample()
    t = batch.to_torch()
    assert t["obs"].dtype == torch.float32 and tuple(t["obs"].shape) == batch.obs.shape
    assert t["mask"].dtype == torch.bool and isinstance(t["robot_ids"], list)
    assert torch.equal(t["obs"], torch.from_numpy(batch.obs))


@pytest.mark.parametrize("normalize", [False, True])
def test_gather_of_arbitrary_frames(tagged, normalize):
    """Loader.gather with unordered frames and padding holes (not the batch fast path)."""
    for layout in ("groq57", "groq57_rel", "groq57_robot"):
        loader = tagged.loader(layout=layout, normalize=normalize)
        rng = np.random.default_rng(14)
        flat = rng.integers(-1, loader.num_frames, (6, 11))
        ep = np.searchsorted(loader.starts, np.maximum(flat, 0), side="right") - 1
        frame = np.where(flat >= 0, np.maximum(flat, 0) - loader.starts[ep], 0)
        robot = np.where(flat >= 0, loader.episode_robot[ep], -1)
        obs, act = loader.gather(flat, frame, robot)
        ref = loader.layout.compute(loader.columns, flat, frame, np.maximum(robot, 0),
                                    loader.robot_specs, loader.features, loader.norm)
        np.testing.assert_allclose(obs, ref, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(act[flat >= 0], loader.columns["action"][flat[flat >= 0]])
        assert not act[flat < 0].any()


def test_normalised_input_that_never_varies_is_exactly_zero(tmp_path):
    """The robot encoding of a one-robot dataset has std at the floor: normalised, it must be 0
    (what the deployed step feeds), not float32 rounding times 1e6."""
    from locodata.dataset.synthetic import make_synthetic_dataset

    ds = make_synthetic_dataset(tmp_path / "one", robots=["go1"], terrains=["flat"],
                                episodes_per_group=2, length=(20, 30), seed=0)
    loader = locodata.Loader(ds, layout="groq57_robot", batch_size=2, normalize=True,
                             shuffle=False)
    obs = loader.episodes_batch(np.arange(2)).obs
    enc = [c for c, n in enumerate(loader.layout.names(ds.features)) if "robot" in n]
    assert enc and np.all(obs[:, :, enc] == 0.0)
