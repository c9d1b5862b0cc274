"""SODA's abstraction as Gymnasium envs (soda.learn.smdp_env) and the registered ids."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import FlattenObservation

import soda
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import NavigationAgent
from soda.learn.sarsa import smdp_return
from soda.learn.smdp_env import SodaOptionEnv, default_gng
from soda.registration import ENV_IDS
from soda.sim.env import SodaNavEnv, SodaNavVectorEnv, resolve_task
from soda.sim.mapio import load_map


@pytest.fixture(scope="module")
def gng_path(tmp_path_factory):
    gng = explore(load_map("tmaze"), ExploreConfig(steps=20_000, seed=3)).gng
    return gng.save(tmp_path_factory.mktemp("gng") / "gng")


def _check(env: gym.Env) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(env)


def test_import_soda_registers_every_id_with_its_time_limit():
    assert soda.__name__ == "soda"
    for env_id, (_, kwargs) in ENV_IDS.items():
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == kwargs["max_steps"]
    assert gym.spec("soda/TMaze-v0").max_episode_steps == 10_000
    assert gym.spec("soda/ACES4-A1-v0").max_episode_steps == 30_000
    assert gym.spec("soda/TMaze-A1-v0").nondeterministic
    assert not gym.spec("soda/TMaze-v0").nondeterministic


def test_short_task_and_goal_conditioned_reset():
    env = gym.make("soda/TMaze-Short-v0")
    _, info = env.reset(seed=0)
    assert env.unwrapped.task.max_steps == 1_000
    assert info["distance_to_goal"] == pytest.approx(4.1)  # top_left -> junction
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):  # straight ahead, east, to the junction
        _, reward, terminated, truncated, info = env.step(0)
        steps += 1
    assert terminated and info["is_success"] and reward == 0.0
    assert 135 < steps < 155  # (4.1 - 0.5) m at 25 mm a step: 144, give or take the noise

    _, info = env.reset(options={"goal": "bottom"})
    assert info["distance_to_goal"] == pytest.approx(np.hypot(4.1, 4.1))
    _, info = env.reset(options={"start": "bottom", "goal": [5.0, 2.0]})
    assert info["pose"][:2].tolist() == [5.0, 0.9] and info["distance_to_goal"] == pytest.approx(
        1.1
    )
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"target": "bottom"})
    with pytest.raises(ValueError, match="no target named"):
        env.reset(options={"goal": "nowhere"})


def test_same_step_autoreset_matches_the_single_env():
    kw = {"start": "top_left", "goal": "junction", "max_steps": 40}
    vec = SodaNavVectorEnv(2, autoreset_mode="SameStep", **kw)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    single = SodaNavEnv(robot_id=1, **kw)
    obs, _ = vec.reset(seed=5)
    s_obs, _ = single.reset(seed=5)
    rng = np.random.default_rng(0)
    for t in range(100):
        a = rng.integers(0, 4, size=2)
        obs, rew, term, trunc, info = vec.step(a)
        s_obs, s_rew, s_term, s_trunc, _ = single.step(int(a[1]))
        assert rew[1] == s_rew and term[1] == s_term and trunc[1] == s_trunc
        if s_term or s_trunc:
            assert info["_final_obs"][1]
            assert np.array_equal(info["final_obs"][1]["ranges"], s_obs["ranges"])
            s_obs, _ = single.reset()
        assert np.array_equal(obs["ranges"][1], s_obs["ranges"]), t
    with pytest.raises(ValueError, match="autoreset_mode"):
        SodaNavVectorEnv(1, autoreset_mode="Disabled")
    made = gym.make_vec("soda/TMaze-v0", num_envs=2, autoreset_mode="SameStep")
    assert made.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert made.unwrapped.task.max_steps == 10_000  # the spec's max_episode_steps


def test_a1_env_check_env_tau_and_smdp_reward(gng_path):
    env = gym.make("soda/TMaze-A1-v0", gng=gng_path)
    assert env.spec.max_episode_steps == 10_000
    _check(env.unwrapped)
    frozen = gym.make("soda/TMaze-A1-v0", gng=gng_path, learn=False)
    _check(frozen.unwrapped)  # frozen options: the seeded step is deterministic too
    assert env.action_space.n == 4
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["tau"] == 0
    total = 0
    for a in (0, 2, 0, 3):
        obs, reward, terminated, truncated, info = env.step(a)
        assert info["tau"] >= 1 and len(info["rewards"]) == info["tau"]
        assert reward == sum(info["rewards"])  # gamma = 1 (Sec. 6.1)
        total += info["tau"]
        assert info["primitive_steps"] == total
        assert info["option"][0] in ("tf", "hc")
        u = env.unwrapped
        assert u.percept.ids[obs["winner"]] == info["winner_id"]
        if terminated or truncated:
            break
    assert info["is_success"] == terminated

    discounted = SodaOptionEnv(gng=gng_path, gamma=0.9)
    discounted.reset(seed=0)
    _, reward, *_, info = discounted.step(0)
    rho, discount = smdp_return(info["rewards"], 0.9)
    assert reward == pytest.approx(rho) and info["discount"] == pytest.approx(discount)
    assert discount == pytest.approx(0.9 ** info["tau"])


def test_a1_env_drives_the_option_engine_bit_for_bit(gng_path):
    """The env's actions are NavigationAgent.act_steps: the same seeds, the same trail."""
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.navigation import GoalWatch
    from soda.learn.options import drive

    env = SodaOptionEnv(gng=gng_path, seed=4)
    env.reset(seed=9)
    grid = load_map("tmaze")
    task = resolve_task(grid, max_steps=10_000)
    agent = NavigationAgent(grid, task, HomeostaticGNG.load(gng_path), "A1", 4)
    agent.world.seed = 9
    agent.world.reset(np.array([task.start]), steps=0)
    watch = GoalWatch(agent.world, task, task.max_steps, record=False)
    for a in (0, 0, 2, 1):
        _, reward, terminated, truncated, info = env.step(a)
        d = drive(agent.act_steps(a, watch, learn=True))
        assert d.rewards == info["rewards"] and reward == sum(d.rewards)
        assert np.array_equal(agent.world.poses, env.agent.world.poses)
        if terminated or truncated:
            break


def test_tf_env_top_n_flatten_and_bad_arguments(gng_path):
    env = gym.make("soda/TMaze-TF-v0", gng=gng_path, top_n=3)
    assert env.unwrapped.agent.hc is None  # TF alone: the ablation of Sec. 6.2
    obs, _ = env.reset(seed=1)
    assert obs["top_n"][0] == obs["winner"] and len(set(obs["top_n"].tolist())) == 3
    _, _, _, _, info = env.step(1)
    assert info["option"][0] == "tf"
    flat = FlattenObservation(gym.make("soda/TMaze-A1-v0", gng=gng_path))
    obs, _ = flat.reset(seed=0)
    assert obs.ndim == 1 and obs.sum() == 3  # one-hot winner, stall, compass
    primitive = FlattenObservation(gym.make("soda/TMaze-v0"))
    obs, _ = primitive.reset(seed=0)
    # The Dict's keys in sorted order: one-hot compass (8), ranges (180), one-hot stall (2).
    assert obs.shape == (8 + 180 + 2,) and obs[:8].sum() == 1 and obs[-2:].sum() == 1
    _check(primitive.unwrapped)
    aces = gym.make("soda/ACES4-A1-v0", gng=gng_path)  # any 180-beam feature set will do
    assert aces.spec.max_episode_steps == 30_000
    obs, _ = aces.reset(seed=0)
    assert obs["xy_bin"].tolist() == [3, 1] and obs in aces.observation_space  # Sec. 6.3 bins
    with pytest.raises(ValueError, match="condition"):
        SodaOptionEnv(gng=gng_path, condition="A0")
    with pytest.raises(ValueError, match="action must be"):
        e = SodaOptionEnv(gng=gng_path)
        e.reset(seed=0)
        e.step(4)


def test_options_loaded_from_a_checkpoint(gng_path, tmp_path):
    from soda.learn.gng import HomeostaticGNG

    grid = load_map("tmaze")
    task = resolve_task(grid, start="top_left", goal="junction", max_steps=600)
    agent = NavigationAgent(grid, task, HomeostaticGNG.load(gng_path), "A1", 2)
    agent.run_episode()
    agent.save(tmp_path / "agent")
    saved = json.loads((tmp_path / "agent" / "agent.json").read_text())["options"]
    assert saved
    env = SodaOptionEnv(gng=gng_path, options=tmp_path / "agent", learn=False)
    for name, episodes in saved.items():
        kind, *key = name.split("_")
        opt = (
            env.agent.tf.option(*map(int, key))
            if kind == "tf"
            else env.agent.hc.option(int(key[0]))
        )
        assert opt.episodes == episodes and opt.learner.n_states() > 0
    with pytest.raises(ValueError, match="not an agent checkpoint"):
        SodaOptionEnv(gng=gng_path, options=tmp_path)


def test_default_gng_is_trained_once_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SODA_GNG_CACHE", str(tmp_path))
    first = default_gng("tmaze", steps=3_000, seed=1)
    assert first.is_file() and first.parent == tmp_path / "tmaze-seed1-steps3000"
    stamp = first.stat().st_mtime_ns
    assert default_gng("tmaze", steps=3_000, seed=1) == first
    assert first.stat().st_mtime_ns == stamp  # loaded, not trained again
