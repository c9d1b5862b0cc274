"""A2 options over A1 and the A2 navigation agent (soda.learn.a2)."""

from __future__ import annotations

import numpy as np
import pytest

from soda.learn.a2 import (
    A1_ACTION,
    BUDGET,
    CAP,
    DONE,
    GATEWAY,
    GOAL,
    LEFT,
    REACHED,
    SEGMENT,
    A2Agent,
    A2Params,
)
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.learn.places import END, PATH, PLACE, build_abstraction
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map
from tests.test_places import ACTIONS, LENGTHS, make_trace


@pytest.fixture(scope="module")
def setup():
    grid = load_map("tmaze")
    percept = Percept(explore(grid, ExploreConfig(steps=20_000, seed=3)).gng)
    ids = percept.ids.tolist()
    assert len(ids) >= 7
    u = ids[:6]  # the hand trace of test_places with real unit ids
    tr = make_trace(u, ACTIONS, LENGTHS)
    task = resolve_task(grid, start="top_left", goal="bottom", max_steps=300)
    return grid, percept, task, u, tr


def fresh(setup, seed=0, **kw):
    grid, percept, task, u, tr = setup
    nav = NavigationAgent(grid, task, percept, "A1", seed)
    return A2Agent(nav, build_abstraction([tr]), seed, A2Params(**kw)), u


def test_options_and_initiation_sets(setup):
    agent, u = fresh(setup)
    ab = agent.abstraction
    # places {u0}, {u2, u3, u4}; paths u0 -> u2 and u4 -> END (test_places by hand)
    kinds = [(o.kind, o.element, o.target) for o in agent.options]
    assert kinds[:4] == [(GATEWAY, 0, u[0]), (GATEWAY, 1, u[4]), (SEGMENT, 0, u[2]),
                         (SEGMENT, 1, END)]  # fmt: skip
    assert [o.kind for o in agent.options[4:]] == [A1_ACTION] * 4
    # in u0 (a gateway, its place's only exit): only the path out of it
    assert [o.name for o in agent.available(u[0])] == [f"path 0 -> gateway {u[2]}"]
    # in u2 (entry of place 1): drive to the exit u4
    assert [o.name for o in agent.available(u[2])] == [f"place 1 -> gateway {u[4]}"]
    # in u4 (the exit): the path to the goal; in the path's interior u5: the same
    assert [o.name for o in agent.available(u[4])] == ["path 1 -> goal"]
    assert agent.available(u[5]) == agent.available(u[4])
    # every unit of the feature set has an element and at least one option
    for w in setup[1].ids.tolist():
        assert ab.element_of[w][0] in (PLACE, PATH)
        assert agent.available(w)
    seg0 = agent.options[2]
    assert agent.in_initiation(seg0, u[1]) and agent.in_initiation(seg0, u[0])
    assert not agent.in_initiation(seg0, u[2])
    g1 = agent.options[1]
    assert agent.in_initiation(g1, u[3]) and not agent.in_initiation(g1, u[4])
    assert agent.n_labels == max(len(agent.available(w)) for w in setup[1].ids.tolist())


def test_label_names_option_modulo(setup):
    agent, u = fresh(setup)
    s = (0, 0, u[2])
    avail = agent.available(u[2])
    for label in range(agent.n_labels):
        assert agent.option_of(s, label) is avail[label % len(avail)]


def test_episode_counts_and_trace(setup):
    agent, _u = fresh(setup, seed=1)
    ep = agent.run_episode(record=True)
    assert ep.steps == 300 or ep.success
    assert agent.clock == ep.steps
    assert 1 <= ep.decisions <= ep.a1_decisions
    tr = ep.trace
    assert len(tr.decision_steps) == ep.decisions
    assert np.all(np.diff(tr.decision_steps) > 0) and tr.decision_steps[0] == 0
    assert len(tr.poses) == ep.steps + 1
    # the decisions are options of the states they were taken in
    for w, k in zip(tr.decision_winners, tr.decision_actions, strict=True):
        assert agent.options[k] in agent.available(int(w))
    assert agent.learner.n_states() >= 1


def test_act_one_option_without_learning(setup):
    agent, _u = fresh(setup, seed=2, max_a1=2)
    agent.nav.world.reset(np.array([agent.nav.task.start]))
    o = agent.decide()
    before = {k: L.n_states() for k, L in agent.option_learners.items()}
    out, watch = agent.act(o, budget=200, record=True)
    assert out.option is o
    assert out.status in (REACHED, LEFT, CAP, GOAL, BUDGET, DONE)
    assert 1 <= out.a1_actions <= 2
    assert out.steps == watch.n_steps <= 200
    assert out.a1_starts[0] == 0 and len(out.a1_starts) == out.a1_actions
    if out.status == CAP:
        assert out.a1_actions == 2
    # learn=False: selection adds rows but no value changes
    for k, L in agent.option_learners.items():
        assert np.all(np.array(list(L.table().values()) or [[0.0]]) == 0.0), k
    assert set(before) == set(agent.option_learners)


def test_a2_needs_options_and_valid_params(setup):
    grid, percept, task, _u, tr = setup
    with pytest.raises(ValueError, match="over A1 actions"):
        A2Agent(NavigationAgent(grid, task, percept, "A0", 0), build_abstraction([tr]), 0)
    with pytest.raises(ValueError, match="max_a1"):
        A2Params(max_a1=0)
    with pytest.raises(ValueError, match="fail_reward"):
        A2Params(fail_reward=5.0)
