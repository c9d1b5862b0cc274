"""TF and HC options and the HC baselines (Sec. 3.3-3.4, 5.1-5.2) on a small T-Maze GNG."""

from __future__ import annotations

import math

import numpy as np
import pytest

from soda.learn.explore import ExploreConfig, explore
from soda.learn.features import FeatureMap
from soda.learn.gng import GNGParams
from soda.learn.hill_climbing import (
    HCOptions,
    HCParams,
    HillClimbing,
    LinearActionModel,
    hc_reward,
    hc_rewards,
    k_markov_stop,
    model_hc,
    reverse_actions,
    sampling_hc,
)
from soda.learn.options import (
    CAUSE_K_MARKOV,
    CAUSE_LEFT_NEIGHBOURHOOD,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_NOT_INITIATED,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_WINNER_CHANGED,
    KIND_HC,
    KIND_HC_MODEL,
    KIND_HC_SAMPLING,
    KIND_TF,
    KIND_TF_MACRO,
    OptionResult,
    Percept,
)
from soda.learn.trajectory_following import (
    TFOptions,
    TFParams,
    TrajectoryFollowing,
    open_loop_tf,
    tf_actions,
    tf_reward,
)
from soda.sim.laser import LaserParams
from soda.sim.motor import A0, MotorBasis
from soda.sim.poses import sample_free_poses
from soda.sim.world import BatchWorld

EPISODE = 10_000  # step-counter offset between episodes: fresh motor and laser noise each


@pytest.fixture(scope="module")
def percept(tmaze) -> Percept:
    """A small T-Maze feature set: a 40,000-step random walk, growth checks every 400 steps
    (beta lambda = 1 as in the thesis); about 30 units, under a second."""
    p = GNGParams(lambda_=400, beta=1 / 400)
    res = explore(tmaze, ExploreConfig(steps=40_000, seed=0, gng=p, chunk=5_000))
    return Percept(res.gng)


def start(tmaze, name: str) -> np.ndarray:
    x, y, th = tmaze.meta["starts"][name]
    return np.array([[x, y, math.radians(th)]])


def features_along(world: BatchWorld, fm: FeatureMap, r: OptionResult, first_step: int):
    """Winner ids and f_feature recomputed from the recorded poses with the independent
    ``FeatureMap`` path: the start scan is keyed on the world step ``first_step`` (reset
    consumes that count) and the scan after step t on ``first_step + t``."""
    winners, f = [], []
    row = fm.index_of(r.feature)
    for t, pose in enumerate(r.poses):
        y = world.scan_at(tuple(pose), noise=True, step=first_step + t)
        winners.append(fm.winner(y))
        f.append(fm.activations(y)[row])
    return np.array(winners), np.array(f)


# -- percept ---------------------------------------------------------------------------------


def test_percept_matches_feature_map(percept, tmaze):
    fm = percept.features
    world = BatchWorld(tmaze, seed=1)
    for k, pose in enumerate(sample_free_poses(tmaze, 40, 0.3, seed=3)):
        y = world.scan_at(tuple(pose), noise=True, step=k)
        j = int(fm.ids[k % fm.n_units])
        for n in (1, 3, 5, 3, 1):  # the last two from the memo of the same scan
            top, f = percept(y, n, percept.row(j))
            assert top == fm.top_n(y, n)
            assert f == pytest.approx(fm.activations(y)[percept.row(j)], rel=1e-12, abs=1e-300)
        assert percept.winner(y) == fm.winner(y)
    with pytest.raises(KeyError, match="no unit with id"):
        percept.row(10**9)


def test_percept_memo_answers_only_the_same_scan(percept, tmaze):
    """A scan that differs from the last one in any component (the last here) is scanned
    anew: the memo never answers for another scan."""
    fm = percept.features
    y = BatchWorld(tmaze, seed=1).scan_at((2.0, 2.0, 0.3))
    far = fm.weights[(percept.row(percept.winner(y)) + 1) % fm.n_units]
    changed = 0
    for b in (0, 90, y.size - 1):
        y2 = y.copy()
        y2[b:] = far[b:]  # components from b on replaced
        assert percept(y, 4, 0)[0] == fm.top_n(y, 4)
        assert percept(y2, 4, 0)[0] == fm.top_n(y2, 4)
        changed += fm.top_n(y2, 4) != fm.top_n(y, 4)
    assert changed  # a memo that answered y2 with y's Top-4 would fail


def test_percept_searches_as_deep_as_its_memo(percept, tmaze):
    """After a Top-3, a winner asked for of a new scan is searched as Top-3 (seeded with the
    last Top-3), so the Top-3 of that scan that follows is the memo's: one search a
    decision. A deeper Top-n deepens the searches after it. The answers are the full
    scan's throughout."""
    fm = percept.features
    percept = Percept(fm)  # a memo of its own
    world = BatchWorld(tmaze, seed=1)
    poses = sample_free_poses(tmaze, 12, 0.3, seed=5)
    percept(world.scan_at(tuple(poses[0])), 3, 0)
    for k, pose in enumerate(poses[1:]):
        y = world.scan_at(tuple(pose), noise=True, step=k)
        assert percept.winner(y) == fm.winner(y)
        depth = 3 if k < 6 else 5
        assert percept._memo[0] == depth  # the winner's search went as deep as the memo
        assert percept(y, 3, 0)[0] == fm.top_n(y, 3)
        if k >= 5:  # from here on, five deep
            assert percept(y, 5, 0)[0] == fm.top_n(y, 5)
    assert percept._memo[0] == 5


# -- trajectory following ----------------------------------------------------------------------


def test_tf_action_sets_eq_3_7():
    np.testing.assert_array_equal(tf_actions(0), [[1, 0], [1, 0.1], [1, -0.1]])
    np.testing.assert_array_equal(tf_actions(1), [[-1, 0], [-1, 0.1], [-1, -0.1]])
    np.testing.assert_array_equal(tf_actions(2), [[0, 1], [0.1, 1], [-0.1, 1]])
    np.testing.assert_array_equal(tf_actions(3), [[0, -1], [0.1, -1], [-0.1, -1]])
    np.testing.assert_allclose(tf_actions(0, c_tf=0.25), [[1, 0], [1, 0.25], [1, -0.25]])
    with pytest.raises(ValueError):
        tf_actions(4)


def test_tf_reward_eq_3_6():
    assert tf_reward(0.7, terminal=False) == 0.7
    assert tf_reward(0.7, terminal=True) == 0.0


def test_tf_terminates_exactly_when_the_winner_changes(percept, tmaze):
    world = BatchWorld(tmaze, seed=2)
    tf = TFOptions(percept, seed=0)
    for k in range(5):
        first = k * EPISODE
        world.reset(start(tmaze, "top_left"), steps=first)
        r = tf.run(world, 0, record_poses=True)
        assert r.kind == KIND_TF and r.action == 0 and r.learned
        assert r.cause == CAUSE_WINNER_CHANGED
        j = r.feature
        assert (r.winners[:-1] == j).all() and r.winners[-1] != j
        # Pseudo-reward eq. 3.6: f_j(y_t) on every non-terminal step, then 0.
        np.testing.assert_array_equal(r.rewards[:-1], r.trace[1:-1])
        assert r.rewards[-1] == 0.0
        assert (r.rewards[:-1] > 0).all()
        # The same winners and f_j, recomputed from the poses by the FeatureMap path.
        winners, f = features_along(world, percept.features, r, first)
        np.testing.assert_array_equal(winners, r.winners)
        np.testing.assert_allclose(f, r.trace, rtol=1e-12)
    assert all(key[0] == 0 for key in tf)
    assert sum(opt.episodes for _, opt in tf.items()) == 5


def test_tf_epsilon_clock_counts_the_options_own_steps(percept, tmaze):
    world = BatchWorld(tmaze, seed=3)
    tf = TFOptions(percept, seed=0)
    total = 0
    for k in range(3):
        world.reset(start(tmaze, "bottom"), steps=k * EPISODE)
        total += tf.run(world, 0).steps
    (opt,) = [o for _, o in tf.items()]
    assert opt.learner.steps == total  # one select per executed step
    assert opt.learner.epsilon() == pytest.approx(0.001 + 0.999 * 2 ** (-total / 400))
    # A frozen run changes neither the clock nor the table's values.
    before = opt.learner.table()
    world.reset(start(tmaze, "bottom"), steps=9 * EPISODE)
    r = opt.run(world, learn=False)
    assert not r.learned and opt.learner.steps == total and opt.episodes == 3
    after = opt.learner.table()
    for s, q in before.items():
        np.testing.assert_array_equal(after[s], q)


def test_tf_not_initiated_timeout_and_stall_limit(percept, tmaze):
    world = BatchWorld(tmaze, seed=4)
    world.reset(start(tmaze, "top_left"))
    j = percept.winner(world.ranges[0])
    other = int(next(u for u in percept.features.ids if u != j))
    r = TrajectoryFollowing(0, other, percept).run(world)
    assert r.cause == CAUSE_NOT_INITIATED and r.steps == 0 and r.trace.shape == (1,)
    # A timeout is a truncation: every reward is f_j, none is terminal.
    short = TrajectoryFollowing(0, j, percept, TFParams(max_steps=3))
    r = short.run(world)
    assert r.cause == CAUSE_TIMEOUT and r.steps == 3 and not r.terminated
    np.testing.assert_array_equal(r.rewards, r.trace[1:])
    # Facing a wall 1 cm away: every forward step stalls and is reverted whole.
    x = 0.9
    while not world.overlaps(np.array([[x - 0.01, 5.0]]))[0]:
        x -= 0.01
    world.reset(np.array([[x, 5.0, math.pi]]), steps=EPISODE)
    j = percept.winner(world.ranges[0])
    stuck = TrajectoryFollowing(0, j, percept, TFParams(stall_limit=3))
    r = stuck.run(world, record_poses=True)
    assert r.cause == CAUSE_STALL_LIMIT and r.steps == 3 and r.terminated
    assert r.stalls.all() and r.rewards[-1] == 0.0
    np.testing.assert_array_equal(r.poses, np.repeat(r.start_pose[None], r.steps + 1, 0))
    r = open_loop_tf(world, percept, 0, stall_limit=2)
    assert r.cause == CAUSE_STALL_LIMIT and r.steps == 2 and r.stalls.all()


def test_open_loop_macro_repeats_the_progress_action(percept, tmaze):
    world = BatchWorld(tmaze, seed=5)
    world.reset(start(tmaze, "top_right"), steps=3 * EPISODE)
    j = percept.winner(world.ranges[0])
    r = open_loop_tf(world, percept, 0, record_poses=True)
    assert r.kind == KIND_TF_MACRO and r.feature == j and r.action == 0 and not r.learned
    assert r.cause == CAUSE_WINNER_CHANGED
    assert (r.actions == 0).all() and (r.winners[:-1] == j).all() and r.winners[-1] != j
    np.testing.assert_array_equal(r.rewards[:-1], r.trace[1:-1])
    assert r.rewards[-1] == 0.0
    winners, f = features_along(world, percept.features, r, 3 * EPISODE)
    np.testing.assert_array_equal(winners, r.winners)
    np.testing.assert_allclose(f, r.trace, rtol=1e-12)
    # Facing west down the top corridor, forward only moves west (noise bends, never reverses).
    assert (np.diff(r.poses[:, 0]) < 0).all()


def test_learned_tf_gets_longer_with_training(percept, tmaze):
    """Sec. 5.1 in miniature: forward down the top-left corridor, 150 training episodes."""
    world = BatchWorld(tmaze, seed=6)
    pose = start(tmaze, "top_left")
    world.reset(pose)
    opt = TrajectoryFollowing(0, percept.winner(world.ranges[0]), percept, seed=1)

    def mean_length(first: int, **kw: bool) -> float:
        out = []
        for k in range(20):
            world.reset(pose, steps=(first + k) * EPISODE)
            out.append(opt.run(world, **kw).steps)
        return float(np.mean(out))

    untrained = mean_length(1000, learn=False, greedy=False)  # epsilon_0 = 1: uniform random
    for k in range(150):
        world.reset(pose, steps=k * EPISODE)
        opt.run(world)
    trained = mean_length(2000, learn=False)
    assert trained > 1.5 * untrained, (untrained, trained)


# -- hill climbing: the rules by hand ----------------------------------------------------------


def test_k_markov_rule_eq_3_12_by_hand():
    # Fewer than c_w deltas: never stops, however small.
    assert not k_markov_stop([0.0] * 9, c_w=10, c_stop=0.005)
    # Ten deltas with mean 0.0049 < 0.005: stops.
    assert k_markov_stop([0.004] * 5 + [0.0058] * 5, c_w=10, c_stop=0.005)
    # Mean exactly c_stop (binary-exact numbers): ceil(c_stop - mean) = ceil(0) = 0, no stop.
    assert not k_markov_stop([0.125] * 8, c_w=8, c_stop=0.125)
    assert k_markov_stop([0.125] * 7 + [0.0625], c_w=8, c_stop=0.125)
    assert not k_markov_stop([0.0, 0.01] * 5, c_w=10, c_stop=0.005)
    # Only the last c_w count: an early big step is forgotten.
    assert not k_markov_stop([0.2] + [0.001] * 9, c_w=10, c_stop=0.005)
    assert k_markov_stop([0.2] + [0.001] * 10, c_w=10, c_stop=0.005)
    assert k_markov_stop([0.003, 0.001, 0.002], c_w=3, c_stop=0.0025)  # mean 0.002
    assert not k_markov_stop([0.003, 0.001, 0.004], c_w=3, c_stop=0.0025)  # mean 0.00267


def test_hc_shaping_reward_eq_3_15_by_hand():
    assert hc_reward(0.02, 0.8, terminal=False) == pytest.approx(10 * 0.02 - 0.001)
    assert hc_reward(-0.01, 0.8, terminal=False) == pytest.approx(-0.101)
    assert hc_reward(0.02, 0.8, terminal=True) == 0.8
    p = HCParams()
    r = hc_rewards(np.array([0.5, 0.52, 0.51, 0.515]), terminated=True, params=p)
    np.testing.assert_allclose(r, [0.199, -0.101, 0.515])
    r = hc_rewards(np.array([0.5, 0.52, 0.51, 0.515]), terminated=False, params=p)
    np.testing.assert_allclose(r, [0.199, -0.101, 0.049])


def test_reverse_actions():
    np.testing.assert_array_equal(reverse_actions(A0), [1, 0, 3, 2])


# -- hill climbing: runs -----------------------------------------------------------------------


def hc_starts(percept, tmaze, n: int):
    """(pose, winner) pairs at random free poses."""
    world = BatchWorld(tmaze, seed=0, laser_noise=False)
    out = []
    for pose in sample_free_poses(tmaze, n, 0.3, seed=7):
        out.append((pose, percept.winner(world.scan_at(tuple(pose)))))
    return out


def _stops(r, p: HCParams) -> list[bool]:
    """Where the k-Markov test of ``p`` fires along a climb's trace (never on a stall)."""
    d = np.diff(r.trace)
    d = d if p.stop == "signed" else np.abs(d)
    return [
        bool(k_markov_stop(d[:t], p.c_w, p.c_stop)) and not bool(r.stalls[t - 1])
        for t in range(1, r.steps + 1)
    ]


def test_k_markov_readings_by_hand():
    # A climb that hovers: +0.01, -0.01, ... Net progress 0 (signed stops), |delta f| 0.01
    # (eq. 3.12 as printed does not stop, c_stop = 0.005).
    hover = [0.01, -0.01] * 5
    assert k_markov_stop(hover, 10, 0.005)
    assert not k_markov_stop(np.abs(hover).tolist(), 10, 0.005)
    # A slow steady rise of 0.004 per step: both readings stop.
    rise = [0.004] * 10
    assert k_markov_stop(rise, 10, 0.005) and k_markov_stop(rise, 10, 0.005)
    assert not k_markov_stop(rise[:9], 10, 0.005)  # the window needs c_w deltas
    with pytest.raises(ValueError, match="stop"):
        HCParams(stop="net")


@pytest.mark.parametrize("stop", ["signed", "abs"])
def test_hc_never_stops_on_a_stalled_step(percept, tmaze, stop):
    """Against a wall the scan freezes (every delta ~ 0), so the test alone would fire; a
    stalled step is no maximum, so HC goes on until a free step passes the test."""
    world = BatchWorld(tmaze, seed=3)
    p = HCParams(stop=stop, max_steps=400)
    hc = HCOptions(percept, p, seed=0)
    exercised = 0
    for k, y in enumerate(np.linspace(4.6, 5.4, 8)):
        world.reset(np.array([[0.41, y, math.pi]]), steps=k * EPISODE)  # at the west wall
        r = hc.run(world)
        d = np.diff(r.trace) if stop == "signed" else np.abs(np.diff(r.trace))
        blind = [k_markov_stop(d[:t], p.c_w, p.c_stop) for t in range(1, r.steps + 1)]
        exercised += sum(b and st for b, st in zip(blind, r.stalls, strict=True))
        stops = _stops(r, p)
        assert not any(stops[:-1]) and stops[-1] == (r.cause == CAUSE_K_MARKOV)
        assert not (r.cause == CAUSE_K_MARKOV and r.stalls[-1])
    assert exercised > 0  # the rule was needed: the stall-blind test fired on a stall


def test_hc_end_on_exit_variant_ends_when_the_winner_changes(percept, tmaze):
    world = BatchWorld(tmaze, seed=8)
    p = HCParams(end_on_exit=True)
    hc = HCOptions(percept, p, seed=0)
    seen = set()
    for k, (pose, i) in enumerate(hc_starts(percept, tmaze, 12)):
        world.reset(pose[None], steps=k * EPISODE)
        r = hc.run(world)
        seen.add(r.cause)
        assert (r.winners[1:-1] == i).all()  # it never ran on outside I_i
        if r.cause == CAUSE_LEFT_NEIGHBOURHOOD:
            assert r.winners[-1] != i and r.rewards[-1] == r.trace[-1] and r.terminated
    assert seen <= {CAUSE_K_MARKOV, CAUSE_LEFT_NEIGHBOURHOOD, CAUSE_TIMEOUT}


def test_learned_hc_terminates_by_k_markov_with_shaping_rewards(percept, tmaze):
    world = BatchWorld(tmaze, seed=8)
    hc = HCOptions(percept, seed=0)
    p = hc.params
    causes = set()
    for k, (pose, i) in enumerate(hc_starts(percept, tmaze, 12)):
        first = k * EPISODE
        world.reset(pose[None], steps=first)
        r = hc.run(world, record_poses=True)
        assert r.kind == KIND_HC and r.feature == i and r.winners[0] == i and r.learned
        causes.add(r.cause)
        # The net-progress test fires at the last step and at no earlier one (never on a
        # stalled step).
        stops = _stops(r, p)
        assert not any(stops[:-1])
        assert stops[-1] == (r.cause == CAUSE_K_MARKOV)
        np.testing.assert_allclose(r.rewards, hc_rewards(r.trace, r.terminated, p))
        assert r.steps >= p.c_w
        _, f = features_along(world, percept.features, r, first)
        np.testing.assert_allclose(f, r.trace, rtol=1e-12)
    assert CAUSE_K_MARKOV in causes
    assert len(hc) == len({i for _, i in hc_starts(percept, tmaze, 12)})


def test_hc_not_initiated_and_top_n(percept, tmaze):
    world = BatchWorld(tmaze, seed=9)
    world.reset(start(tmaze, "bottom"))
    i = percept.winner(world.ranges[0])
    other = int(next(u for u in percept.features.ids if u != i))
    r = HillClimbing(other, percept).run(world)
    assert r.cause == CAUSE_NOT_INITIATED and r.steps == 0
    for n in (3, 5):
        opt = HillClimbing(i, percept, HCParams(top_n=n))
        opt.run(world)
        assert {len(s) for s in opt.learner.states()} == {n}


def test_sampling_does_not_undo_a_try_a_wall_blocked(percept, tmaze):
    """Against a wall, forward stalls (the robot stays); undoing it would back the robot
    off. Noise-free, every try-and-undo pair and every blocked try must leave the pose."""
    world = BatchWorld(tmaze, seed=0, motor_noise=False, laser_noise=False)
    # Top corridor, facing the left end wall under 1 cm away: forward is blocked.
    x = 0.9
    while not world.overlaps(np.array([[x - 0.01, 5.0]]))[0]:
        x -= 0.01
    world.reset(np.array([[x, 5.0, math.pi]]))
    r = sampling_hc(world, percept, record_poses=True)
    assert r.stalls[0], "the first try (forward) should be blocked by the wall"
    acts, poses = r.actions.tolist(), np.asarray(r.poses)
    np.testing.assert_array_equal(poses[1], poses[0])  # the blocked try left it in place
    # Then backward, left, right are each tried and undone: back at the start every time
    # (undoing the blocked forward would have left the robot one step back from here on).
    assert acts[1:7] == [1, 0, 2, 3, 3, 2]
    for k in (3, 5, 7):  # poses[k]: after k steps
        np.testing.assert_allclose(poses[k], poses[0], atol=1e-9)


def test_sampling_counts_2A0_minus_2_extra_steps_per_uphill_step(percept, tmaze):
    world = BatchWorld(tmaze, seed=10)
    rev = reverse_actions(A0)
    seen_moves = 0
    for k, (pose, i) in enumerate(hc_starts(percept, tmaze, 6)):
        world.reset(pose[None], steps=k * EPISODE)
        r = sampling_hc(world, percept, record_poses=True)
        assert r.kind == KIND_HC_SAMPLING and r.feature == i and r.cause == CAUSE_NO_IMPROVEMENT
        moves = r.steps - r.sampling_steps
        seen_moves += moves
        # First point: all 2|A0| = 8 sampling steps; every point after a move: 2|A0| - 2 = 6.
        assert r.sampling_steps == 2 * 4 + (2 * 4 - 2) * moves
        assert r.steps == 8 + 7 * moves
        # The action sequence: try-undo pairs, skipping the reverse of the last move.
        acts = r.actions.tolist()
        pos, last_move = 0, None
        while pos < len(acts):
            tried = [a for a in range(4) if last_move is None or a != rev[last_move]]
            for a in tried:
                assert acts[pos : pos + 2] == [a, rev[a]]
                pos += 2
            if pos < len(acts):
                last_move = acts[pos]
                pos += 1
        # Every uphill move was uphill as sampled; the run ended with nothing uphill left.
        np.testing.assert_allclose(r.rewards, hc_rewards(r.trace, True, HCParams()))
    assert seen_moves > 0


def test_model_hc_stops_by_k_markov(percept, tmaze):
    world = BatchWorld(tmaze, seed=11)
    p = HCParams()
    causes = []
    for k, (pose, i) in enumerate(hc_starts(percept, tmaze, 6)):
        world.reset(pose[None], steps=k * EPISODE)
        r = model_hc(world, percept, params=p)
        assert r.kind == KIND_HC_MODEL and r.feature == i
        causes.append(r.cause)
        stops = _stops(r, p)
        assert not any(stops[:-1]) and stops[-1] == (r.cause == CAUSE_K_MARKOV)
        assert 0.0 <= r.info["mean_abs_prediction_error_m"] < 1.0
    assert CAUSE_K_MARKOV in causes


# -- the linear predictive model (Sec. 5.2.1) --------------------------------------------------


def test_linear_model_is_built_for_our_laser_and_motor():
    m = LinearActionModel.for_robot(LaserParams(), MotorBasis(), dt=0.1)
    assert m.shift == 2  # 2 degrees / (180/179 degrees per beam) = 1.99 beams
    assert m.step_m == pytest.approx(0.025)
    np.testing.assert_allclose(m.beam_angles_deg[[0, 1, 179]], [0.0, 180 / 179, 180.0])
    aces = LinearActionModel.for_robot(LaserParams(), MotorBasis(drive_mps=0.5), dt=0.1)
    assert aces.shift == 2 and aces.step_m == pytest.approx(0.05)
    c1, c2, s = m.blends()
    np.testing.assert_allclose(c1 + c2 + s, 1.0, rtol=1e-12)
    assert (c1[90:] == 0).all() and (c2[:90] == 0).all() and c1[0] == 1 and c2[179] == 1


def test_linear_model_turns_shift_two_beams_edges_unchanged():
    m = LinearActionModel()
    y = np.arange(180, dtype=np.float64) * 0.01 + 1.0
    _, _, left, right = m.predict(y)
    np.testing.assert_array_equal(left[:178], y[2:])
    np.testing.assert_array_equal(left[178:], y[178:])  # unknown: predicts no change
    np.testing.assert_array_equal(right[2:], y[:-2])
    np.testing.assert_array_equal(right[:2], y[:2])
    A, b = m.matrices()
    for a in range(4):
        np.testing.assert_allclose(y + A[a] @ y + b[a], m.predict(y)[a], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(b[2:], 0.0)


def test_linear_model_forward_by_hand():
    m = LinearActionModel()
    rng = np.random.default_rng(0)
    y = rng.uniform(0.5, 8.0, 180)
    fwd, bwd, _, _ = m.predict(y)
    # Beam 0 (straight right, phi = 0): cos^2 = 1, sin^2 = 0: it reads what beam 2 read.
    assert fwd[0] == pytest.approx(y[2], abs=1e-15)
    assert bwd[0] == pytest.approx(y[0], abs=1e-15)  # backward's right-turn edge: no change
    # Beam 179 (straight left): reads what beam 177 read.
    assert fwd[179] == pytest.approx(y[177], abs=1e-12)
    # Beam 89 (phi = 89 * 180/179 = 89.497 deg, right half): mostly the -25 mm change.
    phi = math.radians(89 * 180 / 179)
    want = y[89] + math.cos(phi) ** 2 * (y[91] - y[89]) - 0.025 * math.sin(phi) ** 2
    assert fwd[89] == pytest.approx(want, abs=1e-13)
    want_b = y[89] + math.cos(phi) ** 2 * (y[87] - y[89]) + 0.025 * math.sin(phi) ** 2
    assert bwd[89] == pytest.approx(want_b, abs=1e-13)
    # Beam 90 (left half): cos^2 weights the right-turn shift.
    phi = math.radians(90 * 180 / 179)
    want = y[90] + math.cos(phi) ** 2 * (y[88] - y[90]) - 0.025 * math.sin(phi) ** 2
    assert fwd[90] == pytest.approx(want, abs=1e-13)
    # Beam 45 (phi = 45.25 deg): an even blend.
    phi = math.radians(45 * 180 / 179)
    want = y[45] + math.cos(phi) ** 2 * (y[47] - y[45]) - 0.025 * math.sin(phi) ** 2
    assert fwd[45] == pytest.approx(want, abs=1e-13)
    literal = LinearActionModel(literal_eq_5_7=True).predict(y)[0]
    assert literal[45] == pytest.approx(
        y[45] + math.cos(phi) ** 2 * (y[43] - y[45]) - 0.025 * math.sin(phi) ** 2, abs=1e-13
    )


def test_text_forward_blend_predicts_the_simulator_better_than_eq_5_7_as_printed(tmaze):
    """The decision in ``LinearActionModel``: moving forward, the world flows backwards on
    both sides (beam 0 next sees what beam 2 saw), as the thesis's text says."""
    world = BatchWorld(tmaze, seed=0, motor_noise=False, laser_noise=False)
    ours = LinearActionModel.for_world(world)
    printed = LinearActionModel.for_world(world, literal_eq_5_7=True)
    err_ours, err_printed = [], []
    for pose in sample_free_poses(tmaze, 60, 0.35, seed=4):
        world.reset(pose[None])
        y = world.ranges[0].copy()
        for a in (0, 1):
            world.reset(pose[None])
            y2 = world.step_motor(A0[a][None]).ranges[0]
            err_ours.append(np.abs(ours.predict(y)[a] - y2).mean())
            err_printed.append(np.abs(printed.predict(y)[a] - y2).mean())
    assert np.mean(err_ours) < 0.8 * np.mean(err_printed)


# -- the record ---------------------------------------------------------------------------------


def check_result(r: OptionResult, kind: str, n_actions: int):
    T = r.steps
    assert r.kind == kind and T > 0 and isinstance(r.cause, str)
    assert r.trace.shape == (T + 1,) and r.winners.shape == (T + 1,)
    assert r.rewards.shape == (T,) and r.actions.shape == (T,) and r.stalls.shape == (T,)
    assert r.winners.dtype == np.int64 and r.stalls.dtype == bool
    assert ((r.actions >= 0) & (r.actions < n_actions)).all()
    assert ((r.trace >= 0) & (r.trace <= 1)).all()
    assert r.poses is not None and r.poses.shape == (T + 1, 3)
    np.testing.assert_array_equal(r.poses[0], r.start_pose)
    np.testing.assert_array_equal(r.poses[-1], r.end_pose)
    assert r.final_activation == r.trace[-1] and r.max_activation >= r.final_activation
    assert r.final_winner == r.winners[-1]
    assert r.path_length_m >= 0 and r.pseudo_return == pytest.approx(r.rewards.sum())


def test_option_results_are_filled(percept, tmaze):
    world = BatchWorld(tmaze, seed=12)
    pose = start(tmaze, "top_left")
    world.reset(pose)
    check_result(TFOptions(percept).run(world, 0, record_poses=True), KIND_TF, 3)
    world.reset(pose, steps=EPISODE)
    check_result(open_loop_tf(world, percept, 0, record_poses=True), KIND_TF_MACRO, 1)
    world.reset(pose, steps=2 * EPISODE)
    r = HCOptions(percept).run(world, record_poses=True)
    check_result(r, KIND_HC, 4)
    assert r.action is None
    world.reset(pose, steps=3 * EPISODE)
    r = sampling_hc(world, percept, record_poses=True)
    check_result(r, KIND_HC_SAMPLING, 4)
    assert 0 < r.sampling_steps < r.steps
    world.reset(pose, steps=4 * EPISODE)
    check_result(model_hc(world, percept, record_poses=True), KIND_HC_MODEL, 4)
    # Without recording, poses stay None and the start and end poses are still there.
    world.reset(pose, steps=5 * EPISODE)
    r = open_loop_tf(world, percept, 0)
    assert r.poses is None and r.start_pose.shape == r.end_pose.shape == (3,)
    with pytest.raises(ValueError, match="record_poses"):
        _ = r.path_length_m


def test_options_refuse_a_batch_of_robots(percept, tmaze):
    world = BatchWorld(tmaze, n_robots=2)
    world.reset(np.repeat(start(tmaze, "top_left"), 2, 0))
    with pytest.raises(ValueError, match="one robot"):
        TFOptions(percept).run(world, 0)
