"""The dual-arm peg-in-hole environment (docs/environment.md) and its scripted controllers."""

from __future__ import annotations

import gymnasium
import numpy as np
import pybullet as pb
import pytest

import cnfctl.envs
from cnfctl.config import ConfigError, load_defaults
from cnfctl.envs.dual_arm import DualArmPegInHoleEnv
from cnfctl.envs.scripted import LinearConsensus, ScriptedInserter, rollout

CFG = load_defaults("env/dual_arm")


@pytest.fixture(scope="module")
def env():
    e = DualArmPegInHoleEnv()
    yield e
    e.close()


def _zero():
    return np.zeros(6, np.float32)


def _run(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs)
    return np.array(out)


# --- API ---------------------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:.*(symmetric and normalized|infinity):UserWarning")
def test_check_env_passes():
    from gymnasium.utils.env_checker import check_env

    # unbounded observations and +-10 N actions are deliberate (docs/environment.md)
    e = gymnasium.make(cnfctl.envs.ENV_ID, render_mode="rgb_array", horizon=20).unwrapped
    try:
        check_env(e, skip_render_check=False)
        assert e.observation_space.shape == (12,) and e.action_space.shape == (6,)
        assert (e.action_space.low == -10).all() and (e.action_space.high == 10).all()
        a, _ = e.reset(seed=4)
        b, _ = e.reset(seed=4)
        c, _ = e.reset(seed=5)
        assert e.observation_space.contains(a) and np.array_equal(a, b)  # seeded starts
        assert not np.array_equal(a, c)
        frame = e.render()
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
        assert frame.std() > 1  # an image, not a blank frame
    finally:
        e.close()


def test_registered_id_passes_overrides():
    e = gymnasium.make(cnfctl.envs.ENV_ID, horizon=7, offset=-0.05)
    try:
        inner = e.unwrapped
        assert isinstance(inner, DualArmPegInHoleEnv)
        assert inner.horizon == 7 and inner.offset == -0.05
        e.reset(seed=0)
        steps = 0
        truncated = False
        while not truncated:
            _, _, terminated, truncated, _ = e.step(np.zeros(6, np.float32))
            assert not terminated
            steps += 1
        assert steps == 7
    finally:
        e.close()


def test_spaces(env):
    assert env.observation_space.shape == (12,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (6,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.high == CFG["force_limit"])
    assert np.all(env.action_space.low == -CFG["force_limit"])


def test_unknown_key_is_a_config_error():
    with pytest.raises(ConfigError, match="horizn.*did you mean 'horizon'"):
        DualArmPegInHoleEnv(horizn=10)


@pytest.mark.parametrize(
    "key, value",
    [("horizon", 0), ("force_limit", -1.0), ("offset", "up"), ("peg_target", [0.1, 0.2])],
)
def test_bad_values_are_config_errors(key, value):
    with pytest.raises(ConfigError, match=key):
        DualArmPegInHoleEnv(**{key: value})


def test_socket_geometry_is_checked_against_its_urdf():
    with pytest.raises(ConfigError, match="socket_hole.*socket.urdf"):
        DualArmPegInHoleEnv(socket_hole=0.06)


def test_info_keys_reward_terms_and_truncation():
    e = DualArmPegInHoleEnv(horizon=5)
    try:
        obs, info = e.reset(seed=1)
        assert {"distance", "is_success"} <= set(info)
        assert info["distance"] == pytest.approx(np.linalg.norm(obs[0:3] - obs[6:9]), abs=1e-6)
        a = np.array([1.0, -2.0, 3.0, 0.5, 0.0, -1.0], np.float32)
        for t in range(5):
            obs, reward, terminated, truncated, info = e.step(a)
            assert set(info) >= {"distance", "is_success", "reward_terms", "physics_blowup"}
            terms = info["reward_terms"]
            assert set(terms) == {"distance", "velocity", "force", "terminal"}
            assert all(isinstance(v, float) for v in terms.values())
            assert reward == pytest.approx(sum(terms.values()))
            d = np.linalg.norm(obs[0:3].astype(float) - obs[6:9])
            assert info["distance"] == pytest.approx(d, abs=1e-6)
            assert terms["distance"] == pytest.approx(-d, abs=1e-6)
            speed = np.linalg.norm(obs[3:6]) + np.linalg.norm(obs[9:12])
            assert terms["velocity"] == pytest.approx(-0.1 * speed, abs=1e-6)
            assert terms["force"] == pytest.approx(
                -1e-3 * (np.linalg.norm(a[:3]) + np.linalg.norm(a[3:]))
            )
            assert info["is_success"] == (info["distance"] < CFG["success_threshold"])
            assert not terminated and info["physics_blowup"] is False
            assert truncated == (t == 4)
            assert terms["terminal"] == (pytest.approx(-10 * d, abs=1e-5) if t == 4 else 0.0)
    finally:
        e.close()


def test_render_shape_and_content():
    e = DualArmPegInHoleEnv(render_mode="rgb_array")
    try:
        e.reset(seed=0)
        img = e.render()
        assert img.shape == (CFG["render_height"], CFG["render_width"], 3)
        assert img.dtype == np.uint8
        assert img.std() > 10  # a scene, not a blank frame
        e.step(np.full(6, 10.0, np.float32))
        for _ in range(30):
            e.step(np.full(6, 10.0, np.float32))
        assert np.abs(e.render().astype(int) - img).sum() > 0  # the arms moved
    finally:
        e.close()
    assert DualArmPegInHoleEnv(horizon=1).render() is None  # render_mode None


# --- actions -----------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_rejected(env, bad):
    env.reset(seed=0)
    a = np.zeros(6, np.float32)
    a[4] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(a)


def test_wrong_action_shape_is_rejected(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="6 numbers"):
        env.step(np.zeros(5))


def test_actions_are_clipped_to_the_force_limit(env):
    lim = CFG["force_limit"]
    big = np.array([100.0, -50.0, 30.0, -1e6, 20.0, -11.0], np.float32)
    clipped = np.clip(big, -lim, lim)
    env.reset(seed=2)
    assert np.allclose(env.held_torques(big), env.held_torques(clipped))
    assert not np.allclose(env.held_torques(big), env.held_torques(clipped * 0.5))
    *_, info = env.step(big)
    want = -1e-3 * (np.linalg.norm(clipped[:3]) + np.linalg.norm(clipped[3:]))
    assert info["reward_terms"]["force"] == pytest.approx(want)
    # the physics sees the clipped force
    a = _run(env, 2, [big] * 20)
    b = _run(env, 2, [clipped] * 20)
    assert np.array_equal(a, b)


def test_force_moves_the_reference_point_along_it(env):
    obs, _ = env.reset(seed=4)
    a = np.zeros(6, np.float32)
    a[5] = 5.0  # peg up
    a[0] = -5.0  # socket towards -x
    for _ in range(40):
        new, *_ = env.step(a)
    for i, direction in ((0, [-1.0, 0.0, 0.0]), (6, [0.0, 0.0, 1.0])):
        moved = new[i : i + 3].astype(float) - obs[i : i + 3]
        assert np.linalg.norm(moved) > 0.005
        assert moved @ direction > 0.8 * np.linalg.norm(moved)  # mostly along the force


# --- state -------------------------------------------------------------------------------------


def test_start_geometry_matches_the_prototype(env):
    """docs/environment.md: peg tip ~17.5 cm above and ~23 cm to the -y side of the socket
    reference point."""
    rel = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        rel.append(obs[6:9] - obs[0:3])
    rel = np.array(rel)
    assert np.allclose(rel[:, 2], 0.175, atol=1e-4)  # noise is horizontal only
    assert abs(rel[:, 1].mean() + 0.23) < 0.03
    assert np.abs(rel[:, :2]).max() <= 0.23 + 2 * CFG["start_noise"] + 1e-6


def test_start_targets_are_perturbed_within_the_noise_square(env):
    p = []
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        p.append(np.concatenate([obs[0:3], obs[6:9]]))
    p = np.array(p)
    spread = p.max(0) - p.min(0)
    n = CFG["start_noise"]
    assert np.all(spread[[0, 1, 3, 4]] > n) and np.all(spread[[0, 1, 3, 4]] <= 2 * n + 1e-6)
    assert np.all(spread[[2, 5]] < 1e-5)  # heights fixed
    assert np.allclose(p[:, 3:].mean(0)[:2], np.array(CFG["peg_target"][:2]), atol=0.02)


def test_zero_action_holds_both_objects(env):
    for seed in (0, 7):
        obs0, _ = env.reset(seed=seed)
        worst = 0.0
        for _ in range(250):
            obs, _, terminated, truncated, _ = env.step(_zero())
            moved = np.abs(obs - obs0)[[0, 1, 2, 6, 7, 8]].max()
            worst = max(worst, moved)
        assert truncated and not terminated
        assert worst < 0.01


def test_several_environments_in_one_process_are_independent(env):
    """Each environment has its own physics client; every query must go to it (regression: a
    positional client id once reached calculateInverseDynamics as its `flags`)."""
    others = [DualArmPegInHoleEnv() for _ in range(3)]
    try:
        assert len({e.client for e in [env, *others]}) == 4
        for e in others:
            obs0, _ = e.reset(seed=1)
            for _ in range(100):
                obs, *_ = e.step(_zero())
            assert np.abs(obs - obs0).max() < 1e-4
    finally:
        for e in others:
            e.close()


def test_reference_points_match_the_bodies(env):
    """Observed points = peg bottom centre and hole bottom centre of the actual bodies."""
    cid, b = env.client, env.bodies
    h, inertial = CFG["peg_height"], pb.getDynamicsInfo(b["socket"], -1, physicsClientId=cid)[3]
    obs, _ = env.reset(seed=3)
    # at the start the objects are upright: bottom centre = AABB centre in x, y, AABB bottom in z
    lo, hi = map(np.array, pb.getAABB(b["peg"], -1, physicsClientId=cid))
    assert np.allclose(obs[6:9], [*(lo + hi)[:2] / 2, lo[2]], atol=1e-5)
    lo, hi = map(np.array, pb.getAABB(b["socket"], -1, physicsClientId=cid))
    margin = (hi - lo)[0] - 0.15  # this AABB is padded by the collision margin
    assert 0 <= margin < 0.004
    assert np.allclose(obs[0:3], [*(lo + hi)[:2] / 2, lo[2] + margin / 2], atol=1e-5)
    # during an insertion (contacts, tilts): from the base poses and the geometry, and from the
    # arms' grasp frames
    ctrl = ScriptedInserter()
    ctrl.reset()
    for t in range(env.horizon):
        obs, *_ = env.step(ctrl(obs))
        if t % 10 == 0:
            pos, orn = pb.getBasePositionAndOrientation(b["peg"], physicsClientId=cid)
            bottom = pb.multiplyTransforms(pos, orn, [0, 0, -h / 2], [0, 0, 0, 1])[0]
            assert np.allclose(obs[6:9], bottom, atol=1e-5)
            pos, orn = pb.getBasePositionAndOrientation(b["socket"], physicsClientId=cid)
            link = pb.multiplyTransforms(pos, orn, [-x for x in inertial], [0, 0, 0, 1])[0]
            assert np.allclose(obs[0:3], link, atol=1e-5)
            g = env.grasp_reference_points()
            assert np.allclose(g, [obs[0:3], obs[6:9]], atol=1e-3)


def test_observed_velocity_is_the_rate_of_the_observed_position(env):
    obs, _ = env.reset(seed=5)
    a = np.array([3.0, -2.0, 1.0, -1.0, 4.0, -3.0], np.float32)
    err = []
    for _ in range(60):
        new, *_ = env.step(a)
        rate = (new[[0, 1, 2, 6, 7, 8]].astype(float) - obs[[0, 1, 2, 6, 7, 8]]) / env.time_step
        err.append(np.abs(rate - new[[3, 4, 5, 9, 10, 11]]).max())
        obs = new
    assert np.abs(obs[[3, 4, 5, 9, 10, 11]]).max() > 0.02  # it moved
    assert np.median(err) < 2e-3 and max(err) < 1e-2


def test_physics_blowup_terminates_with_a_finite_penalty():
    e = DualArmPegInHoleEnv(blowup_limit=0.55)  # the peg starts at z = 0.6: "absurd" at once
    try:
        obs0, _ = e.reset(seed=0)
        obs, reward, terminated, truncated, info = e.step(_zero())
        assert terminated and info["physics_blowup"] and not info["is_success"]
        assert np.array_equal(obs, obs0) and np.isfinite(reward)
        assert reward == pytest.approx(-11 * info["distance"], rel=1e-6)
    finally:
        e.close()


# --- reset ------------------------------------------------------------------------------------


def test_same_seed_same_episode_different_seed_different(env):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-10, 10, size=(60, 6)).astype(np.float32)
    a = _run(env, 11, actions)
    _run(env, 12, actions[:30])  # something else in between
    b = _run(env, 11, actions)
    assert np.array_equal(a, b)
    c = _run(env, 13, actions)
    assert not np.allclose(a[0], c[0])
    fresh = DualArmPegInHoleEnv()
    try:
        assert np.array_equal(_run(fresh, 11, actions), a)
    finally:
        fresh.close()


def test_offset_shifts_both_starts_vertically(env):
    base, _ = env.reset(seed=6)
    low, info = env.reset(seed=6, options={"offset": -0.2})
    assert info["offset"] == -0.2
    shift = low.astype(float) - base
    assert np.allclose(shift[[2, 8]], -0.2, atol=1e-5)
    assert np.allclose(shift[[0, 1, 6, 7]], 0.0, atol=1e-5)
    again, info = env.reset(seed=6)  # back to the configured offset
    assert info["offset"] == 0.0 and np.array_equal(again, base)
    other = DualArmPegInHoleEnv(offset=0.05)
    try:
        up, _ = other.reset(seed=6)
        assert np.allclose(up[[2, 8]].astype(float) - base[[2, 8]], 0.05, atol=1e-5)
    finally:
        other.close()


def test_unreachable_offset_names_it_and_the_reachable_range(env):
    msg = r"offset=0\.2 m is unreachable.*reachable offsets"
    with pytest.raises(ConfigError, match=msg) as exc:
        env.reset(seed=0, options={"offset": 0.2})
    lo, hi = env.reachable_offsets()
    assert lo < 0 < hi
    assert f"[{lo:+.2f}, {hi:+.2f}]" in str(exc.value) and "\n" not in str(exc.value)
    # the range is honest: its ends work, one step beyond does not
    for ok in (lo, hi):
        env.reset(seed=0, options={"offset": ok})
    for bad in (lo - 0.01, hi + 0.01):
        with pytest.raises(ConfigError):
            env.reset(seed=0, options={"offset": bad})
    with pytest.raises(ConfigError, match="offset=-5"):
        DualArmPegInHoleEnv(offset=-5.0)


def test_offset_checks_leave_a_running_episode_alone(env):
    rng = np.random.default_rng(1)
    actions = rng.uniform(-10, 10, size=(40, 6)).astype(np.float32)
    plain = _run(env, 8, actions)
    obs, _ = env.reset(seed=8)
    out = [obs]
    for t, a in enumerate(actions):
        if t == 20:
            env.reachable_offsets(step=0.1)
            with pytest.raises(ConfigError):
                env.reset(options={"offset": 0.5})
        obs, *_ = env.step(a)
        out.append(obs)
    assert np.array_equal(np.array(out), plain)


def test_reset_does_not_reload_bodies(env):
    env.reset(seed=0)
    n = pb.getNumBodies(physicsClientId=env.client)
    for s in range(3):
        env.reset(seed=s)
    assert pb.getNumBodies(physicsClientId=env.client) == n == 5


# --- task ------------------------------------------------------------------------------------


def test_peg_beside_the_socket_at_hole_height_is_no_success(env):
    """Success means the peg's bottom within 1 cm of the hole's bottom centre: a peg pressed
    against the outside of the ring wall at the same height is ~10 cm away, not a success."""
    obs, _ = env.reset(seed=0)
    p_s0 = obs[0:3].copy()
    for t in range(env.horizon):
        p_s, v_s, p_p, v_p = obs[0:3], obs[3:6], obs[6:9], obs[9:12]
        beside = (0.0, -0.13, 0.0) if t < 150 else (0.0, -0.05, 0.0)  # then push at the wall
        f_p = 500 * (p_s + beside - p_p) - 20 * v_p
        f_s = 500 * (p_s0 - p_s) - 20 * v_s
        obs, _, _, truncated, info = env.step(np.concatenate([f_s, f_p]).astype(np.float32))
    rel = obs[6:9] - obs[0:3]
    assert truncated
    assert abs(rel[2]) < 0.015  # at the height of the hole's bottom
    half_outer = CFG["socket_hole"] / 2 + CFG["socket_box"][1]  # hole + one wall
    assert np.hypot(*rel[:2]) == pytest.approx(half_outer + CFG["peg_radius"], abs=0.004)
    assert info["distance"] >= 0.01 and info["is_success"] is False


def test_linear_consensus_halves_the_distance(env):
    ctrl = LinearConsensus(k=100.0, c=10.0)
    for seed in (0, 1):
        res = rollout(env, ctrl, seed=seed)
        assert res["final_distance"] <= 0.5 * res["distance"][0]


def test_scripted_inserter_inserts_fast(env):
    ctrl = ScriptedInserter()
    results = [rollout(env, ctrl, seed=s) for s in range(3)]
    assert sum(r["is_success"] for r in results) >= 2
    assert all(not r["physics_blowup"] for r in results)


def test_success_means_within_the_tasks_one_centimetre():
    """The task (paper, docs/environment.md): success = final distance below 1 cm. A scripted
    inserter that stops its descent 2 cm above the hole's bottom ends near 2 cm: not a success
    at 1 cm, a success if the threshold were 3 cm; the full descent ends well within 1 cm."""
    assert CFG["success_threshold"] == 0.01
    shallow = ScriptedInserter(depth=0.02)
    for threshold, shallow_succeeds in ((CFG["success_threshold"], False), (0.03, True)):
        e = DualArmPegInHoleEnv(success_threshold=threshold)
        try:
            full = rollout(e, ScriptedInserter(), seed=0)
            near = rollout(e, shallow, seed=0)
        finally:
            e.close()
        assert full["is_success"] and full["final_distance"] < 0.005
        assert 0.015 < near["final_distance"] < 0.025
        assert near["is_success"] is shallow_succeeds


@pytest.mark.slow
def test_scripted_inserter_solves_the_task_in_most_episodes(env):
    """The prototype's scripted inserter succeeded in 20 of 20 seeded episodes."""
    ctrl = ScriptedInserter()
    successes = sum(rollout(env, ctrl, seed=s)["is_success"] for s in range(20))
    assert successes >= 16


@pytest.mark.slow
def test_linear_consensus_rarely_inserts(env):
    """docs/environment.md: linear consensus (k=100, c=10) inserts in at most 9 of 20, else hits
    the wall."""
    ctrl = LinearConsensus(k=100.0, c=10.0)
    results = [rollout(env, ctrl, seed=s) for s in range(20)]
    assert sum(r["is_success"] for r in results) <= 9
    walls = [r for r in results if not r["is_success"]]
    assert np.median([r["final_distance"] for r in walls]) == pytest.approx(0.098, abs=0.01)


def test_scripted_phases(env):
    ctrl = ScriptedInserter()
    obs, _ = env.reset(seed=0)
    ctrl.reset()
    assert ctrl.phase == "hover" and ctrl.h == pytest.approx(0.10)
    hs = []
    for _ in range(env.horizon):
        obs, *_ = env.step(ctrl(obs))
        hs.append(ctrl.h)
    assert ctrl.phase == "descend" and ctrl.h == pytest.approx(-0.005)
    drops = -np.diff(hs)
    assert drops.max() == pytest.approx(0.3 * env.time_step, rel=1e-6)  # 0.3 m/s
    ctrl.reset()
    assert ctrl.phase == "hover"


# --- demo --------------------------------------------------------------------------------------


def test_dualarm_demo_writes_gif_and_distances(tmp_path):
    import csv

    import imageio.v3 as iio

    from cnfctl.config import compose
    from cnfctl.experiments.demos.dualarm_demo import run_demo

    out = tmp_path / "demo"
    cfg = compose(
        "dualarm",
        [
            "env.horizon=30",
            "gif_every=10",
            "episodes=2",
            "seed=4",
            "demo_controller=linear",
            f"out={out}",
        ],
    )
    result = run_demo(cfg)
    assert result.out == out and result.episodes == 2 and len(result.final_distances) == 2
    frames = iio.imread(result.gif, index=None)
    assert frames.shape[0] == 4 and frames.shape[1:3] == (CFG["render_height"], CFG["render_width"])
    with result.distances.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 31
    assert [int(r["seed"]) for r in rows[::31]] == [4, 5]
    last = rows[30]
    assert float(last["distance"]) == pytest.approx(result.final_distances[0])
    assert float(rows[0]["distance"]) > float(last["distance"])  # consensus pulls them together
    assert (out / "config.yaml").is_file()
    with pytest.raises(ConfigError, match="not empty"):
        run_demo(cfg)
    with pytest.raises(ConfigError, match="demo_controller='pid'"):
        run_demo(compose("dualarm", ["demo_controller=pid", f"out={tmp_path / 'x'}"]))


def test_best_effort_starts_reach_what_the_arms_can_and_report_it() -> None:
    """start=best_effort: reachable offsets start exactly as with start=exact; beyond the peg
    arm's reach the socket still rises the full offset while the peg gets ~0.1 m up, and the
    reset reports both (info["start_dz"]) and the initial gap p_p − p_s."""
    exact = DualArmPegInHoleEnv()
    best = DualArmPegInHoleEnv(start="best_effort")
    try:
        o1, i1 = exact.reset(seed=4, options={"offset": -0.1})
        o2, i2 = best.reset(seed=4, options={"offset": -0.1})
        assert np.array_equal(o1, o2) and i1["start_dz"] == pytest.approx([-0.1, -0.1], abs=1e-6)
        obs, info = best.reset(seed=4, options={"offset": 0.3})
        dz_socket, dz_peg = info["start_dz"]
        assert dz_socket == pytest.approx(0.3, abs=1e-3)
        assert 0.08 < dz_peg < 0.15
        gap = np.asarray(obs[6:9] - obs[0:3], dtype=float)
        assert info["start_gap"] == pytest.approx(gap.tolist(), abs=1e-6)
        assert abs(gap[2]) < 0.06  # the peg starts about level with the socket, not 17.5 cm above
        with pytest.raises(ConfigError, match="unreachable"):
            exact.reset(seed=4, options={"offset": 0.3})
    finally:
        exact.close()
        best.close()


def test_unknown_start_mode_is_one_line() -> None:
    with pytest.raises(ConfigError, match="start='nearest' is unknown"):
        DualArmPegInHoleEnv(start="nearest")
