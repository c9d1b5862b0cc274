"""The compiled options episode (``nav_kernels._options_episode``) is its Python
specification, the options' steppers driven by ``NavigationAgent.episode_steps``, bit for
bit: episodes, recorded traces, the navigation table, the transition counts, the funnelling
statistics and every option's learner (table, clock, runs, random stream); and the two paths
mix in one agent, with checkpoints in between."""

from __future__ import annotations

import numpy as np
import pytest

from soda.experiments.nav_commands import _benchmark_features
from soda.learn.explore import ExploreConfig, explore
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.learn.trajectory_following import TFParams
from soda.sim.env import resolve_task

EPISODE_FIELDS = ("steps", "decisions", "reward", "success", "stalls")
TRACE_FIELDS = ("poses", "decision_steps", "decision_winners", "decision_actions", "hc_steps")


@pytest.fixture(scope="module")
def grown(tmaze):
    return Percept(explore(tmaze, ExploreConfig(steps=20_000, seed=3)).gng)


def _assert_same_agents(a: NavigationAgent, b: NavigationAgent) -> None:
    assert (a.clock, a.episodes) == (b.clock, b.episodes)
    la, lb = a.navigation_learner, b.navigation_learner
    assert la.states() == lb.states() and la.steps == lb.steps
    np.testing.assert_array_equal(la._q[: la.n_states()], lb._q[: lb.n_states()])
    assert a.transition_counts() == b.transition_counts()
    assert a.stats.to_json() == b.stats.to_json()
    collections = [(a.tf, b.tf)] + ([(a.hc, b.hc)] if a.hc is not None else [])
    for ca, cb in collections:
        assert list(ca) == list(cb)  # the same options, created in the same order
        for (_, oa), (_, ob) in zip(ca.items(), cb.items(), strict=True):
            ra, rb = oa.learner, ob.learner
            assert ra.states() == rb.states()
            np.testing.assert_array_equal(ra._q[: ra.n_states()], rb._q[: rb.n_states()])
            assert (ra.steps, oa.episodes) == (rb.steps, ob.episodes)
            assert ra._rng.bit_generator.state == rb._rng.bit_generator.state


def _assert_same_episodes(ea, eb) -> None:
    assert [getattr(ea, f) for f in EPISODE_FIELDS] == [getattr(eb, f) for f in EPISODE_FIELDS]
    assert (ea.trace is None) == (eb.trace is None)
    if ea.trace is not None:
        for f in TRACE_FIELDS:
            np.testing.assert_array_equal(getattr(ea.trace, f), getattr(eb.trace, f))


@pytest.mark.parametrize("condition", ["A1", "TF"])
def test_compiled_options_episodes_equal_the_steppers(tmaze, grown, condition):
    # A start near the goal: episodes that reach it, with the goal cutting TF and HC off.
    task = resolve_task(tmaze, start=[5.0, 3.0, -90.0], goal="bottom", max_steps=600)
    a = NavigationAgent(tmaze, task, grown, condition, seed=5)
    b = NavigationAgent(tmaze, task, grown, condition, seed=5)
    runs = []
    for e in range(12):
        record = e % 3 == 0
        runs.append((a.run_episode(record=record), b.run_episode(record=record, reference=True)))
    for ea, eb in runs:
        _assert_same_episodes(ea, eb)
    assert any(ea.success for ea, _ in runs) and not all(ea.success for ea, _ in runs)
    _assert_same_agents(a, b)


def test_compiled_options_episodes_with_variant_parameters(tmaze):
    """A thesis-sized built feature map (91 units), and the options' variants: eq. 3.12's
    absolute stop, the exit termination, the stall rule, no stall limit, Top-5 HC states."""
    percept = Percept(_benchmark_features(tmaze, 91, 0))
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=800)
    tf = TFParams(stall_limit=None, max_steps=300)
    hc = HCParams(stop="abs", end_on_exit=True, stop_when_stalled=True, top_n=5, max_steps=200)
    a, b = (NavigationAgent(tmaze, task, percept, "A1", 3, None, tf, hc) for _ in range(2))
    for _ in range(4):
        _assert_same_episodes(a.run_episode(), b.run_episode(reference=True))
    _assert_same_agents(a, b)


def test_compiled_and_python_episodes_mix_with_checkpoints(tmaze, grown, tmp_path):
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=700)
    one = NavigationAgent(tmaze, task, grown, "A1", seed=8)
    for ref in (True, False, False, True, False):
        one.run_episode(reference=ref)
        if ref:
            assert len(one.tf) > 0  # the Python side, read between the two kinds of episode
    one.save(tmp_path / "ckpt")
    resumed = NavigationAgent(tmaze, task, grown, "A1", seed=8)
    resumed.restore(tmp_path / "ckpt")
    plain = NavigationAgent(tmaze, task, grown, "A1", seed=8)
    for _ in range(5):
        plain.run_episode(reference=True)
    for _ in range(2):
        _assert_same_episodes(resumed.run_episode(), plain.run_episode(reference=True))
    _assert_same_agents(resumed, plain)


@pytest.mark.parametrize("condition", ["A0", "A1"])
def test_episode_arguments_are_typed_from_a_fingerprint(tmaze, grown, condition):
    """What ``a0_episode`` and ``options_episode`` hand numba, apart from the objects they
    pass on their own, is made of arrays and numbers only: numba types it in C from a cached
    fingerprint instead of in Python, element by element, on every episode (plumbing; a
    Generator or typed Dict put back into these tuples would fail here)."""
    from numba import _dispatcher

    from soda.learn.nav_kernels import _split_nav, _split_store

    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=300)
    agent = NavigationAgent(tmaze, task, grown, condition, 4)
    agent.run_episode()
    ag = agent._a0_args(False)
    nav0 = _split_nav(ag[3])[0]
    parts = [ag[:3], nav0, ag[4:]]
    if condition == "A1":
        compiled = agent._compiled
        tf, hc = compiled.args(task.max_steps)
        for opts in (tf, hc):
            store0 = _split_store(opts[0])[0]
            parts += [store0, opts[1:]]
        parts += [compiled.percept_args(), agent._world_args(), agent._task_args()]
    for part in parts:
        _dispatcher.compute_fingerprint(part)  # raises NotImplementedError otherwise
    with pytest.raises(NotImplementedError):
        _dispatcher.compute_fingerprint(ag[3])  # the learner's own tuple, with its Generator
