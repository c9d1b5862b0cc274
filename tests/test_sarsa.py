"""Tabular Sarsa(lambda): the anchors of spec section 9 (Sarsa part) and the API invariants.

Hand-computed cases use gamma = 1, alpha = 0.5 and one action per state unless said. The
dense reference below is Sutton & Barto's (1998) Fig. 7.11 written out with a full trace
matrix, the yardstick for the sparse, lazily-decayed traces of ``soda.learn.sarsa``.
"""

from __future__ import annotations

import json
import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soda.learn import sarsa as sarsa_mod
from soda.learn.sarsa import (
    FORMAT_NAME,
    SarsaFormatError,
    SarsaLambda,
    SarsaParams,
    smdp_return,
)

HAND = dict(alpha=0.5, gamma=1.0)


def agent(n_actions: int = 1, seed: int = 0, **kw) -> SarsaLambda:
    return SarsaLambda(n_actions, SarsaParams(**{**HAND, **kw}), seed=seed)


def random_transitions(seed: int, n: int, n_states: int = 5, n_actions: int = 3, p_end=0.1):
    """``n`` transitions ``(s, a, r, s', a' or None)`` of a random MDP, episodes back to back.

    Actions are drawn independently of Q: the backups under test do not depend on how the
    actions were chosen, and this lets two learners be fed the very same sequence.
    """
    rng = np.random.default_rng(seed)
    P = rng.integers(0, n_states, (n_states, n_actions))  # deterministic successor
    R = rng.normal(size=(n_states, n_actions))
    out = []
    s, a = (0,), int(rng.integers(n_actions))
    for _ in range(n):
        s2 = (int(P[s[0], a]),)
        r = float(R[s[0], a])
        if rng.random() < p_end:
            out.append((s, a, r, s2, None))
            s, a = (int(rng.integers(n_states)),), int(rng.integers(n_actions))
        else:
            a2 = int(rng.integers(n_actions))
            out.append((s, a, r, s2, a2))
            s, a = s2, a2
    return out


def dense_reference(transitions, n_states, n_actions, p: SarsaParams, discounts=None):
    """S&B Fig. 7.11 with a full trace matrix: delta, e(s,a), Q += alpha delta e, e *= g lambda."""
    Q = np.full((n_states, n_actions), p.q_init)
    E = np.zeros_like(Q)
    for i, (s, a, r, s2, a2) in enumerate(transitions):
        g = p.gamma if discounts is None else discounts[i]
        target = r if a2 is None else r + g * Q[s2[0], a2]
        delta = target - Q[s[0], a]
        E[s[0], a] = 1.0 if p.replacing else E[s[0], a] + 1.0
        Q += p.alpha * delta * E
        E = np.zeros_like(E) if a2 is None else E * (g * p.lambda_)
    return Q


def as_dense(ag: SarsaLambda, n_states: int) -> np.ndarray:
    Q = np.full((n_states, ag.n_actions), ag.params.q_init)
    for s, row in ag.table().items():
        Q[s[0]] = row
    return Q


# -- hand-computed anchors (spec section 9) ------------------------------------------------


def test_chain_replacing_traces_by_hand():
    """s0 -> s1 -> s2 -> terminal, reward 1 at the end, lambda = 0.8, one episode.

    The two first backups have delta = 0 (all Q are 0) and only lay down traces, which then
    hold e(s0) = lambda^2, e(s1) = lambda, e(s2) = 1 when the final delta = 1 arrives:
    Q = 0.5 lambda^2, 0.5 lambda, 0.5.
    """
    lam = 0.8
    ag = agent(lambda_=lam)
    ag.start_episode()
    assert ag.update("s0", 0, 0.0, "s1", 0) == 0.0
    assert ag.update("s1", 0, 0.0, "s2", 0) == 0.0
    assert ag.traces() == pytest.approx({("s0", 0): lam**2, ("s1", 0): lam})
    assert ag.update("s2", 0, 1.0, "end", None) == 1.0
    assert ag.q("s0")[0] == pytest.approx(0.5 * lam**2, rel=1e-12)
    assert ag.q("s1")[0] == pytest.approx(0.5 * lam, rel=1e-12)
    assert ag.q("s2")[0] == pytest.approx(0.5, rel=1e-12)
    assert ag.n_traces() == 0  # a terminal backup ends the episode
    assert ag.n_states() == 3  # the terminal state gets no row


@pytest.mark.parametrize("replacing, expected", [(False, 1.0), (True, 0.5)])
def test_self_loop_accumulating_vs_replacing(replacing, expected):
    """s0 -> s0 -> terminal, reward 1 (0 on the loop), lambda = 1, gamma = 1, alpha = 0.5.

    Step 1, (s0, a) -> r = 0 -> (s0, a): delta = 0 + Q(s0) - Q(s0) = 0; e(s0) = 1; Q stays 0;
    the decay by gamma lambda = 1 leaves e(s0) = 1.
    Step 2, (s0, a) -> r = 1 -> terminal: delta = 1 - Q(s0) = 1. Accumulating: e(s0) = 1 + 1
    = 2, so Q(s0) = 0 + 0.5 * 1 * 2 = 1.0 (the revisit is credited twice). Replacing:
    e(s0) = 1, so Q(s0) = 0.5 (the every-visit vs first-visit distinction of Singh & Sutton
    1996).
    """
    ag = agent(lambda_=1.0, replacing=replacing)
    assert ag.update("s0", 0, 0.0, "s0", 0) == 0.0
    assert ag.traces() == {("s0", 0): 1.0}
    assert ag.update("s0", 0, 1.0, "end", None) == 1.0
    assert ag.q("s0")[0] == expected


def test_lambda_zero_is_one_step_sarsa():
    """lambda = 0 equals a hand-written one-step Sarsa (eq. 2.5), bit for bit, for 200 steps."""
    n_states, n_actions, gamma = 5, 3, 0.9
    trans = random_transitions(seed=3, n=200, n_states=n_states, n_actions=n_actions)
    ag = SarsaLambda(n_actions, SarsaParams(alpha=0.5, gamma=gamma, lambda_=0.0))
    ref = np.zeros((n_states, n_actions))
    for s, a, r, s2, a2 in trans:
        target = r if a2 is None else r + gamma * ref[s2[0], a2]
        ref[s[0], a] += 0.5 * (target - ref[s[0], a])
        ag.update(s, a, r, s2, a2)
        assert ag.n_traces() == 0
    assert np.array_equal(as_dense(ag, n_states), ref)


def test_single_step_options_reproduce_primitive_sarsa_lambda():
    """Primitive actions fed as 1-step options (smdp_return of one reward) change nothing."""
    p = SarsaParams(alpha=0.5, gamma=0.9, lambda_=0.9)
    trans = random_transitions(seed=4, n=300)
    prim, opt = SarsaLambda(3, p), SarsaLambda(3, p)
    for s, a, r, s2, a2 in trans:
        rho, disc = smdp_return([r], p.gamma)
        d_prim = prim.update(s, a, r, s2, a2)
        d_opt = opt.update(s, a, rho, s2, a2, discount=disc)
        assert d_prim == d_opt
        assert prim.traces() == opt.traces()
    assert prim.table().keys() == opt.table().keys()
    for s, row in prim.table().items():
        assert np.array_equal(row, opt.q(s))


def test_three_step_option_target_is_smdp():
    """A deterministic 3-step option: delta = r1 + g r2 + g^2 r3 + g^3 Q(s', o') - Q(s, o).

    gamma = 0.9. Q(s', o') is first made 1.0 by one terminal backup (0.5 * 2). PLASTK's form
    (list folded the other way, bootstrap with gamma) gives a different number; with
    gamma = 1 the two would agree, which is why only a discounted case can catch it.
    """
    g, lam = 0.9, 0.9
    ag = agent(n_actions=2, gamma=g, lambda_=lam)
    ag.update("s'", 1, 2.0, "end", None)
    assert ag.q("s'")[1] == 1.0
    r1, r2, r3 = 1.0, -2.0, 3.0
    rho, disc = smdp_return([r1, r2, r3], g)
    assert disc == pytest.approx(g**3, rel=1e-15)
    delta = ag.update("s", 0, rho, "s'", 1, discount=disc)
    expected = r1 + g * r2 + g**2 * r3 + g**3 * 1.0 - 0.0
    assert delta == pytest.approx(expected, rel=1e-12)  # 2.359
    assert ag.q("s")[0] == pytest.approx(0.5 * expected, rel=1e-12)
    # The trace of (s, o) decays by gamma^tau lambda, not gamma lambda.
    assert ag.traces() == pytest.approx({("s", 0): g**3 * lam})
    plastk = (r3 + g * r2 + g**2 * r1) + g * 1.0
    assert abs(plastk - expected) > 0.5


def test_smdp_return_values():
    assert smdp_return([1.0, 2.0, 3.0], 0.5) == (1.0 + 0.5 * 2.0 + 0.25 * 3.0, 0.125)
    assert smdp_return([-1.0] * 4, 1.0) == (-4.0, 1.0)
    assert smdp_return([7.5], 0.997) == (7.5, 0.997)
    with pytest.raises(ValueError, match="empty"):
        smdp_return([], 0.9)
    with pytest.raises(ValueError, match="gamma"):
        smdp_return([1.0], 1.5)


def test_replacing_keeps_the_other_actions_traces():
    """e(s, a_t) = 1 leaves e(s, b) for b != a_t decaying (no zeroing of the state's row)."""
    ag = agent(n_actions=2, lambda_=0.5)
    ag.update("s", 0, 0.0, "s", 1)
    ag.update("s", 1, 0.0, "s", 0)
    assert ag.traces() == pytest.approx({("s", 0): 0.25, ("s", 1): 0.5})
    ag.update("s", 0, 0.0, "s", 1)  # revisit: (s, 0) back to 1 (then decayed), (s, 1) kept
    assert ag.traces() == pytest.approx({("s", 0): 0.5, ("s", 1): 0.25})
    ag.start_episode()
    assert ag.n_traces() == 0


# -- the sparse traces against the dense reference -----------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    lam=st.sampled_from([0.0, 0.3, 0.9, 1.0]),
    replacing=st.booleans(),
    smdp=st.booleans(),
)
def test_sparse_traces_match_dense_sarsa_lambda(seed, lam, replacing, smdp):
    """With pruning off, the sparse lazily-scaled traces give Fig. 7.11's Q (to rounding),
    also with a different SMDP discount gamma^tau at every step."""
    p = SarsaParams(alpha=0.3, gamma=0.95, lambda_=lam, replacing=replacing, trace_threshold=0.0)
    trans = random_transitions(seed, n=150, n_states=6, n_actions=3, p_end=0.05)
    disc = None
    if smdp:
        taus = np.random.default_rng(seed + 1).integers(1, 6, len(trans))
        disc = [p.gamma ** int(t) for t in taus]
    ag = SarsaLambda(3, p)
    for i, (s, a, r, s2, a2) in enumerate(trans):
        ag.update(s, a, r, s2, a2, discount=None if disc is None else disc[i])
    ref = dense_reference(trans, 6, 3, p, disc)
    np.testing.assert_allclose(as_dense(ag, 6), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("replacing", [True, False])
def test_more_live_traces_than_the_first_arrays_hold(replacing):
    """Pruning off, 200 states x 3 actions: the live traces outgrow their first arrays
    (``_INITIAL_TRACES``), which grow; Q is still Fig. 7.11's."""
    p = SarsaParams(alpha=0.3, gamma=1.0, lambda_=1.0, replacing=replacing, trace_threshold=0.0)
    trans = random_transitions(11, n=900, n_states=200, n_actions=3, p_end=0.0)
    ag = SarsaLambda(3, p)
    most = 0
    for t in trans:
        ag.update(*t)
        most = max(most, ag.n_traces())
    assert most > 2 * sarsa_mod._INITIAL_TRACES
    np.testing.assert_allclose(as_dense(ag, 200), dense_reference(trans, 200, 3, p), rtol=1e-9)


def test_long_decay_renormalises_exactly():
    """Past ``scale < 1e-150`` the lazy traces are renormalised; Q still matches Fig. 7.11."""
    p = SarsaParams(alpha=0.5, gamma=1.0, lambda_=0.3, trace_threshold=0.0)
    trans = [((i % 7,), 0, float(i % 3), ((i + 1) % 7,), 0) for i in range(800)]  # 0.3^800
    ag = SarsaLambda(1, p)
    for t in trans:
        ag.update(*t)
    np.testing.assert_allclose(as_dense(ag, 7), dense_reference(trans, 7, 1, p), rtol=1e-12)
    assert all(math.isfinite(e) for e in ag.traces().values())


@pytest.mark.parametrize("replacing", [True, False])
def test_trace_pruning_bounds_the_live_traces(replacing):
    """A 5000-state chain with gamma lambda = 0.9 and threshold 1e-4 keeps only the traces
    with 0.9^k >= 1e-4, k >= 1: 87 of them, whatever the episode length."""
    ag = agent(lambda_=0.9, replacing=replacing)
    most = 0
    for i in range(5000):
        ag.update(i, 0, 0.0, i + 1, 0)
        most = max(most, ag.n_traces())
        assert min(ag.traces().values()) >= 1e-4
    bound = math.floor(math.log(1e-4) / math.log(0.9))
    assert bound == 87
    assert most == bound
    assert ag.n_states() == 5001


# -- exploration, table, persistence --------------------------------------------------------


def test_epsilon_schedule_and_clock():
    """eps(t) = eps_inf + (eps0 - eps_inf) 2^(-t / half_life), TF values (Sec. 5.1)."""
    ag = SarsaLambda(3, SarsaParams(epsilon0=1.0, epsilon_inf=0.001, half_life=400))
    assert ag.epsilon(0) == 1.0
    assert ag.epsilon(400) == pytest.approx(0.001 + 0.999 / 2, rel=1e-15)
    assert ag.epsilon(800) == pytest.approx(0.001 + 0.999 / 4, rel=1e-15)
    assert ag.epsilon(10**7) == pytest.approx(0.001)
    assert ag.epsilon() == ag.epsilon(0)
    for _ in range(5):
        ag.select("s")
    ag.select("s", greedy=True, advance_clock=False)
    ag.select("s", advance_clock=False)
    assert ag.steps == 5
    assert ag.epsilon() == ag.epsilon(5)
    ag.steps = 400
    assert ag.epsilon() == ag.epsilon(400)


def test_exploration_and_tie_breaking_are_uniform_and_seeded():
    explore = SarsaLambda(4, SarsaParams(epsilon0=1.0, epsilon_inf=1.0), seed=1)
    counts = np.bincount([explore.select("s") for _ in range(8000)], minlength=4)
    assert np.all(np.abs(counts / 8000 - 0.25) < 0.03)
    tied = SarsaLambda(3, SarsaParams(), seed=2)  # eps = 0: greedy, three-way tie at 0
    counts = np.bincount([tied.select("s") for _ in range(6000)], minlength=3)
    assert np.all(np.abs(counts / 6000 - 1 / 3) < 0.03)
    tied.update("s", 2, 1.0, "end", None)  # now action 2 is strictly best
    assert {tied.select("s") for _ in range(50)} == {2}
    runs = [
        [SarsaLambda(4, SarsaParams(epsilon0=0.5), seed=7).select(i) for i in range(100)]
        for _ in range(2)
    ]
    assert runs[0] == runs[1]


def test_optimistic_initialisation_visible_in_new_rows():
    ag = SarsaLambda(4, SarsaParams(q_init=1.0))
    assert np.array_equal(ag.q(("new",)), np.ones(4))
    assert ag.n_states() == 0  # q() does not create the row
    ag.select(("new",))
    assert ag.n_states() == 1
    assert np.array_equal(ag.table()[("new",)], np.ones(4))
    ag.q(("new",))[0] = -5.0  # a copy
    assert ag.q(("new",))[0] == 1.0


def test_table_grows_with_visited_states_only():
    ag = agent(n_actions=2, lambda_=0.0)
    for _ in range(100):
        for s in ("a", "b", "c"):
            ag.select(s)
    assert ag.n_states() == 3
    for i in range(1000):  # well past the initial capacity: growth keeps every value
        ag.update((i, "x"), i % 2, float(i), "end", None)
    assert ag.n_states() == 1003
    table = ag.table()
    assert len(table) == 1003
    for i in range(1000):
        assert table[(i, "x")][i % 2] == 0.5 * i
        assert table[(i, "x")][1 - i % 2] == 0.0
    assert ag.states()[:3] == ["a", "b", "c"]


def test_update_rejects_bad_arguments():
    ag = agent(n_actions=2)
    with pytest.raises(ValueError, match="action"):
        ag.update("s", 2, 0.0, "t", 0)
    with pytest.raises(ValueError, match="action"):
        ag.update("s", 0, 0.0, "t", -1)
    with pytest.raises(ValueError, match="finite"):
        ag.update("s", 0, float("nan"), "t", 0)
    with pytest.raises(ValueError, match="discount"):
        ag.update("s", 0, 0.0, "t", 0, discount=1.5)
    with pytest.raises(ValueError, match="alpha"):
        SarsaParams(alpha=0.0)
    with pytest.raises(ValueError, match="half_life"):
        SarsaParams(half_life=0.0)
    with pytest.raises(ValueError, match="n_actions"):
        SarsaLambda(0)


def test_save_load_round_trip(tmp_path):
    p = SarsaParams(alpha=0.2, gamma=0.997, lambda_=0.9, epsilon0=0.3, q_init=1.0)
    ag = SarsaLambda(3, p, seed=5)
    states = [(np.int64(3), 1, 2), ("x", (1, "y")), 7, "plain"]
    for i, s in enumerate(states * 5):
        a = ag.select(s)
        ag.update(s, a, float(i), states[(i + 1) % 4], 0)
    path = ag.save(tmp_path / "tf_0_3", provenance={"option": "TF_03"})
    assert path.name == "tf_0_3.npz"
    meta = json.loads((tmp_path / "tf_0_3.json").read_text())
    assert meta["format"] == FORMAT_NAME
    assert meta["states"][0] == [3, 1, 2] and meta["states"][1] == ["x", [1, "y"]]
    for name in ("tf_0_3", "tf_0_3.npz", "tf_0_3.json"):
        back = SarsaLambda.load(tmp_path / name)
        assert back.params == p and back.n_actions == 3 and back.steps == ag.steps
        assert back.states() == [(3, 1, 2), ("x", (1, "y")), 7, "plain"]
        for s, row in ag.table().items():
            assert np.array_equal(back.q(s), row)
    # The generator state travels too: both go on choosing the same actions.
    assert [ag.select(s) for s in states * 10] == [back.select(s) for s in states * 10]


def test_save_rejects_unsaveable_states(tmp_path):
    ag = agent()
    ag.select((1.5, 2))
    with pytest.raises(ValueError, match="states must be ints"):
        ag.save(tmp_path / "bad")
    assert not list(tmp_path.iterdir())


def test_load_bad_files_raise_clear_errors(tmp_path):
    ag = agent(n_actions=2)
    ag.select((1, 2))
    ag.select((3, 4))
    ag.save(tmp_path / "q")
    npz, js = tmp_path / "q.npz", tmp_path / "q.json"
    good_npz, good_js = npz.read_bytes(), js.read_text()

    with pytest.raises(SarsaFormatError, match="file not found"):
        SarsaLambda.load(tmp_path / "nothing")
    npz.write_bytes(b"not a zip archive")
    with pytest.raises(ValueError, match="not a readable npz"):
        SarsaLambda.load(npz)
    npz.write_bytes(good_npz)

    def with_meta(**changes) -> None:
        meta = json.loads(good_js)
        meta.update(changes)
        js.write_text(json.dumps(meta))

    js.write_text("{ truncated")
    with pytest.raises(SarsaFormatError, match="not readable JSON"):
        SarsaLambda.load(js)
    with_meta(format="soda-gng")
    with pytest.raises(SarsaFormatError, match="format is 'soda-gng'"):
        SarsaLambda.load(js)
    with_meta(n_actions=3)
    with pytest.raises(SarsaFormatError, match=r"q has shape \(2, 2\)"):
        SarsaLambda.load(js)
    with_meta(states=[[1, 2], [1, 2]])
    with pytest.raises(SarsaFormatError, match="duplicates"):
        SarsaLambda.load(js)
    with_meta(states=[[1, 2]], n_states=1)
    with pytest.raises(SarsaFormatError, match="q has shape"):
        SarsaLambda.load(js)
    with_meta(params={"alpha": 0.5, "bogus": 1})
    with pytest.raises(SarsaFormatError, match="unknown entries"):
        SarsaLambda.load(js)
    with_meta(params={"alpha": 7.0})
    with pytest.raises(SarsaFormatError, match="bad params"):
        SarsaLambda.load(js)
    js.write_text(good_js)
    assert SarsaLambda.load(js).n_states() == 2


# -- Sutton & Barto's windy grid world (Example 6.5) ----------------------------------------

WIND = (0, 0, 0, 1, 1, 1, 2, 2, 1, 0)  # upward push of each of the 10 columns
MOVES = ((-1, 0), (1, 0), (0, 1), (0, -1))  # up, down, right, left (rows grow downwards)
START, GOAL = (3, 0), (3, 7)


def windy_step(s: tuple[int, int], a: int) -> tuple[int, int]:
    """The wind of the column the agent leaves shifts it up; the 7 x 10 border clips."""
    (r, c), (dr, dc) = s, MOVES[a]
    return min(max(r + dr - WIND[c], 0), 6), min(max(c + dc, 0), 9)


def windy_greedy_length(ag: SarsaLambda, cap: int = 100) -> int:
    s, n = START, 0
    while s != GOAL and n < cap:
        s = windy_step(s, ag.select(s, greedy=True, advance_clock=False))
        n += 1
    return n


def windy_train(ag: SarsaLambda, episodes: int, on_episode=None) -> list[int]:
    """Sarsa on the windy grid, reward -1 per step; returns the episode lengths."""
    lengths = []
    for _ in range(episodes):
        ag.start_episode()
        s, a, n = START, ag.select(START), 0
        while True:
            s2 = windy_step(s, a)
            n += 1
            if s2 == GOAL:
                ag.update(s, a, -1.0, s2, None)
                break
            a2 = ag.select(s2)
            ag.update(s, a, -1.0, s2, a2)
            s, a = s2, a2
        lengths.append(n)
        if on_episode is not None:
            on_episode(ag)
    return lengths


def test_windy_grid_shortest_path_is_15():
    """Breadth-first search on the grid itself: the optimum the learners are held to."""
    dist, todo = {START: 0}, deque([START])
    while todo:
        s = todo.popleft()
        for a in range(4):
            s2 = windy_step(s, a)
            if s2 not in dist:
                dist[s2] = dist[s] + 1
                todo.append(s2)
    assert dist[GOAL] == 15


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_windy_grid_book_settings(seed):
    """S&B's settings (one-step Sarsa, alpha 0.5, constant epsilon 0.1, Q = 0): 8000 steps
    complete about 170 episodes (Fig. 6.11; 20 seeds here give 139-177) and the greedy path
    reaches the 15-step optimum within the first 200 episodes (20 seeds: by episode 50-186).

    With epsilon held at 0.1 and alpha = 0.5 the greedy path does not *stay* at 15: over
    episodes 300-500 it is 15 in 0.5 % to 75 % of the checks depending on the seed, 16-21 or
    a loop otherwise (an independent dense implementation behaves the same). Hence the
    annealed test below for the final greedy path.
    """
    ag = SarsaLambda(4, SarsaParams(alpha=0.5, lambda_=0.0, epsilon0=0.1, epsilon_inf=0.1), seed)
    greedy: list[int] = []
    lengths = windy_train(ag, 200, lambda a: greedy.append(windy_greedy_length(a)))
    episodes_by_8000 = int(np.searchsorted(np.cumsum(lengths), 8000)) + 1
    assert 130 <= episodes_by_8000 <= 200
    assert min(greedy) == 15
    assert ag.n_states() <= 70


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_windy_grid_greedy_path_is_15(seed):
    """The same Sarsa with epsilon annealed from 0.1 to 0 (half-life 1000 steps): after 500
    episodes the greedy path is the 15-step optimum (30 of 30 seeds tried)."""
    p = SarsaParams(alpha=0.5, lambda_=0.0, epsilon0=0.1, epsilon_inf=0.0, half_life=1000)
    ag = SarsaLambda(4, p, seed)
    windy_train(ag, 500)
    assert windy_greedy_length(ag) == 15


def test_set_q_adds_rows_past_the_initial_capacity_and_checks_its_values():
    """``set_q`` on more new states than the table's first capacity (64 rows): every row
    keeps its values through the growth; wrong shapes and non-finite values are refused."""
    agent = SarsaLambda(3)
    for k in range(200):
        agent.set_q(("s", k), [k, -k, 0.5])
    assert agent.n_states() == 200
    for k in (0, 63, 64, 199):
        assert list(agent.q(("s", k))) == [k, -k, 0.5]
    with pytest.raises(ValueError, match="3 finite numbers"):
        agent.set_q("x", [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        agent.set_q("x", [1.0, float("nan"), 0.0])
    assert agent.n_states() == 200
