"""Policy: raw signals in, action out; its observation equals the loader's, its state is exact."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import locodata
from locodata import robots
from locodata.bc import ObservationBuilder, Policy, load_model
from locodata.errors import LocoDataError
from locodata.format.features import OPTIONAL_FEATURES, REQUIRED_FEATURES
from locodata.format.layouts import Layout, Term, get_layout

SIGNALS = ("joint_pos", "joint_vel", "projected_gravity", "base_ang_vel", "command")


def first_episode(ds):
    row = int(np.argmax(ds.lengths))
    ep = ds.episode(int(ds.episode_indices[row]))
    return row, ep, robots.get(str(ds.robot_ids[row]))


LAGGED = Layout("test_lagged", (Term("joint_pos", lag=2, relative_to_default=True),
                                 Term("joint_vel", lag=3), Term("joint_vel"), Term("action", lag=1),
                                 Term("action", lag=4), Term("command")))


@pytest.mark.parametrize("layout", [get_layout("groq57"), get_layout("groq57_rel"),
                                    get_layout("groq57_robot"), LAGGED], ids=lambda x: x.name)
def test_online_observation_equals_the_loaders(syn_ds, layout):
    row, ep, spec = first_episode(syn_ds)
    loader = locodata.Loader(syn_ds, layout=layout, batch_size=1, normalize=False)
    want = loader.episodes_batch(np.array([row])).obs[0]
    widths = layout.widths({**REQUIRED_FEATURES, **OPTIONAL_FEATURES})
    builder = ObservationBuilder(layout, widths, robot=spec)
    got = []
    for t in range(len(ep["action"])):
        got.append(builder.build({k: ep[k][t] for k in SIGNALS})[0])
        builder.record_action(ep["action"][t][None])
    np.testing.assert_allclose(np.stack(got), want, atol=1e-6)


def test_a_refused_build_leaves_the_histories_alone(syn_ds):
    """A missing or misshapen signal is refused before any lagged history is pushed."""
    _, ep, spec = first_episode(syn_ds)
    widths = LAGGED.widths({**REQUIRED_FEATURES, **OPTIONAL_FEATURES})
    builder = ObservationBuilder(LAGGED, widths, robot=spec)
    builder.build({k: ep[k][0] for k in SIGNALS})
    before = {k: v.copy() for k, v in builder.history.items()}
    bad = {k: ep[k][1] for k in SIGNALS}
    bad["command"] = bad["command"][:2]  # the last signal read: earlier ones would be pushed
    with pytest.raises(LocoDataError, match="command"):
        builder.build(bad)
    for k, v in builder.history.items():
        np.testing.assert_array_equal(v, before[k])


def test_step_equals_the_trained_model_on_an_episode(syn_ds, trained_run):
    row, ep, _ = first_episode(syn_ds)
    loader = locodata.Loader(syn_ds, batch_size=1, normalize=False)
    raw = loader.episodes_batch(np.array([row])).obs[0]
    model, _, mean, std = load_model(trained_run)
    with torch.no_grad():
        want = model(((torch.from_numpy(raw) - mean) / std)[None])[0].numpy()
    policy = Policy.load(trained_run)
    policy.reset()
    got = np.stack([policy.step(v) for v in raw])
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_dict_input_feeds_back_its_own_actions(syn_ds, trained_run):
    _, ep, _ = first_episode(syn_ds)
    a, b = Policy.load(trained_run), Policy.load(trained_run)
    a.reset()
    b.reset()
    prev = [np.zeros(12, np.float32), np.zeros(12, np.float32)]
    for t in range(60):
        act = a.step({k: ep[k][t] for k in SIGNALS})
        vec = np.concatenate([ep["joint_pos"][t], ep["joint_vel"][t], prev[0], prev[1],
                              ep["projected_gravity"][t], ep["base_ang_vel"][t], ep["command"][t]])
        np.testing.assert_allclose(act, b.step(vec), atol=1e-6)
        prev = [act, prev[0]]
        assert act.shape == (12,) and act.dtype == np.float32


def test_record_applied_feeds_back_the_applied_action(syn_ds, trained_run):
    _, ep, _ = first_episode(syn_ds)
    a, b = Policy.load(trained_run), Policy.load(trained_run)
    a.reset()
    b.reset()
    rng = np.random.default_rng(3)
    prev = [np.zeros(12, np.float32), np.zeros(12, np.float32)]
    for t in range(40):
        act = a.step({k: ep[k][t] for k in SIGNALS})
        vec = np.concatenate([ep["joint_pos"][t], ep["joint_vel"][t], prev[0], prev[1],
                              ep["projected_gravity"][t], ep["base_ang_vel"][t], ep["command"][t]])
        np.testing.assert_allclose(act, b.step(vec), atol=1e-6)
        applied = (act + rng.normal(0, 0.3, 12)).astype(np.float32)
        a.record_applied(applied)
        prev = [applied, prev[0]]
    with pytest.raises(LocoDataError, match="applied action has shape"):
        a.record_applied(np.zeros(11))
    with pytest.raises(LocoDataError, match="NaN or inf"):
        a.record_applied(np.full(12, np.nan))


@pytest.mark.parametrize("which", [[1], np.array([False, True, False])],
                         ids=["indices", "boolean-mask"])
def test_batched_envs_with_partial_reset_equal_single_envs(syn_ds, trained_run, which):
    _, ep, _ = first_episode(syn_ds)
    many = Policy.load(trained_run, num_envs=3)
    singles = [Policy.load(trained_run) for _ in range(3)]
    many.reset()
    for p in singles:
        p.reset()
    rng = np.random.default_rng(0)
    for t in range(40):
        if t == 25:
            many.reset(which)
            singles[1].reset()
        obs = {k: np.stack([ep[k][t] + 0.01 * i for i in range(3)]) for k in SIGNALS}
        obs["command"] = obs["command"] + rng.normal(0, 0.1, (3, 3)).astype(np.float32)
        out = many.step(obs)
        assert out.shape == (3, 12)
        for i, p in enumerate(singles):
            np.testing.assert_allclose(out[i], p.step({k: v[i] for k, v in obs.items()}),
                                       atol=1e-5)


def test_reset_ids_out_of_range_are_a_clear_error(trained_run):
    many = Policy.load(trained_run, num_envs=2)
    with pytest.raises(LocoDataError, match=r"reset env_ids \[2\] are not indices of the 2"):
        many.reset([2])
    with pytest.raises(LocoDataError, match=r"reset mask has shape \(3,\), expected \(2,\)"):
        many.reset(np.array([True, False, True]))


def test_interface_description(trained_run):
    policy = Policy.load(trained_run)
    assert policy.obs_dim == 57 and policy.action_dim == 12
    assert policy.action_names[0] == "FL_abduction" and len(policy.obs_names) == 57
    assert policy.layout.name == "groq57"


def test_bad_inputs(trained_run, syn_ds):
    _, ep, _ = first_episode(syn_ds)
    policy = Policy.load(trained_run)
    obs = {k: ep[k][0] for k in SIGNALS}
    with pytest.raises(LocoDataError, match=r"obs_raw\['joint_pos'\] has shape \(11,\)"):
        policy.step({**obs, "joint_pos": obs["joint_pos"][:11]})
    with pytest.raises(LocoDataError, match="lacks 'command'"):
        policy.step({k: v for k, v in obs.items() if k != "command"})
    with pytest.raises(LocoDataError, match=r"shape \(56,\), expected \(57,\)"):
        policy.step(np.zeros(56, np.float32))
    joint_vel = obs["joint_vel"].copy()
    joint_vel[2] = np.nan
    with pytest.raises(LocoDataError, match=r"NaN or inf in joint_vel.FL_knee; the policy did"):
        policy.step({**obs, "joint_vel": joint_vel})
    with pytest.raises(LocoDataError, match="unknown backend"):
        Policy.load(trained_run, backend="tf")
    with pytest.raises(LocoDataError, match="not a locodata training run"):
        Policy.load(syn_ds.uri)
    batched = Policy.load(trained_run, num_envs=2)
    with pytest.raises(LocoDataError, match=r"expected \(2, 12\)"):
        batched.step(obs)


def test_robot_layouts_need_the_robot():
    layout = get_layout("groq57_robot")
    widths = layout.widths({**REQUIRED_FEATURES, **OPTIONAL_FEATURES})
    with pytest.raises(LocoDataError, match="needs the robot"):
        ObservationBuilder(layout, widths)


def test_step_is_exact_for_a_constant_feature():
    """A feature that never varies in the data (one commanded speed: std at the 1e-6 floor) must
    not cost the deployed step its precision: folding the mean into the encoder's bias as well
    cancels two ~1e5-sized float32 terms (action errors ~1e-3 on trained weights)."""
    from locodata.bc import GroqLoco, GroqLocoConfig
    from locodata.bc.deploy.step import PolicyStep

    torch.manual_seed(0)
    model = GroqLoco(GroqLocoConfig(window=8)).eval()
    with torch.no_grad():  # trained-like encoder weights (larger than the default init)
        model.encoder[0].weight.mul_(4.0)
    mean, std = torch.randn(57), torch.rand(57) + 0.5
    mean[54], std[54] = 0.1, 1e-6  # command vx: always 0.1 m/s in the data
    raw = mean + std * torch.randn(40, 57)
    raw[:, 54] = 0.1
    with torch.no_grad():
        want = model(((raw - mean) / std)[None])[0]
        step = PolicyStep(model, mean, std).eval()
        state, got = step.initial_state(1), []
        for v in raw:
            action, *state = step(v[None], *state)
            got.append(action[0])
    torch.testing.assert_close(torch.stack(got), want, atol=1e-5, rtol=0)


def test_step_ignores_an_input_that_never_varied_in_the_data():
    """A policy trained at one commanded speed never saw the command as anything but 0 after
    normalisation; commanding another speed must not feed it (0.5 - 0.1) / 1e-6 = 4e5."""
    from locodata.bc import GroqLoco, GroqLocoConfig
    from locodata.bc.deploy.step import PolicyStep

    torch.manual_seed(1)
    model = GroqLoco(GroqLocoConfig(window=8)).eval()
    mean, std = torch.randn(57), torch.rand(57) + 0.5
    mean[54], std[54] = 0.1, 1e-6
    raw = mean + std * torch.randn(10, 57)
    raw[:, 54] = 0.1
    other = raw.clone()
    other[:, 54] = 0.5
    with torch.no_grad():
        step = PolicyStep(model, mean, std).eval()
        outs = []
        for seq in (raw, other):
            state, acts = step.initial_state(1), []
            for v in seq:
                action, *state = step(v[None], *state)
                acts.append(action[0])
            outs.append(torch.stack(acts))
    torch.testing.assert_close(outs[1], outs[0], atol=0, rtol=0)
    assert outs[0].abs().max() < 20


def test_train_report_lists_the_inputs_that_never_varied(trained_run):
    """The synthetic episodes command vy = wz = 0 throughout: the report must name exactly the
    inputs whose std is at the floor (and the policy step ignores them)."""
    import json

    from locodata.dataset.stats import CONSTANT_STD

    rep = json.loads((trained_run / "report.json").read_text())
    cfg = json.loads((trained_run / "config.json").read_text())
    _, _, _, std = load_model(trained_run)
    want = [n for n, s in zip(cfg["obs_names"], std.tolist(), strict=True) if s <= CONSTANT_STD]
    assert "command.vy" in want and rep["constant_inputs"] == want
