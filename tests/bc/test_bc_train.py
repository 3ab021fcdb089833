"""Training: it learns, follows the paper's schedule, resumes exactly and rejects bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from bc_helpers import SMALL_MODEL

import locodata
from locodata.bc import TrainConfig, Trainer, train
from locodata.bc import checkpoint as ck
from locodata.errors import LocoDataError, SelectionError
from locodata.format.layouts import Layout, Term, register_layout


def cfg(ds, out, **kw):
    base = dict(data=str(ds.uri), out=str(out), steps=4, batch=8, warmup=2, model=SMALL_MODEL,
                save_every=2, log_every=1)
    return TrainConfig(**{**base, **kw})


def test_learns_and_beats_the_mean_action_baseline(syn_ds, tmp_path):
    rep = train(cfg(syn_ds, tmp_path / "r", steps=30, batch=16, warmup=5, val_fraction=0.25))
    assert rep.loss_last < rep.loss_first
    assert rep.val_action_mse is not None and rep.val_baseline_mse is not None
    assert rep.val_action_mse < rep.val_baseline_mse / 5, (rep.val_action_mse,
                                                            rep.val_baseline_mse)
    saved = json.loads((tmp_path / "r" / ck.REPORT_NAME).read_text())
    assert saved["val_action_mse"] == pytest.approx(rep.val_action_mse)


def test_run_directory_contents(trained_run):
    names = {p.name for p in trained_run.iterdir()}
    assert {ck.CONFIG_NAME, ck.LAYOUT_NAME, ck.STATS_NAME, ck.WEIGHTS_NAME, ck.OPTIMIZER_NAME,
            ck.TRAINER_NAME, ck.METRICS_NAME, ck.REPORT_NAME} <= names
    config = json.loads((trained_run / ck.CONFIG_NAME).read_text())
    assert config["layout"]["name"] == "groq57" and config["model"]["obs_dim"] == 57
    assert config["train"]["tbptt"] == 20 and config["train"]["window"] == 100
    weights, _ = ck.load_tensors(trained_run / ck.WEIGHTS_NAME)
    assert weights["obs_std"].shape == (57,) and "loss.log_sigma" in weights
    lines = (trained_run / ck.METRICS_NAME).read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == [2, 4]  # log_every=2


def test_frames_and_updates_follow_the_sampled_batches(syn_ds, tmp_path):
    c = cfg(syn_ds, tmp_path / "r", steps=3, batch=5)
    trainer = Trainer(c)
    rep = trainer.fit()
    frames = updates = 0
    for epoch in range(3):
        b = trainer.loader.sample(np.random.default_rng([c.seed, epoch, 0]))
        frames += int(b.mask.sum())
        updates += -(-int(b.lengths.max()) // c.tbptt)
    assert (rep.frames, rep.updates) == (frames, updates)


def test_warmup_resets_the_state_after_every_update(syn_ds, tmp_path):
    trainer = Trainer(cfg(syn_ds, tmp_path / "r", steps=4, warmup=2))
    seen: list[tuple[int, bool]] = []
    original = trainer.model.forward_chunk

    def spy(obs, state, reset=None):
        seen.append((trainer.epoch, bool(state.valid.any() or state.h.abs().sum() > 0)))
        return original(obs, state, reset)

    trainer.model.forward_chunk = spy
    trainer.fit()
    warm = [carried for epoch, carried in seen if epoch < 2]
    later = [carried for epoch, carried in seen if epoch >= 2]
    assert warm and not any(warm)  # every chunk of a warm-up epoch starts empty
    assert any(later)  # afterwards the state is carried across chunks


def test_resume_continues_exactly(syn_ds, tmp_path):
    straight = train(cfg(syn_ds, tmp_path / "a", steps=4))
    train(cfg(syn_ds, tmp_path / "b", steps=2))
    resumed = train(cfg(syn_ds, tmp_path / "b", steps=4), resume=True)
    assert resumed.resumed_from == 2 and resumed.updates == straight.updates
    assert resumed.loss_last == straight.loss_last  # over all 4 epochs, not the last 2
    wa, _ = ck.load_tensors(tmp_path / "a" / ck.WEIGHTS_NAME)
    wb, _ = ck.load_tensors(tmp_path / "b" / ck.WEIGHTS_NAME)
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


def test_cosine_schedule_decays_to_lr_final_and_resumes_exactly(syn_ds, tmp_path):
    c = cfg(syn_ds, tmp_path / "a", steps=4, lr_schedule="cosine", lr_final=1e-4)
    assert [round(c.lr_at(e), 6) for e in range(5)] == [0.001, 0.000868, 0.00055, 0.000232,
                                                        0.0001]
    assert cfg(syn_ds, tmp_path / "c", steps=4).lr_at(3) == 1e-3  # the paper's constant rate
    straight = train(c)
    lines = [json.loads(x) for x in (tmp_path / "a" / ck.METRICS_NAME).read_text().splitlines()]
    assert [round(m["lr"], 6) for m in lines] == [0.001, 0.000868, 0.00055, 0.000232]
    half = Trainer(cfg(syn_ds, tmp_path / "b", steps=4, lr_schedule="cosine", lr_final=1e-4))
    half.train_epoch(), half.train_epoch()  # stopped after 2 of 4 epochs
    half.save()
    with pytest.raises(LocoDataError, match="different lr_schedule"):
        Trainer(cfg(syn_ds, tmp_path / "b", steps=4), resume=True)
    resumed = train(cfg(syn_ds, tmp_path / "b", steps=4, lr_schedule="cosine", lr_final=1e-4),
                    resume=True)
    assert resumed.updates == straight.updates
    wa, _ = ck.load_tensors(tmp_path / "a" / ck.WEIGHTS_NAME)
    wb, _ = ck.load_tensors(tmp_path / "b" / ck.WEIGHTS_NAME)
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name
    # the constant run differs: the schedule changes the updates
    const = train(cfg(syn_ds, tmp_path / "d", steps=4))
    assert const.loss_last != straight.loss_last


def test_an_interrupt_mid_epoch_resumes_as_if_it_never_happened(syn_ds, tmp_path,
                                                                  monkeypatch):
    straight = train(cfg(syn_ds, tmp_path / "a", steps=4))
    calls = {"n": 0}
    adam_step = torch.optim.Adam.step

    def ctrl_c_at_the_ninth_update(self, *args, **kwargs):  # a Ctrl-C inside epoch 2
        calls["n"] += 1
        if calls["n"] == straight.updates // 4 + 3:
            raise KeyboardInterrupt
        return adam_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", ctrl_c_at_the_ninth_update)
    with pytest.raises(KeyboardInterrupt):
        train(cfg(syn_ds, tmp_path / "b", steps=4))
    monkeypatch.setattr(torch.optim.Adam, "step", adam_step)
    assert json.loads((tmp_path / "b" / ck.TRAINER_NAME).read_text())["epoch"] == 1
    resumed = train(cfg(syn_ds, tmp_path / "b", steps=4), resume=True)
    assert resumed.updates == straight.updates
    wa, _ = ck.load_tensors(tmp_path / "a" / ck.WEIGHTS_NAME)
    wb, _ = ck.load_tensors(tmp_path / "b" / ck.WEIGHTS_NAME)
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


def test_resume_after_a_crash_keeps_one_metrics_line_per_epoch(syn_ds, tmp_path):
    train(cfg(syn_ds, tmp_path / "r", steps=3))  # checkpoint at epoch 2, metrics to epoch 3
    prog = json.loads((tmp_path / "r" / ck.TRAINER_NAME).read_text())
    assert prog["epoch"] == 3
    run = tmp_path / "r"
    # a crash after epoch 3 was logged but before its checkpoint: roll the checkpoint back
    train(cfg(syn_ds, tmp_path / "two", steps=2))
    for name in (ck.WEIGHTS_NAME, ck.OPTIMIZER_NAME, ck.TRAINER_NAME):
        (run / name).write_bytes((tmp_path / "two" / name).read_bytes())
    train(cfg(syn_ds, run, steps=5), resume=True)
    epochs = [json.loads(line)["epoch"] for line in
              (run / ck.METRICS_NAME).read_text().splitlines()]
    assert epochs == [1, 2, 3, 4, 5]


def test_resume_refuses_data_that_changed(tmp_path):
    import shutil

    from locodata.dataset.synthetic import make_synthetic_dataset

    path = tmp_path / "d"
    data = make_synthetic_dataset(path, robots=["go1"], terrains=["flat"],
                                  episodes_per_group=3, length=(20, 30))
    train(cfg(data, tmp_path / "r", steps=2, batch=2))
    shutil.rmtree(path)  # the same folder now holds more episodes
    make_synthetic_dataset(path, robots=["go1"], terrains=["flat"], episodes_per_group=4,
                           length=(20, 30))
    with pytest.raises(LocoDataError, match=r"training data changed since this run started"
                                            r" \(3 episodes"):
        Trainer(cfg(data, tmp_path / "r", steps=4, batch=2), resume=True)


def test_a_split_is_normalised_with_its_training_episodes(syn_ds, tmp_path):
    trainer = Trainer(cfg(syn_ds, tmp_path / "r", val_fraction=0.5, steps=1))
    assert trainer.stats["frames"] == trainer.ds.num_frames < syn_ds.num_frames


def test_refuses_to_overwrite_or_change_a_run(trained_run, syn_ds):
    with pytest.raises(LocoDataError, match="already holds a training run"):
        Trainer(cfg(syn_ds, trained_run))
    with pytest.raises(LocoDataError, match="different batch"):
        Trainer(cfg(syn_ds, trained_run, batch=3), resume=True)


def test_nothing_to_resume(syn_ds, tmp_path):
    with pytest.raises(LocoDataError, match="nothing to resume"):
        Trainer(cfg(syn_ds, tmp_path / "new"), resume=True)


def test_interrupted_save_is_detected(syn_ds, tmp_path):
    train(cfg(syn_ds, tmp_path / "r", steps=2))  # one save only: nothing earlier is kept
    prog = json.loads((tmp_path / "r" / ck.TRAINER_NAME).read_text())
    prog["epoch"] = 7
    (tmp_path / "r" / ck.TRAINER_NAME).write_text(json.dumps(prog))
    with pytest.raises(LocoDataError, match="disagree on the epoch.*no previous checkpoint"):
        Trainer(cfg(syn_ds, tmp_path / "r", steps=9), resume=True)


def test_a_save_that_died_half_way_resumes_from_the_previous_checkpoint(syn_ds, tmp_path):
    straight = train(cfg(syn_ds, tmp_path / "a", steps=6))
    run = tmp_path / "b"
    train(cfg(syn_ds, run, steps=4))  # saves at epoch 2 (kept as *.prev) and epoch 4
    # the epoch-4 save died after the weights: the optimizer and trainer.json are epoch 2's
    for name in (ck.OPTIMIZER_NAME, ck.TRAINER_NAME):
        (run / name).write_bytes((run / (name + ck.PREVIOUS_SUFFIX)).read_bytes())
    with pytest.warns(UserWarning, match=r"resuming from the previous one \(epoch 2\)"):
        resumed = train(cfg(syn_ds, run, steps=6), resume=True)
    assert resumed.resumed_from == 2 and resumed.updates == straight.updates
    wa, _ = ck.load_tensors(tmp_path / "a" / ck.WEIGHTS_NAME)
    wb, _ = ck.load_tensors(run / ck.WEIGHTS_NAME)
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


def test_dataset_without_the_layouts_signals(syn_ds, tmp_path):
    register_layout(Layout("needs_lin_vel", (Term("joint_pos"), Term("base_lin_vel"))),
                    overwrite=True)
    with pytest.raises(SelectionError, match="base_lin_vel"):
        Trainer(cfg(syn_ds, tmp_path / "r", layout="needs_lin_vel"))


def test_empty_selection(syn_ds, tmp_path):
    with pytest.raises(SelectionError, match="no episodes match"):
        Trainer(cfg(syn_ds, tmp_path / "r", robot="aliengo"))
    with pytest.raises(SelectionError, match="cannot be split"):
        Trainer(cfg(syn_ds, tmp_path / "r", robot="go1", terrain="flat", val_fraction=0.01))


def test_bad_numbers_and_distributed_without_a_process_group(syn_ds, tmp_path):
    with pytest.raises(LocoDataError, match="tbptt must be positive"):
        cfg(syn_ds, tmp_path / "r", tbptt=0)
    with pytest.raises(LocoDataError, match="lr_schedule must be one of constant, cosine"):
        cfg(syn_ds, tmp_path / "r", lr_schedule="linear")
    with pytest.raises(LocoDataError, match="lr_final"):
        cfg(syn_ds, tmp_path / "r", lr_schedule="cosine", lr_final=1.0)
    assert cfg(syn_ds, tmp_path / "r", lr=1e-6).lr_at(0) == 1e-6  # lr_final unused: no check
    with pytest.raises(LocoDataError, match="process group"):
        Trainer(cfg(syn_ds, tmp_path / "r", world_size=2, rank=1))


def test_robot_encoding_ablation(syn_ds, tmp_path):
    rep = train(cfg(syn_ds, tmp_path / "r", steps=1, robot_encoding=True))
    config = json.loads((tmp_path / "r" / ck.CONFIG_NAME).read_text())
    assert config["layout"]["name"] == "groq57_robot" and config["model"]["obs_dim"] == 63
    assert rep.epochs == 1
    from locodata.bc import Policy

    with pytest.raises(LocoDataError, match="needs the robot"):
        Policy.load(tmp_path / "r")
    policy = Policy.load(tmp_path / "r", robot="go1")
    ep = syn_ds.episode(int(syn_ds.episode_indices[0]))
    signals = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")
    assert policy.step({k: ep[k][0] for k in signals}).shape == (12,)
    # the compiled step takes the 63-wide input too (robot encoding columns built once)
    from locodata.bc import export_native

    export_native(tmp_path / "r")
    torch_policy = Policy.load(tmp_path / "r", robot="go1")
    native = Policy.load(tmp_path / "r", robot="go1", backend="numba")
    for t in range(30):
        obs = {k: ep[k][t] for k in signals}
        np.testing.assert_allclose(native.step(obs), torch_policy.step(obs), atol=1e-5)


def test_selection_trains_on_the_chosen_robots_only(syn_ds, tmp_path):
    trainer = Trainer(cfg(syn_ds, tmp_path / "r", robot="b2", steps=1))
    assert set(trainer.loader.robot_list) == {"b2"}
    assert trainer.run_config()["dataset"]["robots"] == ["b2"]
    assert locodata.open(syn_ds.uri).num_episodes > trainer.ds.num_episodes


@pytest.mark.parametrize("warm", [True, False])
def test_training_epoch_equals_the_step_by_step_procedure(syn_ds, warm):
    """Same batch, same updates: chunk-parallel trainer == the paper's loop on the reference."""
    import copy

    from locodata.bc import AdaptiveLoss, GroqLoco, GroqLocoConfig
    from locodata.bc.training.epoch import EpochBatch, train_on_batch
    from locodata.bc.training.reference import reference_train_on_batch

    loader = locodata.Loader(syn_ds, batch_size=5, normalize=True, seed=4)
    batch = EpochBatch.from_loader(loader.sample())
    assert len(set(batch.lengths.tolist())) > 1  # ragged: rows end at different chunks
    torch.manual_seed(0)
    model, loss_fn = GroqLoco(GroqLocoConfig(window=30)), AdaptiveLoss(12)
    twins = copy.deepcopy((model, loss_fn))
    results = []
    for (m, lf), run in (((model, loss_fn), train_on_batch), (twins, reference_train_on_batch)):
        opt = torch.optim.SGD([*m.parameters(), *lf.parameters()], lr=0.05)
        results.append(run(m, lf, opt, batch, tbptt=20, warm=warm))
    fast, ref = results
    assert (fast.frames, fast.updates) == (ref.frames, ref.updates) == (
        batch.frames, -(-int(batch.lengths.max()) // 20))
    assert fast.loss_sum == pytest.approx(ref.loss_sum, rel=1e-5)
    for (name, a), b in zip(model.named_parameters(), twins[0].parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-5), name


def test_window_sampling_one_update_per_epoch_resumes_exactly(syn_ds, tmp_path):
    kw = dict(sampling="windows", burn_in=20, batch=6, save_every=3)
    straight = train(cfg(syn_ds, tmp_path / "a", steps=6, **kw))
    assert straight.updates == 6 and straight.frames <= 6 * 6 * 20
    lines = [json.loads(x) for x in (tmp_path / "a" / ck.METRICS_NAME).read_text().splitlines()]
    assert [m["updates"] for m in lines] == [1, 2, 3, 4, 5, 6]
    assert not any(m["warmup"] for m in lines)  # every window starts from an empty state
    train(cfg(syn_ds, tmp_path / "b", steps=3, **kw))
    resumed = train(cfg(syn_ds, tmp_path / "b", steps=6, **kw), resume=True)
    assert resumed.updates == 6 and resumed.frames == straight.frames
    wa, _ = ck.load_tensors(tmp_path / "a" / ck.WEIGHTS_NAME)
    wb, _ = ck.load_tensors(tmp_path / "b" / ck.WEIGHTS_NAME)
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name
    with pytest.raises(LocoDataError, match="different sampling"):
        Trainer(cfg(syn_ds, tmp_path / "b", steps=8, batch=6), resume=True)
    stored = json.loads((tmp_path / "a" / "config.json").read_text())["train"]
    assert stored["sampling"] == "windows" and stored["burn_in"] == 20


def test_window_sampling_learns(syn_ds, tmp_path):
    rep = train(cfg(syn_ds, tmp_path / "r", steps=150, batch=16, sampling="windows",
                    burn_in=20, val_fraction=0.25, lr_schedule="cosine"))
    assert rep.loss_last < rep.loss_first
    assert rep.val_action_mse < 0.5 * rep.val_baseline_mse


def test_window_sampling_config_errors(syn_ds, tmp_path):
    assert cfg(syn_ds, tmp_path / "r", sampling="windows", window=40).burn_in == 40
    with pytest.raises(LocoDataError, match="multiple of tbptt"):
        cfg(syn_ds, tmp_path / "r", sampling="windows", burn_in=30)
    with pytest.raises(LocoDataError, match="one process"):
        cfg(syn_ds, tmp_path / "r", sampling="windows", world_size=2)
    with pytest.raises(LocoDataError, match="sampling must be one of episodes, windows"):
        cfg(syn_ds, tmp_path / "r", sampling="chunks")
    trainer = Trainer(cfg(syn_ds, tmp_path / "w", sampling="windows", burn_in=20))
    with pytest.raises(LocoDataError, match="samples windows"):
        trainer.train_epoch(batch=trainer.loader.sample())


def test_sampled_windows_cover_episodes_and_align_their_starts(syn_ds):
    from locodata.bc.training.epoch import sample_windows

    loader = locodata.Loader(syn_ds, layout="groq57", batch_size=8, mode="episodes",
                             normalize=True)
    batch = sample_windows(loader, np.random.default_rng(0), windows=400, burn_in=40, tbptt=20)
    assert batch.obs.shape[1] == 60
    again = sample_windows(loader, np.random.default_rng(0), windows=400, burn_in=40, tbptt=20)
    assert np.array_equal(batch.obs, again.obs)  # deterministic given the generator
    trained = batch.frame_index[:, 40]
    assert (batch.mask[:, 40]).all()  # the trained part starts inside its episode
    early = trained < 40
    assert early.any() and (trained[early] % 20 == 0).all()
    firsts = np.nonzero(batch.is_first)[1]
    assert (firsts % 20 == 0).all()  # an episode start falls on a chunk boundary


def test_a_window_at_an_episode_start_trains_on_the_whole_episode_outputs(syn_ds):
    from locodata.bc.training.epoch import EpochBatch, train_on_windows
    from locodata.bc.training.loss import AdaptiveLoss
    from locodata.bc.training.network import GroqLoco, GroqLocoConfig

    torch.manual_seed(0)
    loader = locodata.Loader(syn_ds, layout="groq57", batch_size=8, mode="episodes",
                             normalize=True)
    model = GroqLoco(GroqLocoConfig(obs_dim=57, action_dim=12, window=30, **SMALL_MODEL))
    rows = np.array([0, 1, 2])
    whole = loader.episodes_batch(rows)
    with torch.no_grad():
        full = model(torch.from_numpy(whole.obs), torch.from_numpy(whole.is_first), chunk=20)
    windows = EpochBatch.from_loader(loader.windows_batch(rows, np.full(3, -40), 60))
    captured = {}
    forward = model.forward_chunk

    def spy(obs, state, reset=None):
        out = forward(obs, state, reset)
        captured["pred"] = out[0]
        return out

    model.forward_chunk = spy
    loss_fn = AdaptiveLoss(12, 0.5)
    opt = torch.optim.SGD(model.parameters(), lr=0.0)
    res = train_on_windows(model, loss_fn, opt, windows, burn_in=40, tbptt=20)
    assert res.updates == 1
    order = np.argsort(-loader.windows_batch(rows, np.full(3, -40), 60).lengths, kind="stable")
    np.testing.assert_allclose(captured["pred"].detach().numpy(), full[order, :20].numpy(),
                               atol=1e-5)
