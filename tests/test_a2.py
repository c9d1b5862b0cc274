"""A2 options over A1 (and re-learned over A0) and the A2 navigation agent (soda.learn.a2)."""

from __future__ import annotations

import itertools
import json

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
    A2Option,
    A2Params,
)
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import (
    NavigationAgent,
    RecordedDecision,
    decisions_from_json,
    decisions_to_json,
)
from soda.learn.options import Percept, drive
from soda.learn.places import END, PATH, PLACE, build_abstraction
from soda.learn.trajectory_following import tf_actions
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map
from soda.sim.motor import A0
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
    assert kinds[:4] == [
        (GATEWAY, 0, u[0]),
        (GATEWAY, 1, u[4]),
        (SEGMENT, 0, u[2]),
        (SEGMENT, 1, END),
    ]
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


def test_a1_actions_everywhere_join_every_option_set(setup, tmp_path):
    """``a1_actions``: the four A1 actions follow the options in every ``O(s)`` (and stay
    alone where no option can start); the labels grow with them; a bootstrap seeds the A2
    learner's A1-action labels from the recorded A1 actions; a checkpoint says which."""
    plain, u = fresh(setup)
    agent, _ = fresh(setup, a1_actions=True)
    a1 = [o for o in agent.options if o.kind == A1_ACTION]
    most = 0
    for w in setup[1].ids.tolist():
        here = [o for o in plain.available(w) if o.kind != A1_ACTION]
        assert agent.available(w) == here + a1
        most = max(most, len(here))
    assert [o.name for o in agent.available(u[2])] == [
        f"place 1 -> gateway {u[4]}",
        *(f"A1 action {i}" for i in range(4)),
    ]
    assert agent.n_labels == most + 4
    seeded = agent.bootstrap([setup[4]])
    assert (
        seeded["executions"] > fresh(setup, bootstrap=True)[0].bootstrap([setup[4]])["executions"]
    )
    s0 = agent.nav.recorded_decisions(setup[4], True)[0]
    q = agent.learner.q(s0.state)
    avail = agent.available(agent.node(s0.state))
    label = avail.index(a1[s0.action])  # the recorded A1 action, now an A2 action there
    assert (
        q[label]
        > q[[k for k, o in enumerate(avail) if o.kind == A1_ACTION and o != a1[s0.action]]].max()
    )
    agent.save(tmp_path / "ck")
    with pytest.raises(ValueError, match="A1 actions"):
        plain.restore(tmp_path / "ck")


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


def _same_episode(ea, eb):
    """Two recorded A2 episodes are the same: counts, reward, poses."""
    assert (ea.steps, ea.decisions, ea.reward, ea.a1_decisions) == (
        eb.steps,
        eb.decisions,
        eb.reward,
        eb.a1_decisions,
    )
    assert np.array_equal(ea.trace.poses, eb.trace.poses)


@pytest.mark.parametrize("bootstrap", [False, True])
def test_a_saved_a2_agent_goes_on_exactly(setup, tmp_path, bootstrap):
    """``save`` then ``restore`` into a fresh agent: the next episode is the one the first
    agent runs (steps, rewards, decisions, the A2 learner's values); a foreign one refuses.
    A seeded agent's tables (and their pessimistic ``q_init``) come back too."""
    a, _ = fresh(setup, seed=4, bootstrap=bootstrap)
    if bootstrap:
        a.bootstrap([setup[4]])
    a.run_episode()
    a.save(tmp_path / "ck")
    b, _ = fresh(setup, seed=4, bootstrap=bootstrap)
    b.restore(tmp_path / "ck")
    assert b.learner.params == a.learner.params
    assert (b.clock, b.episodes) == (a.clock, a.episodes)
    ea, eb = a.run_episode(record=True), b.run_episode(record=True)
    _same_episode(ea, eb)
    s = a.nav.state()
    assert np.array_equal(a.learner.q(s), b.learner.q(s))
    other, _ = fresh(setup, seed=5)
    with pytest.raises(ValueError, match="not a checkpoint"):
        other.restore(tmp_path / "ck")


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


class _Scripted:
    """Stands in for ``NavigationAgent.act_steps`` / ``primitive_steps`` / ``state``: every A1
    action takes 5 steps of reward -1, every primitive step has reward -1, and each lands in
    the next scripted state."""

    def __init__(self, agent, states):
        self.states = list(states)
        self.k = 0
        agent.nav.state = lambda: self.states[self.k]
        agent.nav.act_steps = self.act_steps
        agent.nav.primitive_steps = self.primitive_steps
        self.actions = []

    def primitive_steps(self, a, watch):
        self.actions.append(a)
        watch.rewards = [-1.0]
        yield None
        self.k += 1

    def act_steps(self, a, watch, *, learn=True):
        from soda.learn.navigation import Decision

        self.actions.append(a)
        s = self.states[self.k]
        yield None
        self.k += 1
        return Decision(s, a, self.states[self.k], [-1.0] * 5, False, None, None)


class _Watch:
    reached = False
    cut = False


def _q(learner, s):
    return learner.q(s)


def _scripted_states(u, path):
    """From u3 in place 1, towards its exit gateway u4: reach it, leave (u5, path 1's
    interior), or stay until the cap (u3 -> u2 -> u3)."""
    return {
        "reach": [(0, 0, u[3]), (0, 1, u[3]), (0, 2, u[4])],
        "leave": [(0, 0, u[3]), (0, 1, u[5])],
        "cap": [(0, 0, u[3]), (0, 1, u[2]), (0, 2, u[3])],
    }[path]


@pytest.mark.parametrize(
    ("path", "status", "n"),
    [
        ("reach", REACHED, 2),  # u3 -> u3 -> u4 (the target)
        ("leave", LEFT, 1),  # u3 -> u5 (path 1's interior: outside place 1)
        ("cap", CAP, 2),  # u3 -> u2 -> u3, cap 2
    ],
)
def test_gateway_option_terminations_and_backups_by_hand(setup, path, status, n):
    agent, u = fresh(setup, seed=3, max_a1=2)
    o = agent.options[1]  # place 1 -> gateway u4
    st = _scripted_states(u, path)
    sc = _Scripted(agent, st)
    out = drive(agent.option_steps(o, _Watch(), learn=True))
    assert (out.status, out.a1_actions, out.steps) == (status, n, 5 * n)
    assert agent.clock == 5 * n
    L = agent.option_learners[o]
    a0 = sc.actions[0]
    # alpha 0.1, rho = -5 per A1 action, gamma 1, Q = 0 at first
    if path == "reach":
        # 1st backup bootstraps from Q(s1, a1) = 0: Q(s0, a0) = -0.5; the terminal one has
        # target -5 with traces e(s0, a0) = lambda = 0.9: Q(s1,a1) = -0.5, Q(s0,a0) -= 0.45
        assert _q(L, st[1])[sc.actions[1]] == pytest.approx(-0.5)
        assert _q(L, st[0])[a0] == pytest.approx(-0.5 - 0.45)
    elif path == "leave":
        assert _q(L, st[0])[a0] == pytest.approx(0.1 * (-5 - 100))
    else:  # truncated at the cap: the last backup bootstraps, no fail reward
        assert _q(L, st[0])[a0] == pytest.approx(-0.5 - 0.45)
        assert _q(L, st[1])[sc.actions[1]] == pytest.approx(-0.5)


def test_direction_options_group_the_segments_of_one_gateway_and_vector(setup):
    """``path_options="direction"``: two runs from u0 along action 0 that end in different
    gateways (u2, then u5) are two segment options, but one direction option reaching
    either; its initiation set is u0 and both segments' interiors."""
    grid, percept, task, u, _ = setup
    # u0 -> u1 -> u2 long along 0, turns, then u0 -> u5 long along 0 in a second episode
    t1 = make_trace([u[0], u[1], u[2], u[3]], [0, 0, 1, 1], [100, 90, 5, 6])
    t2 = make_trace([u[0], u[5], u[3]], [0, 1, 1], [95, 6, 5])
    ab = build_abstraction([t1, t2])
    segs = sorted((p.start, p.end, p.action) for p in ab.paths)
    assert segs == sorted([(u[0], u[2], 0), (u[0], u[5], 0)])

    def agent(mode: str) -> A2Agent:
        nav = NavigationAgent(grid, task, percept, "A1", 0)
        return A2Agent(nav, build_abstraction([t1, t2]), 0, A2Params(path_options=mode))

    by_segment = [o for o in agent("segment").options if o.kind == SEGMENT]
    assert sorted(o.targets for o in by_segment) == sorted([(u[2],), (u[5],)])
    d = agent("direction")
    (only,) = [o for o in d.options if o.kind == SEGMENT]
    assert (only.start, only.element, set(only.targets)) == (u[0], 0, {u[2], u[5]})
    assert len(only.members) == 2 and only.name.startswith(f"from gateway {u[0]} along 0")
    assert d.in_initiation(only, u[0]) and d.in_initiation(only, u[1])  # u1: a segment's interior
    with pytest.raises(ValueError, match="path_options"):
        A2Params(path_options="nearest")


def test_recorded_decisions_rebuild_what_the_learner_saw(setup):
    """A trace's decisions rebuilt (``recorded_decisions``) are the states, rewards and next
    states the learner met while the episode ran: stall bits from repeated poses included."""
    from soda.learn.navigation import DecisionLog, GoalWatch

    grid, percept, task, _u, _tr = setup
    nav = NavigationAgent(grid, task, percept, "A1", 5)
    nav.world.reset(np.array([task.start]))
    watch = GoalWatch(nav.world, task, 3000, True)
    log, seen = DecisionLog(), []
    rng = np.random.default_rng(1)
    while not watch.cut:
        s = nav.state()
        a = int(rng.integers(len(nav.actions)))
        log.add(watch.n_steps, s[-1], a)
        seen.append(drive(nav.act_steps(a, watch, learn=False)))
    rec = nav.recorded_decisions(log.trace(watch), watch.reached)
    assert len(rec) == len(seen) > 5
    assert [r.state for r in rec] == [d.state for d in seen]
    assert [r.action for r in rec] == [d.action for d in seen]
    assert [r.rewards for r in rec] == [list(d.rewards) for d in seen]
    assert [r.next_state for r in rec[:-1]] == [d.next_state for d in seen[:-1]]
    assert rec[-1].next_state is None and rec[-1].reached == watch.reached
    assert any(s[0] == 1 for s in (r.state for r in rec[1:])) or any(
        -6.0 in r.rewards for r in rec
    ), "the episode should meet a wall, so that stall bits are checked"


def test_bootstrap_seeds_certainty_equivalent_values_by_hand(setup):
    """The hand trace u0 .. u5 (compass 0, no stall, -1 a step, 0 at the goal's step): each
    table gets the values of the recorded experience (``a2._seed``), by hand."""
    _grid, _percept, _task, u, tr = setup
    agent, u = fresh(setup, bootstrap=True)
    agent.nav.clock = 12_345  # the A1 agent's experience: the epsilon clock goes on from it
    assert agent.bootstrap([tr]) == {"option_samples": 6, "executions": 6}
    assert agent.clock == 12_345
    s = {k: (0, 0, u[k]) for k in range(6)}
    gate, seg0, seg1 = agent.options[1], agent.options[2], agent.options[3]
    G = agent.option_learners[gate]  # place 1 -> u4: u2 -a1-> u3 -a1-> u4, 5 and 6 steps
    assert G.q(s[3])[1] == -6.0 and G.q(s[2])[1] == -11.0
    # the actions the trace never took there, and every state met later: below every
    # recorded value by the leave penalty
    assert list(G.q(s[2])) == [-111.0, -11.0, -111.0, -111.0]
    assert list(G.q(s[3])) == [-111.0, -6.0, -111.0, -111.0]
    assert list(G.q((1, 4, u[0]))) == [-111.0] * 4 and G.params.q_init == -111.0
    P0 = agent.option_learners[seg0]  # u0 -a0-> u1 -a0-> u2: 100 and 90 steps
    assert (P0.q(s[0])[0], P0.q(s[1])[0]) == (-190.0, -90.0)
    P1 = agent.option_learners[seg1]  # u4 -a0-> u5 -a0-> goal: 110, then 94 and the goal's 0
    assert (P1.q(s[4])[0], P1.q(s[5])[0]) == (-204.0, -94.0)
    assert all(L.n_states() == 2 for L in (G, P0, P1))
    assert agent.option_learners[agent.options[0]].n_states() == 0  # no state can start it
    # The A2 learner (one label: one option per state): the executions u5 (-94, goal),
    # u4 (-204, goal), u3 -> u4 (-6), u2 -> u4 (-11), u1 -> u2 (-90), u0 -> u2 (-190).
    want = {5: -94.0, 4: -204.0, 3: -210.0, 2: -215.0, 1: -305.0, 0: -405.0}
    assert {k: agent.learner.q(s[k])[0] for k in want} == pytest.approx(want)
    assert agent.learner.n_states() == 6 and agent.learner.params.q_init == -505.0
    # the seeded learners keep their seeds (their random draws are the unseeded agent's)
    assert agent.learner.seed == fresh(setup)[0].learner.seed
    with pytest.raises(ValueError, match="success flags"):
        agent.bootstrap([tr], [True, False])


def test_bootstrap_leaves_out_what_a_running_option_would_not_do(setup):
    """The hand trace as a time-out: its last action (cut) is no sample; the path option to
    the goal then has one sample, into a state without any, so no value; the A2 learner's
    executions never reach a terminal (the goal was not reached), so it gets none."""
    _grid, _percept, _task, u, tr = setup
    agent, u = fresh(setup, bootstrap=True)
    assert agent.bootstrap([tr], [False]) == {"option_samples": 5, "executions": 4}
    s = {k: (0, 0, u[k]) for k in range(6)}
    assert agent.option_learners[agent.options[3]].n_states() == 0
    assert agent.option_learners[agent.options[1]].q(s[2])[1] == -11.0  # reached: kept
    assert agent.learner.n_states() == 0


def test_state_nodes_cover_every_state_and_drive_the_options(setup):
    """Nodes named by the navigation state (``build_abstraction(coding=...)``): every
    (compass, unit) has an element and options; a hand trace all at compass 0 seeds the
    same values as with winner nodes; an episode's every decision is an option available
    in the node it was taken in (read off the trace's pose there)."""
    from soda.learn.places import decision_node

    grid, percept, task, u, tr = setup
    nav = NavigationAgent(grid, task, percept, "A1", 2)
    ab = build_abstraction([tr], coding=nav.coding)
    agent = A2Agent(nav, ab, 2, A2Params(bootstrap=True))
    nodes = ab.all_nodes(percept.ids.tolist())
    assert len(nodes) == 8 * len(percept.ids) == len(agent._available)
    assert all(ab.element_of[v][0] in (PLACE, PATH) and agent.available(v) for v in nodes)
    assert [o.name for o in agent.available((0, u[2]))] == [f"place 1 -> gateway {u[4]} E"]
    assert agent.option_of((0, 0, u[2]), 0) is agent.available((0, u[2]))[0]
    by_winner, _ = fresh(setup, seed=2, bootstrap=True)
    assert agent.bootstrap([tr]) == by_winner.bootstrap([tr])
    s = (0, 0, u[2])
    assert list(agent.learner.q(s)) == list(by_winner.learner.q(s))
    ep = agent.run_episode(record=True)
    assert ep.decisions >= 1
    for k, o in enumerate(ep.trace.decision_actions.tolist()):
        assert agent.options[o] in agent.available(decision_node(ep.trace, k, nav.coding))


# -- options re-learned over A0 (Sec. 7.2.2's last paragraph; a2, "Options over A0") ----
def test_a2_params_name_the_option_level():
    assert A2Params().option_level == "A1"
    with pytest.raises(ValueError, match="option_level"):
        A2Params(option_level="A3")
    with pytest.raises(ValueError, match="max_a0"):
        A2Params(max_a0=0)


def test_primitive_of_names_the_a0_action_of_a_command(setup):
    """Each A0 action's commands name it; a TF option's corrected actions (eq. 3.7,
    ``a_i + c_tf a_k``) name their progress action ``a_i``."""
    agent, _u = fresh(setup)
    nav = agent.nav
    motor = nav.world.motor
    for i in range(len(A0)):
        assert nav.primitive_of(motor.velocities(A0[i])[None, :]) == i
        for u in tf_actions(i):
            assert nav.primitive_of(motor.velocities(u)[None, :]) == i


@pytest.mark.parametrize(
    ("path", "status", "n"),
    [
        ("reach", REACHED, 2),  # u3 -> u3 -> u4 (the target)
        ("leave", LEFT, 1),  # u3 -> u5 (path 1's interior: outside place 1)
        ("cap", CAP, 2),  # u3 -> u2 -> u3, cap 2 primitive steps
    ],
)
def test_an_option_over_a0_ends_and_backs_up_per_primitive_step_by_hand(setup, path, status, n):
    agent, u = fresh(setup, seed=3, option_level="A0", max_a0=2, max_a1=1)
    o = agent.options[1]  # place 1 -> gateway u4
    st = _scripted_states(u, path)
    sc = _Scripted(agent, st)
    out = drive(agent.option_steps(o, _Watch(), learn=True))
    # the cap counts primitive steps (max_a0), not A1 actions (max_a1 = 1 would end at 1)
    assert (out.status, out.a1_actions, out.steps) == (status, 0, n)
    assert agent.clock == n and out.a1_starts == []
    L = agent.option_learners[o]
    assert L.n_actions == len(A0)
    a0 = sc.actions[0]
    # alpha 0.1, r = -1 per step, gamma 1, lambda 0.9, Q = 0 at first
    if path == "reach":
        # Q(s0,a0) = 0.1 (-1); then the terminal backup, target -1, e(s0,a0) = 0.9
        assert L.q(st[1])[sc.actions[1]] == pytest.approx(-0.1)
        assert L.q(st[0])[a0] == pytest.approx(-0.1 - 0.09)
    elif path == "leave":
        assert L.q(st[0])[a0] == pytest.approx(0.1 * (-1 - 100))
    else:  # truncated: the last backup bootstraps, no fail reward
        assert L.q(st[0])[a0] == pytest.approx(-0.1 - 0.09)


@pytest.mark.parametrize("level", ["A1", "A0"])
def test_a_loop_segment_is_reached_only_on_coming_back_to_its_start(setup, level):
    """A segment option whose target is its own start gateway u0 (a loop; its interior
    u1): a step that stays on u0 goes on, the step from u1 back to u0 reaches it (3 steps,
    where the start's own step used to end it), over A1 and over A0 alike."""
    agent, u = fresh(setup, seed=3, option_level=level)
    o = A2Option(SEGMENT, 0, u[0], u[0], (0,), (u[0],))
    agent.option_learners[o] = agent.option_learners[agent.options[2]]  # a learner to run it
    st = [(0, 0, u[0]), (0, 1, u[0]), (0, 2, u[1]), (0, 3, u[0])]
    _Scripted(agent, st)
    out = drive(agent.option_steps(o, _Watch(), learn=True))
    assert (out.status, out.steps) == (REACHED, 3 if level == "A0" else 15)
    # the one rule, by hand: on the start -> stays; from the interior -> reached
    assert agent._status(o, False, False, u[0], u[0], 1) is None
    assert agent._status(o, False, False, u[1], u[0], 2) == REACHED
    plain = agent.options[2]  # path 0, u0 -> u2: not a loop, reached on arrival as before
    assert agent._status(plain, False, False, u[2], u[2], 1) == REACHED


def test_recording_primitive_steps_changes_nothing_and_chains(setup):
    """Two agents of one seed, one recording its primitive steps: the same episodes and
    tables. The record has one decision per primitive step, in A0, with the step rewards
    of the episode, each next state the following one's state."""
    a, _ = fresh(setup, seed=6)
    b, _ = fresh(setup, seed=6)
    for _ in range(2):
        ea = a.run_episode(record=True)
        eb = b.run_episode(record=True, primitive=True)
        assert ea.primitive is None
        _same_episode(ea, eb)
        rec = eb.primitive
        assert len(rec) == eb.steps
        assert sum(r for d in rec for r in d.rewards) == pytest.approx(eb.reward)
        assert all(d.action in range(len(A0)) and len(d.rewards) == 1 for d in rec)
        for d, d2 in itertools.pairwise(rec):
            assert d.next_state == d2.state
        assert rec[-1].next_state is None and rec[-1].reached == eb.success
        assert rec[0].state[-1] == int(eb.trace.decision_winners[0])
    s = a.nav.state()
    assert np.array_equal(a.learner.q(s), b.learner.q(s))
    for o in a.option_learners:
        assert a.option_learners[o].table().keys() == b.option_learners[o].table().keys()


def test_recorded_primitive_steps_read_back_from_json_equal(setup):
    """The lab keeps an episode's primitive steps as JSON (``decisions_to_json``): read
    back, every decision is the recorded one, the last one's missing next state included;
    columns of unequal length are refused."""
    a, _ = fresh(setup, seed=6)
    rec = a.run_episode(primitive=True).primitive
    doc = json.loads(json.dumps(decisions_to_json(rec)))
    assert decisions_from_json(doc) == rec and rec[-1].next_state is None
    doc["actions"].pop()
    with pytest.raises(ValueError, match="one entry each"):
        decisions_from_json(doc)


def test_relearn_over_a0_seeds_certainty_equivalent_values_by_hand(setup):
    """Recorded primitive steps u3 -a0-> u3 -a0-> u4 (in place 1) and u3 -a1-> u5: the
    gateway option to u4 gets Q(s1, 0) = -1 (reached), Q(s0, 0) = -2, Q(s0, 1) = -101
    (left); every other action and state below the lowest by the leave penalty."""
    agent, u = fresh(setup, seed=3)
    agent.clock = 777
    s0, s1, s4, s5 = (0, 0, u[3]), (0, 1, u[3]), (0, 2, u[4]), (0, 3, u[5])
    episodes = [
        [
            RecordedDecision(s0, 0, [-1.0], s1, False),
            RecordedDecision(s1, 0, [-1.0], s4, False),
        ],
        [RecordedDecision(s0, 1, [-1.0], s5, False)],
    ]
    learner_before = agent.learner
    assert agent.relearn_options_over_a0(episodes) == 3
    assert agent.params.option_level == "A0"
    assert agent.learner is learner_before and agent.clock == 777
    G = agent.option_learners[agent.options[1]]
    assert G.n_actions == len(A0)
    assert list(G.q(s1)) == [-1.0, -101.0 - 100.0, -201.0, -201.0]
    assert list(G.q(s0)) == [-2.0, -101.0, -201.0, -201.0]
    assert G.params.q_init == -201.0
    with pytest.raises(ValueError, match="over A0 already"):
        agent.relearn_options_over_a0(episodes)
    with pytest.raises(ValueError, match="bootstrap"):
        agent.bootstrap([setup[4]])


def test_a2_over_a0_runs_saves_and_goes_on_exactly(setup, tmp_path):
    """An agent switched to options over A0 runs episodes of primitive options; saved and
    restored into an agent over A0, it goes on exactly; an agent over A1 refuses it."""
    a, _ = fresh(setup, seed=8)
    ep = a.run_episode(primitive=True)
    a.relearn_options_over_a0([ep.primitive])
    e1 = a.run_episode(record=True)
    assert e1.a1_decisions <= e1.decisions  # A1 actions only where no option can start
    a.save(tmp_path / "ck")
    b, _ = fresh(setup, seed=8, option_level="A0")
    b.restore(tmp_path / "ck")
    _same_episode(a.run_episode(record=True), b.run_episode(record=True))
    c, _ = fresh(setup, seed=8)
    with pytest.raises(ValueError, match="over A0, this agent's over A1"):
        c.restore(tmp_path / "ck")


def test_an_a0_navigation_agent_cannot_carry_a2(setup):
    grid, percept, task, _u, tr = setup
    with pytest.raises(ValueError, match="over A1 actions"):
        A2Agent(
            NavigationAgent(grid, task, percept, "A0", 0),
            build_abstraction([tr]),
            0,
            A2Params(option_level="A0"),
        )
