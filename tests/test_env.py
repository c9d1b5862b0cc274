"""The Gymnasium navigation envs (soda.sim.env): API conformance, the Sec. 6.1 task, batching."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from realmaps import REAL_MAPS, shared_maps_dir

from soda.sim.env import (
    NavRewards,
    SodaNavEnv,
    SodaNavVectorEnv,
    nav_reward,
    register_envs,
    resolve_task,
)
from soda.sim.mapio import builtin_map_names, load_map
from soda.sim.motor import A0

# T-Maze top corridor: y in [4.2, 5.8], x in [0.1, 9.9] (1.6 m wide, Sec. 4.2 decision).
TOP_LEFT = [0.9, 5.0, 0.0]


def _check(env: gym.Env) -> None:
    with warnings.catch_warnings():
        # Raised for envs built without gymnasium.make (no spec to re-make other modes from).
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(env)


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


# -- API conformance --------------------------------------------------------------------------


@pytest.mark.parametrize("continuous", [False, True], ids=["A0", "motor-vector"])
@pytest.mark.parametrize("name", builtin_map_names())
def test_check_env_on_every_builtin_map(name, continuous):
    env = SodaNavEnv(name, continuous_actions=continuous, render_mode="rgb_array")
    _check(env)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert max(frame.shape[:2]) <= 800


def test_check_env_on_a_real_map_without_task_metadata():
    # aces.pgm carries no starts/targets/tasks: the defaults (roomiest start, far goal) apply.
    name, kwargs = REAL_MAPS[0][:2]
    env = SodaNavEnv(load_map(shared_maps_dir() / name, **kwargs), render_mode="rgb_array")
    _check(env)
    _, info = env.reset(seed=0)
    assert info["distance_to_goal"] > env.task.goal_radius


def test_gymnasium_make_and_make_vec():
    register_envs()  # idempotent
    env = gym.make("soda/TMaze-v0")
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"ranges", "stall", "compass"}
    assert obs in env.observation_space
    assert env.unwrapped.task.max_steps == 10_000
    _check(env.unwrapped)
    _, reward, terminated, truncated, _ = env.step(0)
    assert reward == -1.0 and not terminated and not truncated

    aces = gym.make("soda/ACES4-v0").unwrapped
    assert aces.task.max_steps == 30_000 and aces.task.xy_bin == 10.0
    assert aces.observation_space["xy_bin"].nvec.tolist() == [4, 4]  # 40 m x 35 m in 10 m bins
    obs, _ = aces.reset(seed=0)
    assert obs["xy_bin"].tolist() == [3, 1]  # start (38.7, 19.5)

    envs = gym.make_vec("soda/TMaze-v0", num_envs=2)
    assert isinstance(envs.unwrapped, SodaNavVectorEnv)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = envs.reset(seed=0)
    assert obs in envs.observation_space and obs["ranges"].shape == (2, 180)


# -- the task (Sec. 6.1) ---------------------------------------------------------------------


def test_nav_reward_hand_computed():
    reached = np.array([True, True, False, False])
    stall = np.array([False, True, True, False])
    assert nav_reward(reached, stall, NavRewards()).tolist() == [0.0, 0.0, -6.0, -1.0]


def test_same_seed_same_episode_bit_for_bit():
    env = SodaNavEnv("tmaze")
    actions = np.random.default_rng(0).integers(0, 4, 50)

    def episode(seed):
        out = [env.reset(seed=seed)[0]]
        out += [env.step(int(a))[0] for a in actions]
        return out

    first, again, other = episode(7), episode(7), episode(8)
    assert all(_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not np.array_equal(first[-1]["ranges"], other[-1]["ranges"])
    # An unseeded reset continues the noise streams: a new episode, not a replay.
    assert not np.array_equal(env.reset()[0]["ranges"], first[0]["ranges"])


def test_goal_reached_terminates_with_reward_zero():
    # Goal 1 m straight ahead with a 0.5 m radius: about 20 forward steps of 25 mm.
    env = SodaNavEnv("tmaze", start=TOP_LEFT, goal=[1.9, 5.0], goal_radius=0.5)
    _, info = env.reset(seed=3)
    rewards = []
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(0)
        rewards.append(reward)
        if terminated:
            break
    assert terminated and not truncated
    assert rewards[-1] == 0.0 and set(rewards[:-1]) == {-1.0}
    assert 15 <= len(rewards) <= 25
    assert info["distance_to_goal"] <= 0.5


def test_a_stall_earns_the_stall_reward_and_does_not_move():
    # Facing the top wall 0.8 m away (0.6 m of free travel for the 0.2 m disc).
    env = SodaNavEnv("tmaze", start=[0.9, 5.0, 90.0], motor_noise=False, laser_noise=False)
    env.reset(seed=0)
    stalls = 0
    for _ in range(40):
        before = env.world.poses[0].copy()
        obs, reward, terminated, _, info = env.step(0)
        assert not terminated
        if info["stall"]:
            stalls += 1
            assert obs["stall"] == 1 and reward == -6.0
            assert np.array_equal(info["pose"], before)
        else:
            assert obs["stall"] == 0 and reward == -1.0
    assert stalls >= 10  # 24 steps reach the wall, the rest stall


def test_truncation_at_max_steps_then_reset_returns_to_start():
    env = SodaNavEnv("tmaze", start=TOP_LEFT, max_steps=5)
    env.reset(seed=0)
    for t in range(1, 6):
        _, reward, terminated, truncated, info = env.step(2)  # turn on the spot
        assert reward == -1.0 and not terminated
        assert truncated == (t == 5) and info["steps"] == t
    _, info = env.reset()
    assert info["steps"] == 0 and info["pose"].tolist() == [0.9, 5.0, 0.0]


def test_continuous_action_is_a_motor_vector():
    kw = {"start": TOP_LEFT, "motor_noise": False, "laser_noise": False}
    discrete, continuous = (
        SodaNavEnv("tmaze", **kw),
        SodaNavEnv("tmaze", continuous_actions=True, **kw),
    )
    discrete.reset(seed=0)
    continuous.reset(seed=0)
    for a in (0, 2, 1, 3):
        d = discrete.step(a)
        c = continuous.step(A0[a].astype(np.float32))
        assert _equal(d[0], c[0]) and d[1:4] == c[1:4]
    before = continuous.world.poses[0].copy()
    _, _, _, _, info = continuous.step(np.array([0.5, 0.0], dtype=np.float32))
    moved = np.hypot(*(info["pose"][:2] - before[:2]))
    assert moved == pytest.approx(0.0125)  # half of a 25 mm drive unit


# -- the vector env ---------------------------------------------------------------------------


def test_vector_robot_k_replays_single_env_with_robot_id_k_across_autoresets():
    k_envs, steps, seed = 3, 40, 11
    kw = {"start": TOP_LEFT, "max_steps": 12}  # several truncations and autoresets
    actions = np.random.default_rng(1).integers(0, 4, (steps, k_envs))
    vec = SodaNavVectorEnv(k_envs, "tmaze", **kw)
    vobs, _ = vec.reset(seed=seed)
    vsteps = [vec.step(actions[t]) for t in range(steps)]
    n_resets = sum(int(s[3].sum()) for s in vsteps)
    assert n_resets >= k_envs * 3

    for k in range(k_envs):
        env = SodaNavEnv("tmaze", robot_id=k, **kw)
        obs, _ = env.reset(seed=seed)
        assert _equal(obs, {key: v[k] for key, v in vobs.items()})
        done = False
        for t in range(steps):
            if done:  # NEXT_STEP autoreset: the vector env ignored this action and reset
                obs, info = env.reset()
                reward, terminated, truncated = 0.0, False, False
            else:
                obs, reward, terminated, truncated, info = env.step(int(actions[t, k]))
            v_obs, v_rew, v_term, v_trunc, v_info = vsteps[t]
            assert _equal(obs, {key: v[k] for key, v in v_obs.items()}), (k, t)
            assert (reward, terminated, truncated) == (v_rew[k], v_term[k], v_trunc[k])
            assert np.array_equal(info["pose"], v_info["pose"][k])
            assert info["steps"] == v_info["steps"][k]
            done = terminated or truncated


def test_vector_autoreset_after_goal():
    # Robot 0 starts inside the goal disc, robot 1 does not.
    vec = SodaNavVectorEnv(2, "tmaze", start=TOP_LEFT, goal=[1.1, 5.0], goal_radius=0.5)
    vec.reset(seed=0)
    vec.world.poses[1] = [3.0, 5.0, 0.0]  # robot 1 moved away before the first step
    _, rewards, terminated, truncated, _ = vec.step(np.array([2, 2]))
    assert terminated.tolist() == [True, False] and rewards.tolist() == [0.0, -1.0]
    obs, rewards, terminated, truncated, info = vec.step(np.array([0, 2]))
    assert rewards.tolist() == [0.0, -1.0]  # robot 0: the reset step
    assert not terminated.any() and not truncated.any()
    assert info["pose"][0].tolist() == TOP_LEFT and info["steps"].tolist() == [0, 2]
    assert obs["stall"][0] == 0 and obs in vec.observation_space
    _, _, terminated, _, _ = vec.step(np.array([2, 2]))
    assert terminated.tolist() == [True, False]  # a new episode, again inside the goal disc


def test_vector_continuous_actions_and_spaces():
    vec = SodaNavVectorEnv(4, "aces4", continuous_actions=True)
    assert vec.single_action_space == gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    assert vec.action_space.shape == (4, 2)
    assert vec.single_observation_space["xy_bin"].nvec.tolist() == [4, 4]
    obs, _ = vec.reset(seed=5)
    vec.action_space.seed(0)
    for _ in range(5):
        obs, rewards, *_ = vec.step(vec.action_space.sample())
        assert obs in vec.observation_space and rewards.shape == (4,)


def test_the_time_out_is_a_map_fact_read_by_resolve_task():
    from dataclasses import replace

    aces = load_map("aces4")
    assert aces.meta["timeout_steps"] == 30_000  # Sec. 6.3, in maps/aces4.yaml
    assert resolve_task(aces).max_steps == 30_000
    assert resolve_task(aces, max_steps=123).max_steps == 123
    # The name decides nothing: the same floor under another name keeps its time-out, and a
    # map called aces-something without the fact gets the thesis's default.
    renamed = replace(aces, meta={**aces.meta, "name": "my-floor"})
    assert resolve_task(renamed).max_steps == 30_000
    tmaze = load_map("tmaze")
    bare = replace(tmaze, meta={**tmaze.meta, "name": "aces-like"})
    assert bare.name == "aces-like" and "timeout_steps" not in bare.meta
    assert resolve_task(bare).max_steps == 10_000
    assert gym.make("soda/ACES4-v0").unwrapped.task.max_steps == 30_000
