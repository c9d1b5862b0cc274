"""A0 agents stepped in lockstep (``soda.learn.batch``) are the same agents run alone."""

from __future__ import annotations

import numpy as np
import pytest

from soda.learn.batch import run_a0_lockstep
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map


@pytest.fixture(scope="module")
def setups():
    """Two maps, three GNGs of different sizes, tasks with short time-outs."""
    tmaze, aces = load_map("tmaze"), load_map("aces4")
    percepts = [Percept(explore(tmaze, ExploreConfig(steps=8000, seed=s)).gng) for s in (1, 2)] + [
        Percept(explore(aces, ExploreConfig(steps=3000, seed=0)).gng)
    ]
    return [
        (tmaze, resolve_task(tmaze, max_steps=600), percepts[0]),
        (tmaze, resolve_task(tmaze, start="top_left", goal="bottom", max_steps=900), percepts[1]),
        (aces, resolve_task(aces, max_steps=500), percepts[2]),
    ]


def _agents(setups, seeds):
    return [
        NavigationAgent(grid, task, percept, "A0", seed)
        for seed in seeds
        for grid, task, percept in setups
    ]


def test_lockstep_agents_equal_agents_run_alone(setups):
    alone, batched = _agents(setups, (0, 7)), _agents(setups, (0, 7))
    for episode in range(4):
        record = episode == 3
        want = [a.run_episode(record) for a in alone]
        got = run_a0_lockstep(batched, record)
        for w, g in zip(want, got, strict=True):
            assert (g.steps, g.reward, g.success, g.stalls) == (
                w.steps,
                w.reward,
                w.success,
                w.stalls,
            )
            if record:
                assert np.array_equal(g.trace.poses, w.trace.poses)
                assert np.array_equal(g.trace.decision_winners, w.trace.decision_winners)
                assert np.array_equal(g.trace.decision_actions, w.trace.decision_actions)
    assert {w.steps for w in want} != {want[0].steps}  # the episodes did differ in length
    for a, b in zip(alone, batched, strict=True):
        assert a.clock == b.clock and a.episodes == b.episodes
        assert np.array_equal(a.world.poses, b.world.poses)
        assert a.transition_counts() == b.transition_counts()
        ta, tb = a.navigation_learner.table(), b.navigation_learner.table()
        assert ta.keys() == tb.keys()
        assert all(np.array_equal(ta[s], tb[s]) for s in ta)
        assert a.learner._rng.random() == b.learner._rng.random()


def test_lockstep_refuses_option_agents_and_duplicates(setups):
    grid, task, percept = setups[0]
    a0 = NavigationAgent(grid, task, percept, "A0", 0)
    with pytest.raises(ValueError, match="only once"):
        run_a0_lockstep([a0, a0])
    with pytest.raises(ValueError, match="agent 1 is a TF agent"):
        run_a0_lockstep([a0, NavigationAgent(grid, task, percept, "TF", 0)])
    assert run_a0_lockstep([]) == []
