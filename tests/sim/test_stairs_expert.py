"""The built-in stairs expert: registration, a real climb, determinism, safe footholds,
the clearance-checked foothold choice, the spread limit and the predictive rollouts."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("numba")

from locodata import robots  # noqa: E402
from locodata.experts import make_expert  # noqa: E402
from locodata.experts.crawl.geometry import (  # noqa: E402
    StairGeometry,
    project_into_triangle,
    triangle_margin,
)
from locodata.experts.crawl.plan import CrawlPlanner, PlannerSettings  # noqa: E402
from locodata.sim import LocoEnv  # noqa: E402
from locodata.sim.terrains import make_terrain  # noqa: E402


def _run(robot: str, terrain: str, seed: int, seconds: float, steps: int | None = None,
         **params):
    env = LocoEnv(robot, terrain, command=(0.2, 0.0, 0.0), episode_seconds=seconds)
    expert = make_expert("stairs", env.robot, env.terrain, **params)
    obs, info = env.reset(seed=seed)
    expert.reset(env.robot, env.terrain, seed=seed)
    priv = info["privileged"]
    actions = []
    for _ in range(steps or env.max_steps):
        action = expert.act(obs, priv)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        priv = info["privileged"]
        if terminated or truncated:
            break
    return env, np.array(actions)


def test_auto_picks_the_stairs_expert_on_stairs_only():
    robot = robots.get("go1")
    assert make_expert("auto", robot, "stairs:0.17").name == "stairs"
    assert make_expert("auto", robot, "flat").name == "trot"
    assert make_expert("stairs", robot, "flat").name == "stairs"


def test_climbs_all_eight_steps_of_17cm_stairs_with_the_smallest_robot():
    env, _ = _run("go1", "stairs:0.17", seed=0, seconds=110.0)
    assert env.termination == "success", env.termination
    assert env.success
    feet = env.data.geom_xpos[env.info.foot_geoms]
    assert np.all(feet[:, 0] > env.terrain.goal_x)


def test_deterministic_given_the_seed_and_seed_varies_the_gait_phase():
    _, a = _run("aliengo", "stairs:0.17", seed=3, seconds=4.0, steps=120)
    _, b = _run("aliengo", "stairs:0.17", seed=3, seconds=4.0, steps=120)
    np.testing.assert_array_equal(a, b)
    firsts = set()
    for seed in range(8):
        expert = make_expert("stairs", robots.get("aliengo"), "stairs:0.17")
        expert.reset(expert.robot, expert.terrain, seed=seed)
        firsts.add(expert.k)
    assert len(firsts) > 1


def test_footholds_stay_off_nosings_and_risers():
    robot = robots.get("aliengo")
    terrain = make_terrain("stairs:0.17")
    settings = PlannerSettings()
    planner = CrawlPlanner(robot, terrain, settings)
    stairs = StairGeometry(terrain, robot.foot_radius, settings.front_margin,
                           settings.back_margin)
    risers = stairs.risers
    for current in np.linspace(0.6, 2.8, 23):
        for x in planner.foothold_candidates(current + 0.2, current, current):
            gaps = x - risers
            behind = gaps[gaps >= 0].min() if np.any(gaps >= 0) else np.inf
            ahead = -gaps[gaps < 0].max() if np.any(gaps < 0) else np.inf
            assert behind >= robot.foot_radius + settings.front_margin - 1e-9
            assert ahead >= robot.foot_radius + settings.back_margin - 1e-9


def test_support_triangle_helpers():
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert triangle_margin(np.array([0.2, 0.2]), tri) == pytest.approx(0.2)
    assert triangle_margin(np.array([1.0, 1.0]), tri) < 0
    p = project_into_triangle(np.array([3.0, -1.0]), tri, inset=0.1)
    assert triangle_margin(p, tri) == pytest.approx(0.1, abs=1e-9)


def test_compiled_kernels_match_the_numpy_reference():
    from locodata.experts.crawl import kernels as K
    from locodata.experts.crawl.geometry import MassModel
    from locodata.experts.crawl.stance import stance_forces
    from locodata.experts.kinematics import LegKinematics

    robot = robots.get("stoch3")
    legs = LegKinematics(robot)
    rng = np.random.default_rng(0)
    q = np.asarray(robot.default_joint_pos).reshape(4, 3) + rng.normal(0, 0.2, (4, 3))
    feet = legs.forward(q)
    out = np.empty((4, 3))
    K.leg_forward(q, legs.hip, legs.lateral, legs.l1, legs.l2, out)
    np.testing.assert_allclose(out, feet, atol=1e-12)
    K.leg_inverse(feet, legs.hip, legs.lateral, legs.l1, legs.l2, legs.reach_min,
                  legs.reach_max, out)
    np.testing.assert_allclose(out, legs.inverse(feet), atol=1e-12)
    jac = np.empty((4, 3, 3))
    K.leg_jacobian(q, legs.lateral, legs.l1, legs.l2, jac)
    np.testing.assert_allclose(jac, legs.jacobian(q), atol=1e-12)
    mm = MassModel(robot, legs)
    offset = np.empty(3)
    K.com_offset(q, legs.hip, legs.lateral, legs.l1, legs.l2,
                 np.array([mm.w_trunk, mm.w_hip, mm.w_thigh, mm.w_calf, mm.w_foot]), offset)
    np.testing.assert_allclose(offset, mm.body_offset(q), atol=1e-12)
    world = feet + np.array([0.0, 0.0, 0.5])
    stance = np.array([True, False, True, True])
    args = (world, stance, np.array([0.01, 0.0, 0.45]), robot.mass, rng.normal(0, 0.1, 3),
            np.zeros(3), rng.normal(0, 0.2, 3), np.array([0.5, 1.0, 1.2]))
    force = np.empty((4, 3))
    K.stance_forces(*args, 4.0, 4.0, 0.5, 1e-4, force)
    np.testing.assert_allclose(force, stance_forces(*args), atol=1e-9)


def test_compiled_step_helpers_match_independent_references():
    import mujoco

    from locodata.experts.crawl import kernels as K
    from locodata.experts.crawl.geometry import MassModel, support_margin
    from locodata.experts.kinematics import LegKinematics

    robot = robots.get("go1")
    legs = LegKinematics(robot)
    mm = MassModel(robot, legs)
    weights = np.array([mm.w_trunk, mm.w_hip, mm.w_thigh, mm.w_calf, mm.w_foot])
    rng = np.random.default_rng(3)
    quat = rng.normal(size=4).astype(np.float32)
    lin, ang = rng.normal(size=3).astype(np.float32), rng.normal(size=3).astype(np.float32)
    base = np.array([0.3, -0.1, 0.35])
    q = np.asarray(robot.default_joint_pos).reshape(4, 3) + rng.normal(0, 0.2, (4, 3))
    q_des = q + rng.normal(0, 0.1, (4, 3))
    rot, v, w, com, off_des = (np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3),
                               np.empty(3))
    K.crawl_sense(quat, lin, ang, base, q, q_des, legs.hip, legs.lateral, legs.l1, legs.l2,
                  weights, rot, v, w, com, off_des)
    ref = np.empty(9)
    unit = quat.astype(np.float64) / np.linalg.norm(quat.astype(np.float64))
    mujoco.mju_quat2Mat(ref, unit)
    ref = ref.reshape(3, 3)
    np.testing.assert_allclose(rot, ref, atol=1e-6)
    np.testing.assert_allclose(v, ref @ lin, atol=1e-6)
    np.testing.assert_allclose(w, ref @ ang, atol=1e-6)
    np.testing.assert_allclose(com, base + ref @ mm.body_offset(q), atol=1e-6)
    np.testing.assert_allclose(off_des, ref @ mm.body_offset(q_des), atol=1e-6)

    # a shift from (0, 0, 0.3) to (0.1, 0.02, 0.32), pitch 0 -> 0.2, over 1 s from t = 2
    shift = np.array([0.0, 0.0, 0.3, 0.0, 0.1, 0.02, 0.32, 0.2, 2.0, 1.0])
    pos, vel = np.empty(3), np.empty(3)
    corr, off = np.array([0.01, -0.01]), np.array([0.005, 0.0, 0.0])
    assert K.shift_reference(1.0, shift, corr, off, pos, vel) == 0.0
    np.testing.assert_allclose(pos, [0.005, -0.01, 0.3])
    assert K.shift_reference(2.5, shift, corr, off, pos, vel) == pytest.approx(0.1)
    np.testing.assert_allclose(pos, [0.055, 0.0, 0.31])
    np.testing.assert_allclose(vel, 1.875 * np.array([0.1, 0.02, 0.02]))  # peak rate 30/16
    assert K.shift_reference(9.0, shift, corr, off, pos, vel) == pytest.approx(0.2)
    np.testing.assert_allclose(vel, 0.0)

    times = np.array([0.0, 1.0, 3.0])
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.2, 0.0, 0.1]])
    point = np.empty(3)
    for t, expected in ((-1.0, points[0]), (0.5, [0.0, 0.0, 0.05]), (2.0, [0.1, 0.0, 0.1]),
                        (5.0, points[2])):
        K.swing_point(t, times, points, point)
        np.testing.assert_allclose(point, expected, atol=1e-12)

    feet = rng.normal(0, 0.3, (4, 3))
    for lifted in range(4):
        others = [i for i in range(4) if i != lifted]
        assert support_margin(com, feet, lifted) == pytest.approx(
            triangle_margin(com[:2], feet[others, :2]), abs=1e-12)


def test_rule_pose_keeps_every_leg_in_reach():
    from locodata.experts.crawl.pose_kernel import reach_interval, rule_pose

    robot = robots.get("go1")
    terrain = make_terrain("stairs:0.17")  # first riser at x = 1.0
    planner = CrawlPlanner(robot, terrain, PlannerSettings())
    s, model, r = planner.s, planner.model, robot.foot_radius
    for front_x, front_z, level in ((0.60, r, True), (1.15, 0.17 + r, False)):
        after = np.array([[front_x, 0.13, front_z], [front_x, -0.13, front_z],
                          [front_x - 0.354, 0.13, r], [front_x - 0.354, -0.13, r]])
        current = after[1] - np.array([0.15, 0.0, 0.0])  # FR lifts off 15 cm behind
        support = after[[0, 2, 3], :2]
        out = np.empty(5)
        rule_pose(*terrain.kernel_args(), planner.hip, model.thigh_body,
                  after[:, :2].mean(0), support, s.inset, np.zeros(3), after, current, 1,
                  0.0, np.asarray(s.pitch_tries, dtype=np.float64), s.reach_backoff,
                  s.pitch_window, s.pitch_fraction, s.pitch_from_feet,
                  s.height_factor * planner.h0, *model.reach, out)
        com_x, com_y, z, pitch, back = out
        assert back == 0.0
        assert triangle_margin(np.array([com_x, com_y]), support) >= s.inset - 1e-9
        assert pitch == 0.0 if level else 0.2 < pitch < 0.5  # nose up over the first riser
        feet = np.concatenate([after, [current]])
        lo, hi = reach_interval(model.thigh_body, com_x, com_y, z, pitch, 0.0, feet,
                                np.array([0, 1, 2, 3, 1]), *model.reach)
        assert lo <= 1e-9 <= hi + 2e-9  # every hip-foot distance in reach at this height
        lo, hi = reach_interval(model.thigh_body, com_x, com_y, z + 1.0, pitch, 0.0, feet,
                                np.array([0, 1, 2, 3, 1]), *model.reach)
        assert hi < 0.0  # a metre higher the legs cannot reach


def test_rule_only_expert_climbs_13cm_stairs():
    env, _ = _run("stoch3", "stairs:0.13", seed=0, seconds=110.0, predict=False)
    assert env.termination == "success", env.termination


def test_rollout_reproduces_the_real_episode_from_the_privileged_state():
    from locodata.experts.crawl.predict import RolloutPredictor

    env = LocoEnv("aliengo", "stairs:0.17", command=(0.2, 0.0, 0.0), episode_seconds=20.0)
    expert = make_expert("stairs", env.robot, env.terrain, predict=False)
    obs, info = env.reset(seed=1)
    expert.reset(env.robot, env.terrain, seed=1)
    priv = info["privileged"]
    for _ in range(60):
        obs, _, _, _, info = env.step(expert.act(obs, priv))
        priv = info["privileged"]
    predictor = RolloutPredictor(env.robot, env.terrain, expert.params)
    twin = expert.clone()
    predictor._set_state(obs, priv)
    obs2, priv2 = obs, priv
    for _ in range(50):
        obs, _, _, _, info = env.step(expert.act(obs, priv))
        priv = info["privileged"]
        obs2, _, _, _, info2 = predictor.env.step(twin.act(obs2, priv2))
        priv2 = info2["privileged"]
    np.testing.assert_allclose(priv2["base_pos"], priv["base_pos"], atol=1e-4)
    np.testing.assert_allclose(priv2["foot_pos"], priv["foot_pos"], atol=1e-4)


def test_predictive_expert_is_deterministic_and_rolls_out_each_leg_step():
    runs = []
    for _ in range(2):
        env = LocoEnv("go1", "stairs:0.17", command=(0.2, 0.0, 0.0), episode_seconds=4.0)
        expert = make_expert("stairs", env.robot, env.terrain)
        obs, info = env.reset(seed=2)
        expert.reset(env.robot, env.terrain, seed=2)
        priv, actions = info["privileged"], []
        for _ in range(110):
            actions.append(expert.act(obs, priv))
            obs, _, _, _, info = env.step(actions[-1])
            priv = info["privileged"]
        runs.append(np.array(actions))
        assert expert.predictor is not None
        assert expert.predictor.rollouts >= expert.plans_made - 1 > 0
    np.testing.assert_array_equal(runs[0], runs[1])
    assert make_expert("stairs", env.robot, env.terrain, predict=False).predictor is None


def _go1_step_up_case():
    """Go1 on 17 cm stairs (measured in a failing episode): FR about to step onto tread 2
    with both rear feet still on the ground."""
    anchors = np.array([[1.214, 0.144, 0.19], [1.106, -0.101, 0.19], [0.805, 0.144, 0.02],
                        [0.897, -0.101, 0.02]])
    return anchors, np.array([1.026, 0.043, 0.415]), np.radians(29.2)


def test_clearance_check_avoids_a_foothold_that_lays_the_calf_on_the_nosing():
    robot = robots.get("go1")
    terrain = make_terrain("stairs:0.17")
    anchors, base, pitch = _go1_step_up_case()
    offset = np.zeros(3)
    old = CrawlPlanner(robot, terrain, PlannerSettings(min_gap=None, max_spread=None))
    plan_old = old.plan(anchors, 1, 0.0, base, offset, 0.02, pitch)
    assert plan_old.terms["gap"] < 0.0  # the rule foothold alone: calf into the nosing
    new = CrawlPlanner(robot, terrain, PlannerSettings(min_gap=0.0, max_spread=None))
    plan_new = new.plan(anchors, 1, 0.0, base, offset, 0.02, pitch)
    assert plan_new.terms["gap"] >= 0.0
    assert plan_new.terms["reach"] == 0.0
    assert plan_new.foothold[0] < plan_old.foothold[0]


def test_spread_limit_keeps_the_front_foothold_near_the_rear_feet():
    robot = robots.get("go1")
    terrain = make_terrain("stairs:0.17")
    anchors, base, pitch = _go1_step_up_case()
    settings = PlannerSettings(min_gap=None, max_spread=0.1)
    plan = CrawlPlanner(robot, terrain, settings).plan(anchors, 1, 0.0, base, np.zeros(3),
                                                      0.02, pitch)
    spacing = robot.hip_offsets[0][0] - robot.hip_offsets[2][0]
    assert plan.foothold[0] <= 0.805 + spacing * np.cos(pitch) + 0.1 + 1e-9


def _runner_episode(seed: int, seconds: float, noise: float = 0.0, **params):
    """A Go1 17 cm crawl episode driven as the runners drive it (the search can rewind)."""
    from locodata.experts.episode_control import EpisodeRecorder, run_expert_episode

    env = LocoEnv("go1", "stairs:0.17", command=(0.05, 0.0, 0.0), episode_seconds=seconds,
                  action_noise=noise)
    expert = make_expert("stairs", env.robot, env.terrain, **params)
    obs, info = env.reset(seed=seed)
    expert.reset(env.robot, env.terrain, seed=seed)

    class Step(EpisodeRecorder):
        def step(self, action):
            obs, _, terminated, truncated, info = env.step(action)
            return obs, info["privileged"], terminated or truncated

    return env, run_expert_episode(env, expert, obs, info["privileged"], Step())


def test_episode_search_recovers_where_the_rule_falls_and_the_episode_replays(tmp_path):
    import locodata
    from locodata.collect.collection import collect
    from locodata.collect.config import episode_seed
    from locodata.sim.replay import check_replay

    seed = episode_seed(0, "go1", "stairs:0.17", 0)  # the episode collect runs below

    def run(**params):
        return _runner_episode(seed, 20.0, noise=0.02, **params)

    env, control = run(predict=False)
    assert control is None and env.termination == "fall"  # the rule alone falls (~18 s)
    env, control = run()
    assert env.termination == "time_limit" and control.rewinds >= 1
    assert control.steps_given_up > 0

    pool = tmp_path / "pool"
    collect(pool, "go1", "stairs:0.17", episodes=1, seconds=20.0, expert="stairs", workers=1,
            seed=0, noise=0.02)
    row = locodata.open(pool).episode_rows()[0]
    assert (row["seed"], row["termination"], row["length"]) == (seed, "time_limit", 1000)
    assert check_replay(pool, episodes=1) == []  # one continuous episode, rewinds and all


def test_episode_search_backs_up_a_leg_step_when_every_candidate_fails(monkeypatch):
    from locodata.experts.crawl import search as crawl_search

    def run(seed=39, seconds=60.0, **params):
        return _runner_episode(seed, seconds, **params)[0]

    backed_up = []
    original = crawl_search.LegStepSearch._backtrack

    def counted(self, window):
        done = original(self, window)
        backed_up.append(done)
        return done

    monkeypatch.setattr(crawl_search.LegStepSearch, "_backtrack", counted)
    assert run().termination == "time_limit" and any(backed_up)
    backed_up.clear()
    # keeping the cheapest failed candidate instead: a fall (~55 s)
    assert run(step_back=False).termination == "fall" and not any(backed_up)
    # seed 33: once back is not enough (a fall at ~18 s); a leg step reopened twice climbs
    assert run(seed=33, seconds=30.0).termination == "fall"
    backed_up.clear()
    assert run(seed=33, seconds=30.0, step_back=2).termination == "time_limit"
    assert sum(backed_up) >= 2


def test_compiled_tick_gives_the_python_phase_machine_s_actions(monkeypatch):
    """Ordinary steps run in one compiled call (sense, phase check, action); the episode is
    the one the Python phase machine gives, bit for bit, and most steps take the fast path."""
    from locodata.experts.crawl.expert import StairsExpert

    def run(use_frame: bool):
        env = LocoEnv("go1", "stairs:0.17", command=(0.05, 0.0, 0.0), episode_seconds=12.0,
                      action_noise=0.02)
        expert = make_expert("stairs", env.robot, env.terrain, predict=False)
        obs, info = env.reset(seed=4)
        expert.reset(env.robot, env.terrain, seed=4)
        ticks = []
        original = StairsExpert._tick

        def counted(self, frame):
            done = original(self, frame)
            ticks.append(done)
            return done

        monkeypatch.setattr(StairsExpert, "_tick", counted)
        actions = []
        done = False
        while not done:
            priv = info["privileged"]
            if not use_frame:  # the dictionary path: Python senses and runs every phase check
                priv = {k: v for k, v in priv.items() if k != "frame"}
            actions.append(expert.act(obs, priv))
            obs, _, terminated, truncated, info = env.step(actions[-1])
            done = terminated or truncated
        return np.array(actions), ticks, expert

    fast, ticks, expert = run(True)
    slow, no_ticks, _ = run(False)
    assert not no_ticks and len(ticks) == len(fast) - 1
    assert expert.plans_made >= 4  # several leg steps: every phase was crossed
    np.testing.assert_array_equal(fast, slow)
    assert 0.8 < np.mean(ticks) < 1.0
