"""One option engine (issue: every caller drives the same steppers).

- Pins: an A0 navigation episode and an E5.1 run give exactly what they gave before the
  options became steppers (digests recorded from the code before the change).
- The library and a lab run, driven with the same seed, take the same trajectory.
- Steppers: driving one step at a time equals running to the end; closing one mid-way
  leaves the world where it stopped.
- High-level actions: TF-only is TF alone; the oracle HC ends where no action helps.
- Funnelling statistics and the entropy decomposition, by hand.
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from soda_lab.params import NavigateParams
from soda_lab.runs.navigate import NavigateRun, navigation_task

from soda.experiments import e5_1_trajectory_following as e51
from soda.learn.action_stats import ActionStats, pool_group_spreads, shared_weight_spreads
from soda.learn.explore import ExploreConfig, explore
from soda.learn.gng import HomeostaticGNG
from soda.learn.high_level import HC_SAMPLING, ActionProgress, HighLevelActions
from soda.learn.hill_climbing import HCOptions
from soda.learn.navigation import (
    NavigationAgent,
    entropy_decomposition,
    transition_entropy,
)
from soda.learn.options import CAUSE_NO_IMPROVEMENT, Percept, drive
from soda.learn.trajectory_following import TFOptions
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map
from soda.sim.world import BatchWorld


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


@pytest.fixture(scope="module")
def gng(tmaze):
    return explore(tmaze, ExploreConfig(steps=20_000, seed=3)).gng


@pytest.fixture(scope="module")
def percept(gng):
    return Percept(gng)


# -- pins -------------------------------------------------------------------------------------


def test_a0_episodes_are_unchanged_bit_for_bit(tmaze, percept):
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=1500)
    agent = NavigationAgent(tmaze, task, percept, "A0", seed=5)
    eps = [agent.run_episode(record=(k == 2)) for k in range(3)]
    sarsa = agent.navigation_learner
    got = _digest(
        {
            "eps": [(e.steps, e.reward, e.success, e.stalls) for e in eps],
            "poses": np.round(eps[2].trace.poses, 12).tolist(),
            "q": np.round(sarsa._q[: sarsa.n_states()], 12).tolist(),
        }
    )
    assert got == "3570bb69c736cc6e"  # recorded before the options became steppers


def test_an_e5_1_run_is_unchanged_bit_for_bit(gng, tmp_path):
    gng.save(tmp_path / "gng")
    tasks = e51.conditions(e51.SCALES["tiny"], 1, tmp_path / "gng.npz")
    res = [e51.run_condition(t, lambda n: None) for t in tasks]
    for r in res:
        r.pop("wall_s")
    assert _digest(res) == "f262476d2f34c3fa"  # recorded before the options became steppers


# -- the library and the lab take the same path ------------------------------------------------


@pytest.mark.parametrize("condition", ["A1", "TF"])
def test_a_lab_run_and_the_library_take_the_same_trajectory(tmp_path, condition):
    grid = load_map("tmaze")
    params = NavigateParams(
        condition=condition, gng_steps=3000, episodes=2, max_steps=250, figures=False
    )
    run = NavigateRun("c" * 12, grid, 11, params, tmp_path / "run")
    while run.phase == "gng":
        run.step_chunk(500)
    lab_poses = []
    while not run.done():
        run.step_chunk(1)  # one primitive step at a time, mid-option included
        if not run.done():
            lab_poses.append(run.world.poses[0].copy())
    gng = HomeostaticGNG.load(tmp_path / "run" / "gng")
    agent = NavigationAgent(grid, navigation_task(grid, params), Percept(gng), condition, 11)
    lib_poses = np.concatenate([agent.run_episode(record=True).trace.poses[1:] for _ in range(2)])
    np.testing.assert_array_equal(np.array(lab_poses), lib_poses[: len(lab_poses)])
    assert len(lib_poses) - len(lab_poses) <= 1  # the very last step ends the run
    assert sum(r["steps"] for r in run._records) == len(lib_poses)


# -- steppers ----------------------------------------------------------------------------------


def test_driving_a_stepper_step_by_step_equals_running_it(tmaze, percept):
    start = np.array([[2.0, 5.0, 0.0]])
    a, b = BatchWorld(tmaze, seed=4), BatchWorld(tmaze, seed=4)
    a.reset(start)
    b.reset(start)
    ta, tb = TFOptions(percept, seed=1), TFOptions(percept, seed=1)
    ra = ta.run(a, 0, record_poses=True)
    gen = tb.steps(b, 0, record_poses=True)
    poses = []
    rb = None
    while rb is None:
        try:
            res = next(gen)
        except StopIteration as stop:
            rb = stop.value
        else:
            poses.append(res.poses[0].copy())
    np.testing.assert_array_equal(ra.poses[1:], np.array(poses))
    np.testing.assert_array_equal(ra.trace, rb.trace)
    assert ra.cause == rb.cause and a.steps[0] == b.steps[0]


def test_closing_a_stepper_stops_it_where_it_is(tmaze, percept):
    world = BatchWorld(tmaze, seed=4)
    world.reset(np.array([[2.0, 5.0, 0.0]]))
    tf = TFOptions(percept, seed=1)
    gen = tf.steps(world, 0)
    before = int(world.steps[0])
    for _ in range(3):
        next(gen)
    gen.close()
    assert world.steps[0] == before + 3
    (opt,) = [o for _, o in tf.items()]
    assert opt.episodes == 0  # interrupted, not terminated: no episode counted


# -- high-level actions ------------------------------------------------------------------------


def test_tf_only_action_is_tf_alone(tmaze, percept):
    start = np.array([[2.0, 5.0, 0.0]])
    a, b = BatchWorld(tmaze, seed=6), BatchWorld(tmaze, seed=6)
    a.reset(start)
    b.reset(start)
    out = HighLevelActions(percept, None, tf_seed=3).run(a, 0)
    ref = TFOptions(percept, seed=3).run(b, 0)
    assert out.hc is None and out.steps == ref.steps
    np.testing.assert_array_equal(out.tf.trace, ref.trace)


def test_a1_action_is_tf_then_hc_on_the_new_winner(tmaze, percept):
    world, ref = BatchWorld(tmaze, seed=6), BatchWorld(tmaze, seed=6)
    for w in (world, ref):
        w.reset(np.array([[2.0, 5.0, 0.0]]))
    prog = ActionProgress()
    out = HighLevelActions(percept, tf_seed=3, hc_seed=4).run(world, 0, progress=prog)
    tf_ref = TFOptions(percept, seed=3).run(ref, 0)
    hc_ref = HCOptions(percept, seed=4).run(ref)
    assert out.tf.steps == tf_ref.steps and out.hc.feature == tf_ref.final_winner
    np.testing.assert_array_equal(out.hc.trace, hc_ref.trace)
    assert prog.hc_start == out.tf.steps and prog.steps == out.steps
    assert prog.option == ("hc", out.hc.feature)


def test_oracle_hc_ends_where_no_primitive_action_helps(tmaze, percept):
    world = BatchWorld(tmaze, seed=2)
    acts = HighLevelActions(percept, HC_SAMPLING, tf_seed=1)
    ends = []
    for y in (4.6, 5.0, 5.4):
        world.reset(np.array([[1.5, y, 0.0]]))
        out = acts.run(world, 0)
        ends.append(out.hc.cause)
        assert out.hc.kind == "HC_sampling" and out.hc.feature == out.tf.final_winner
    assert CAUSE_NO_IMPROVEMENT in ends


def test_decide_and_act_take_one_greedy_action_without_learning(tmaze, percept):
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=2000)
    agent = NavigationAgent(tmaze, task, percept, "A1", seed=3)
    agent.world.reset(np.array([task.start]))
    clock, n = agent.clock, agent.learner.n_states()
    s = agent.state()
    a = agent.decide(s, greedy=True)
    d, watch = agent.act(a, record=True)
    assert d.state == s and d.action == a and d.next_state == agent.state()
    assert d.steps == watch.n_steps == len(watch.trail) - 1 > 0
    assert d.outcome.tf.steps + d.outcome.hc.steps == d.steps
    assert agent.clock == clock and agent.learner.n_states() >= n  # no learning, no clock
    assert agent.stats.actions == 0  # statistics count only learning actions


# -- statistics by hand --------------------------------------------------------------------------


def test_action_stats_by_hand():
    st = ActionStats()
    # 1 -> 5, then back 5 -> 1 (a ping-pong), then 1 -> 5 again (another): one episode.
    st.add(1, 0, 2, 5, (0.0, 0.0), (0.0, 0.0), hc=(5, 5))
    st.add(5, 3, 0, 1, (9.0, 9.0), (9.0, 9.0), hc=(7, 1))  # HC_7 ended on winner 1
    st.add(1, 0, 2, 5, (2.0, 0.0), (0.0, 0.0), hc=(5, 5))
    st.end_episode()
    st.add(1, 1, 0, 1, (3.0, 3.0), (3.0, 3.0))  # a null action; no pair across episodes
    s = st.summary()
    # Group (1, 0, 2) ends at (0, 0) and (2, 0): rms distance from their mean 1 m; the
    # other groups have one action each and do not count.
    assert s["end_spread_m"] == pytest.approx(1.0)
    assert s["tf_end_spread_m"] == pytest.approx(0.0)
    assert s["null_action_rate"] == pytest.approx(1 / 4)
    assert s["ping_pong_rate"] == pytest.approx(2 / 2)
    assert s["hc_winner_change_rate"] == pytest.approx(1 / 3)
    again = ActionStats.from_json(json.loads(json.dumps(st.to_json())))
    assert again.summary() == s
    doc = st.to_json()
    doc["tf_end"] = doc["tf_end"][1:]  # a damaged checkpoint: a group in one list only
    with pytest.raises(ValueError, match="same groups"):
        ActionStats.from_json(doc)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_rows=st.integers(0, 40),
    with_hc=st.booleans(),
    far=st.sampled_from([0, 300]),
    wide=st.booleans(),
)
def test_action_rows_add_as_one_action_at_a_time(seed, n_rows, with_hc, far, wide):
    """``add_rows`` (a compiled episode's actions, vectorised) is ``add`` row by row and
    ``end_episode`` at each cut-off row, to the bit: counts, pairs across chunks, the groups
    in order of first action and every sum; also with winner ids far apart (``far``), many
    compass values (``wide``) and an ``add`` between two chunks."""
    rng = np.random.default_rng(seed)
    rows = np.zeros((n_rows, 11))
    rows[:, 0] = rng.integers(0, 4, n_rows) + far * rng.integers(0, 2, n_rows)  # repeats
    rows[:, 1] = rng.integers(0, 3, n_rows)
    rows[:, 2] = rng.integers(0, 20 if wide else 2, n_rows)
    rows[:, 3] = rng.integers(0, 4, n_rows)
    rows[:, 4:8] = rng.normal(0.0, 3.0, (n_rows, 4))
    rows[:, 8:10] = rng.integers(0, 3, (n_rows, 2))
    rows[:, 10] = rng.random(n_rows) < 0.85
    one, many = ActionStats(), ActionStats()
    one.add(1, 0, 0, 2, (0.5, 0.25), (0.1, 0.2))  # a carried last action and an old group
    many.add(1, 0, 0, 2, (0.5, 0.25), (0.1, 0.2))
    cut = int(rng.integers(0, n_rows + 1))
    between = (7, 1, 1, 3, (0.5, 0.5), (0.0, 1.0))  # a new group, added in between
    for k, (w0, a, c, w1, ex, ey, tx, ty, hu, hl, done) in enumerate(rows.tolist()):
        if k == cut:
            one.add(*between)
        if not done:
            one.end_episode()
            continue
        hc = (int(hu), int(hl)) if with_hc else None
        one.add(int(w0), int(a), int(c), int(w1), (ex, ey), (tx, ty), hc)
    if cut == n_rows:
        one.add(*between)
    many.add_rows(rows[:cut], with_hc)
    many.add(*between)
    many.add_rows(rows[cut:], with_hc)
    assert many.to_json() == one.to_json()
    assert many.summary() == one.summary()
    assert many._last == one._last


def test_action_rows_find_their_groups_as_units_and_compass_values_grow():
    """``add_rows``'s dense table of the groups' rows grows when a later chunk brings a unit
    id, action or compass value beyond it: groups in order of first action, counts by hand."""

    def chunk(groups):
        rows = np.zeros((len(groups), 11))
        rows[:, :3] = groups
        rows[:, 3] = 5
        rows[:, 4] = np.arange(len(groups))  # end x: 0, 1, 2, ...
        rows[:, 10] = 1.0
        return rows

    st = ActionStats()
    st.add_rows(chunk([(0, 0, 0), (1, 0, 0), (0, 0, 0)]), False)
    st.add_rows(chunk([(1, 0, 0), (40, 3, 9), (0, 0, 0), (40, 3, 9)]), False)
    st.add_rows(chunk([(2, 1, 1), (1000, 0, 0), (40, 3, 9)]), False)
    got = [(k, n, s[0]) for k, n, s in st.groups()]
    assert got == [
        ((0, 0, 0), 3, 0.0 + 2.0 + 2.0),
        ((1, 0, 0), 2, 1.0 + 0.0),
        ((40, 3, 9), 3, 1.0 + 3.0 + 2.0),
        ((2, 1, 1), 1, 0.0),
        ((1000, 0, 0), 1, 1.0),
    ]
    before = st.to_json()
    with pytest.raises(ValueError, match="negative"):
        st.add_rows(chunk([(3, 0, 0), (-1, 0, 0)]), False)
    with pytest.raises(ValueError, match="table of"):  # 2**40 units: no table that size
        st.add_rows(chunk([(3, 0, 0), (1 << 40, 0, 0)]), False)
    assert st.to_json() == before  # nothing counted
    bad = st.to_json()
    bad["end"][0][0] = bad["tf_end"][0][0] = -4
    with pytest.raises(ValueError, match="must not be negative"):
        ActionStats.from_json(bad)


def _ends(st, key, xs, tf_xs=None):
    """Actions of group ``key`` ending at (x, 0) for x in ``xs`` (TF parts at ``tf_xs``)."""
    for x, t in zip(xs, tf_xs or xs, strict=True):
        st.add(key[0], key[1], key[2], 9, (x, 0.0), (t, 0.0))


def test_shared_weight_spreads_compare_like_with_like_by_hand():
    # Condition A repeats its wide group (1,0,0) and rarely takes its tight one (2,0,0);
    # B the other way round. Group by group A is tighter (1.0 < 1.2, 0.2 < 0.3), yet each
    # condition's own-weighted end_spread_m says the opposite (0.84 > 0.40).
    a = ActionStats()
    _ends(a, (1, 0, 0), [-1.0] * 4 + [1.0] * 4, [0.0] * 8)  # rms 1.0; TF parts 0
    _ends(a, (2, 0, 0), [-0.2, 0.2], [-0.5, 0.5])  # rms 0.2; TF parts 0.5
    b1, b2 = ActionStats(), ActionStats()  # B is two agents
    _ends(b1, (1, 0, 0), [-1.2, 1.2])  # rms 1.2
    _ends(b1, (2, 0, 0), [-0.3] * 2 + [0.3] * 2)  # rms 0.3 (n 4)
    _ends(b2, (2, 0, 0), [-0.3] * 2 + [0.3] * 2)  # rms 0.3 (n 4)
    _ends(b2, (3, 0, 0), [0.0, 0.0])  # rms 0, in B only
    _ends(b2, (4, 0, 0), [5.0])  # a single action: no spread
    assert a.summary()["end_spread_m"] == pytest.approx((8 * 1.0 + 2 * 0.2) / 10)
    assert b1.summary()["end_spread_m"] == pytest.approx((2 * 1.2 + 4 * 0.3) / 6)
    assert b2.summary()["end_spread_m"] == pytest.approx((4 * 0.3 + 2 * 0.0) / 6)
    pa = pool_group_spreads([a.group_spreads()])
    pb = pool_group_spreads([b1.group_spreads(), b2.group_spreads()])
    assert pa == {(1, 0, 0): (8, pytest.approx(1.0), 0.0), (2, 0, 0): (2, 0.2, 0.5)}
    assert set(pb) == {(1, 0, 0), (2, 0, 0), (3, 0, 0)}
    assert pb[(2, 0, 0)] == (8, pytest.approx(0.3), pytest.approx(0.3))
    s = shared_weight_spreads(pa, pb)
    # Common groups (1,0,0) and (2,0,0), weights 8 + 2 = 10 and 2 + 8 = 10.
    assert s["groups"] == 2
    assert s["a"] == pytest.approx((10 * 1.0 + 10 * 0.2) / 20)  # 0.60
    assert s["b"] == pytest.approx((10 * 1.2 + 10 * 0.3) / 20)  # 0.75
    assert s["a_tf"] == pytest.approx((10 * 0.0 + 10 * 0.5) / 20)
    assert s["b_tf"] == pytest.approx(s["b"])
    assert shared_weight_spreads(pa, {(7, 0, 0): (3, 1.0, 1.0)}) is None


def test_entropy_decomposition_and_miller_madow_by_hand():
    s = (0, 0, 7)
    counts = {
        (s, 0, (0, 0, 8)): 2,  # same winner 8, different compass: the whole s' differs
        (s, 0, (0, 1, 8)): 2,
    }
    d = entropy_decomposition(counts)
    assert d["winner"]["plugin"] == 0.0 and d["full"]["plugin"] == pytest.approx(1.0)
    assert d["stall_winner"]["plugin"] == 0.0
    # Miller-Madow: + (m - 1) / (2 N ln 2) bits, m = 2 outcomes, N = 4 decisions.
    assert d["full"]["miller_madow"] == pytest.approx(1.0 + 1 / (8 * math.log(2)))
    assert d["winner"]["miller_madow"] == 0.0
    assert transition_entropy(counts, lambda s2: s2[-1]) == 0.0


def test_drive_returns_the_steppers_value():
    def stepper():
        yield 1
        yield 2
        return "done"

    assert drive(stepper()) == "done"


@pytest.mark.parametrize("condition", ["A1", "A0"])
def test_greedy_episode_learns_nothing(tmaze, percept, condition):
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=600)
    agent = NavigationAgent(tmaze, task, percept, condition, seed=8)
    agent.run_episode()
    sarsa = agent.navigation_learner
    q = {s: sarsa.q(s).copy() for s in list(sarsa._index)}
    clock, stats = agent.clock, agent.stats.to_json()
    ep = agent.greedy_episode(record=True)
    assert agent.clock == clock and agent.stats.to_json() == stats
    after = agent.navigation_learner
    assert all(np.array_equal(after.q(s), v) for s, v in q.items())
    assert ep.trace is not None and len(ep.trace.poses) == ep.steps + 1
    assert ep.decisions == (ep.steps if condition == "A0" else len(ep.trace.decision_steps))
