"""Feature functions of a GNG (eq. 3.1-3.3), winner, Top-n, perceptual neighbourhoods."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soda.learn.features import (
    DRIFT_CAP,
    SEGMENT,
    FeatureMap,
    _segment_bound,
    _segment_limit,
    _sqdists,
    activations,
    drift,
    feature_map,
    perceptual_neighbourhood,
    segment_sums,
    top_n,
    top_n_indices,
    top_n_near,
    top_n_of,
    winner,
    winner_index,
    winner_near,
)
from soda.learn.gng import GNGParams, HomeostaticGNG, sqdist, sqdist_below


def triangle() -> HomeostaticGNG:
    """Units id 7 at (0,0), id 3 at (1,0), id 5 at (0,2); edges 7-3 (length 1), 7-5 (2)."""
    return HomeostaticGNG.from_state(
        GNGParams(max_units=8),
        weights=np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]),
        ids=np.array([7, 3, 5]),
        errors=np.zeros(3),
        edges=np.array([[3, 7], [5, 7]]),
        edge_ages=np.array([0, 0]),
    )


def no_bounds(fm: FeatureMap) -> tuple[tuple[np.ndarray, np.ndarray], float]:
    """``top_n_near``'s drift bounds and move for a search with no previous scan."""
    return (np.full(fm.n_units, -np.inf), np.zeros(1)), np.inf


def trained_gng(seed: int = 0) -> tuple[HomeostaticGNG, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = GNGParams(lambda_=50, beta=0.01, eps_b=0.1, eps_n=0.01, error_threshold=3e-3, max_units=200)
    Y = rng.uniform(1.0, 2.0, (20_000, 6))
    g = HomeostaticGNG(6, p, seed=seed, init_range=(1.0, 2.0))
    g.train(Y)
    return g, rng.uniform(1.0, 2.0, (300, 6))


def test_sigma_is_mean_edge_length():
    assert FeatureMap.from_gng(triangle()).sigma == pytest.approx(1.5, rel=1e-15)  # (1 + 2) / 2
    g, _ = trained_gng()
    w = dict(zip(g.unit_ids.tolist(), g.weights_of_alive, strict=True))
    mean = np.mean([np.linalg.norm(w[a] - w[b]) for a, b in g.edges.tolist()])
    assert FeatureMap.from_gng(g).sigma == pytest.approx(mean, rel=1e-12)


def test_hand_computed_activations():
    g = triangle()
    f = activations(g, np.array([1.0, 1.0]))  # d^2 = 2, 1, 2 for ids 7, 3, 5; sigma^2 = 2.25
    np.testing.assert_allclose(f, np.exp(-np.array([2.0, 1.0, 2.0]) / 2.25), rtol=1e-15)
    f = activations(g, np.array([0.1, 1.5]))  # d^2 = 2.26, 3.06, 0.26
    np.testing.assert_allclose(f, np.exp(-np.array([2.26, 3.06, 0.26]) / 2.25), rtol=1e-14)


def test_batched_activations_equal_single():
    g, Y = trained_gng()
    fm = feature_map(g)
    F = fm.activations(Y)
    assert F.shape == (len(Y), g.n_units)
    for t in range(0, len(Y), 37):
        assert np.array_equal(F[t], fm.activations(Y[t]))


def test_top_n_decreasing_with_ties_by_id():
    g = triangle()
    assert top_n(g, np.array([0.1, 1.5]), 3) == (5, 7, 3)
    assert top_n(g, np.array([1.0, 1.0]), 3) == (3, 5, 7)  # ids 7 and 5 tie: 5 first
    assert top_n(g, np.array([1.0, 1.0]), 2) == (3, 5)
    assert top_n(g, np.array([1.0, 1.0]), 10) == (3, 5, 7)  # n > units: all of them
    assert winner(g, np.array([0.1, 1.5])) == 5
    assert winner(g, np.array([-1.0, 1.0])) == 5  # ids 7 and 5 tie again: 5 wins


def test_top_n_follows_activations_order():
    g, Y = trained_gng()
    fm = feature_map(g)
    for y in Y[:50]:
        f = fm.activations(y)
        order = tuple(int(fm.ids[k]) for k in np.argsort(-f, kind="stable")[:4])
        assert fm.top_n(y, 4) == order
        assert fm.winner(y) == order[0]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 8))
def test_top_n_kernel_matches_a_full_sort(seed, n):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 40))
    W = rng.integers(0, 3, (m, 4)).astype(np.float64)  # small integers: many exact ties
    ids = rng.permutation(1000)[:m].astype(np.int64)
    y = rng.integers(0, 3, 4).astype(np.float64)
    d2 = _sqdists(W, y[None, :])[0]
    ref = np.lexsort((ids, d2))[: min(n, m)]
    assert top_n_indices(W, ids, y, n).tolist() == ref.tolist()
    assert winner_index(W, ids, y) == ref[0]


def test_perceptual_neighbourhood_is_the_winner_of_each_input():
    g, Y = trained_gng()
    fm = feature_map(g)
    win = perceptual_neighbourhood(fm, Y)
    assert win.dtype == np.int64 and win.shape == (len(Y),)
    assert win.tolist() == [fm.winner(y) for y in Y]
    i = int(win[0])
    inside = Y[win == i]
    assert len(inside) >= 1
    F = fm.activations(inside)
    assert (np.argmax(F, axis=1) == fm.index_of(i)).all()


def test_winner_matches_the_gng_own_nearest_unit():
    g, Y = trained_gng()
    fm = feature_map(g)
    for y in Y[:30]:
        h = g.copy()  # one GNG step moves its s1 by eps_b: that unit must be fm.winner(y)
        before = dict(zip(h.unit_ids.tolist(), h.weights_of_alive, strict=True))
        h.update(y)
        after = dict(zip(h.unit_ids.tolist(), h.weights_of_alive, strict=True))
        s1 = fm.winner(y)
        np.testing.assert_allclose(after[s1], before[s1] + h.params.eps_b * (y - before[s1]))


def test_snapshot_is_frozen_and_independent():
    g, Y = trained_gng()
    fm = FeatureMap.from_gng(g)
    w0 = fm.weights.copy()
    g.train(Y)
    assert np.array_equal(fm.weights, w0)
    with pytest.raises(ValueError):
        fm.weights[0, 0] = 1.0
    with pytest.raises(AttributeError):
        fm.sigma = 2.0  # type: ignore[misc]


def test_activations_need_edges_but_winner_does_not():
    g = HomeostaticGNG(2, GNGParams(), init_weights=np.array([[0.0, 0.0], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="sigma"):
        activations(g, np.array([0.2, 0.0]))
    assert winner(g, np.array([0.9, 0.0])) == 1
    with pytest.raises(ValueError, match="shape"):
        winner(g, np.array([0.9, 0.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        top_n(g, np.array([np.nan, 0.0]), 2)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_units=st.integers(1, 100),
    dim=st.sampled_from([1, 3, 4, 7, 180]),
    n=st.integers(1, 8),
)
def test_pruned_winner_and_top_n_of_distances_are_exact(seed, n_units, dim, n):
    """``winner_near`` (triangle-inequality pruning) is ``winner_index`` from any guess,
    and ``top_n_of`` ranks distances as a full sort, exact ties included."""
    rng = np.random.default_rng(seed)
    W = rng.integers(0, 4, (n_units, dim)).astype(np.float64) * 0.5  # many exact ties
    W[: n_units // 3] = rng.random((n_units // 3, dim)) * 8.0
    ids = rng.permutation(10 * n_units)[:n_units].astype(np.int64)
    fm = FeatureMap(W, ids, 1.0)
    seg, sy = fm.unit_segments, np.empty(fm.n_segments)
    for trial in range(10):
        y = W[rng.integers(n_units)] + (trial % 3) * rng.normal(0.0, 0.3, dim)
        if trial % 4 == 3:
            y = rng.integers(0, 4, dim).astype(np.float64) * 0.5
        want = winner_index(fm.weights, fm.ids, y)
        for guess in {0, n_units - 1, int(rng.integers(n_units)), want}:
            assert winner_near(fm.weights, fm.ids, fm.unit_distances, seg, y, guess, sy) == want
        d = np.array([sqdist(fm.weights[i], y) for i in range(n_units)])
        order = sorted(range(n_units), key=lambda i: (d[i], ids[i]))[: min(n, n_units)]
        assert top_n_of(d, fm.ids, n).tolist() == order


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), dim=st.sampled_from([1, 5, 16, 33, 180]))
def test_bounded_distance_is_sqdist_or_a_partial_sum_above_the_bound(seed, dim):
    rng = np.random.default_rng(seed)
    w, y = rng.random(dim) * 8.0, rng.random(dim) * 8.0
    d = sqdist(w, y)
    assert sqdist_below(w, y, np.inf) == d  # the same arithmetic, to the bit
    assert sqdist_below(w, y, d) == d  # never stops at the distance itself
    for bound in (0.0, d / 3, d * 0.999):
        partial = sqdist_below(w, y, bound)
        assert bound < partial <= d


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_units=st.integers(1, 100),
    dim=st.sampled_from([1, 3, 4, 7, 180]),
    n=st.integers(1, 8),
)
def test_pruned_top_n_is_the_full_scan_from_any_seeds(seed, n_units, dim, n):
    """``top_n_near`` (triangle-inequality pruning against the n-th best) is
    ``top_n_indices`` from any guess and any set of seed rows (the answer itself, in either
    order, or distinct rows drawn at random), exact ties and duplicate prototypes included."""
    rng = np.random.default_rng(seed)
    W = rng.integers(0, 4, (n_units, dim)).astype(np.float64) * 0.5  # many exact ties
    W[: n_units // 3] = rng.random((n_units // 3, dim)) * 8.0
    ids = rng.permutation(10 * n_units)[:n_units].astype(np.int64)
    fm = FeatureMap(W, ids, 1.0)
    out = np.empty(min(n, n_units), np.int64)
    seg, sy, dist = fm.unit_segments, np.empty(fm.n_segments), np.empty(n_units)
    for trial in range(10):
        y = W[rng.integers(n_units)] + (trial % 3) * rng.normal(0.0, 0.3, dim)
        if trial % 4 == 3:
            y = rng.integers(0, 4, dim).astype(np.float64) * 0.5
        want = top_n_indices(fm.weights, fm.ids, y, n).tolist()
        drawn = rng.permutation(n_units)[: int(rng.integers(1, len(out) + 1))].tolist()
        starts = [[g] for g in {0, n_units - 1, int(rng.integers(n_units)), want[0]}]
        for seeds in [*starts, want, want[::-1], drawn]:
            out[:] = -1
            out[: len(seeds)] = seeds
            D, order = fm.unit_distances, fm.unit_order
            top_n_near(
                fm.weights, fm.ids, D, order, seg, y, n, len(seeds), out, sy, dist, *no_bounds(fm)
            )
            assert dist[: len(want)].tolist() == [sqdist(fm.weights[i], y) for i in want]
            assert out.tolist() == want


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_units=st.integers(1, 80),
    dim=st.sampled_from([1, 4, 15, 180]),
    n=st.integers(1, 5),
    offset=st.sampled_from([0.0, 1e6]),
)
def test_drift_bounds_keep_top_n_exact_along_a_walk(seed, n_units, dim, n, offset):
    """``top_n_near`` with drift bounds carried from scan to scan, seeded with the last
    answer as ``observe`` seeds it, is ``top_n_indices`` at every step of a walk of small
    moves, jumps onto prototypes or tie lattice points, and restarts with no previous scan
    (``drift`` of a NaN scan): ties, duplicates and components about 1e6 included. The
    total drift never passes ``DRIFT_CAP`` (the bounds are dropped first). ``Percept``,
    which keeps its own bounds, gives the same Top-n."""
    from soda.learn.options import Percept

    rng = np.random.default_rng(seed)
    W = offset + rng.integers(0, 4, (n_units, dim)).astype(np.float64) * 0.5
    W[: n_units // 3] += rng.random((n_units // 3, dim)) * 8.0
    ids = rng.permutation(10 * n_units)[:n_units].astype(np.int64)
    fm = FeatureMap(W, ids, 1.0)
    percept = Percept(fm)
    D, order, seg = fm.unit_distances, fm.unit_order, fm.unit_segments
    sy, dist = np.empty(fm.n_segments), np.empty(n_units)
    (base, total), _ = no_bounds(fm)
    out = np.zeros(min(n, n_units), np.int64)
    y_prev = np.full(dim, np.nan)
    y = W[rng.integers(n_units)].copy()
    seeds = 1
    for step in range(80):
        kind = rng.integers(10)
        if kind == 0:
            y = W[rng.integers(n_units)].copy()
        elif kind == 1:
            y = offset + rng.integers(0, 4, dim).astype(np.float64) * 0.5
        elif kind == 2:
            y_prev = np.full(dim, np.nan)  # no previous scan: the bounds are dropped
        else:
            y = y + rng.normal(0.0, 10.0 ** rng.uniform(-6, 0), dim)
        want = top_n_indices(fm.weights, fm.ids, y, n).tolist()
        moved = drift(y, y_prev)
        top_n_near(
            fm.weights, fm.ids, D, order, seg, y, n, seeds, out, sy, dist, (base, total), moved
        )
        assert out.tolist() == want, step
        assert dist[: len(want)].tolist() == [sqdist(fm.weights[i], y) for i in want]
        assert 0.0 <= total[0] <= DRIFT_CAP
        assert percept(y, n, 0)[0] == tuple(fm.ids[want].tolist())
        y_prev, seeds = y.copy(), len(out)


def test_drift_bounds_skip_a_unit_that_a_move_too_small_would_hide():
    """The bounds are used: a unit seen at distance 10 is skipped when the caller claims
    the scan did not move (a lie: it moved by 9), and found when it says how far it moved.
    Units at 0 and 10 in one dimension; the first scan at 0, the second at 9."""
    fm = FeatureMap(np.array([[0.0], [10.0]]), np.array([0, 1]), 1.0)
    D, order, seg = fm.unit_distances, fm.unit_order, fm.unit_segments
    for moved, want in ((0.0, 0), (drift(np.array([9.0]), np.array([0.0])), 1)):
        (base, total), first = no_bounds(fm)
        out, sy, dist = np.array([1]), np.empty(fm.n_segments), np.empty(2)
        top_n_near(
            fm.weights,
            fm.ids,
            D,
            order,
            seg,
            np.array([0.0]),
            1,
            1,
            out,
            sy,
            dist,
            (base, total),
            first,
        )
        assert out.tolist() == [0] and base[1] == pytest.approx(10.0)  # unit 1 was measured
        top_n_near(
            fm.weights,
            fm.ids,
            D,
            order,
            seg,
            np.array([9.0]),
            1,
            1,
            out,
            sy,
            dist,
            (base, total),
            moved,
        )
        assert out.tolist() == [want]


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    dim=st.sampled_from([1, 3, 15, 180]),
    scale=st.sampled_from([1e-300, 1e-6, 1.0, 1e6, 1e150]),
)
def test_drift_bounds_the_exact_move(seed, dim, scale):
    """``drift`` (a reassociated, vectorised sum) is above the exact distance (summed in
    exact rational arithmetic) and within ``PRUNE_MARGIN`` and 1e-12 of it; a NaN
    ``y_prev`` gives inf."""
    from fractions import Fraction

    from soda.learn.features import PRUNE_MARGIN

    rng = np.random.default_rng(seed)
    y = rng.normal(0.0, scale, dim)
    y_prev = y + rng.normal(0.0, scale, dim) * 10.0 ** rng.uniform(-8, 0)
    exact = float(sum((Fraction(a) - Fraction(b)) ** 2 for a, b in zip(y, y_prev))) ** 0.5
    bound = drift(y, y_prev)
    assert exact <= bound <= exact * (1.0 + 2 * PRUNE_MARGIN) + 2e-12
    assert drift(y, np.full(dim, np.nan)) == np.inf


def test_segment_sums_by_hand():
    """20 components: one full segment of 15 and one of 5, each sum over sqrt(its length)."""
    assert SEGMENT == 15
    x = np.arange(1.0, 21.0)
    out = np.empty(2)
    # It returns a bound on the largest |x_k| (20): the largest segment's sum of |x_k|.
    assert segment_sums(x, out) == 120.0
    assert out == pytest.approx([120.0 / np.sqrt(15.0), 90.0 / np.sqrt(5.0)], rel=1e-15)
    # w - y constant on each segment: Cauchy-Schwarz holds with equality
    w, y = np.r_[np.full(15, 3.0), np.full(5, 1.0)], np.zeros(20)
    sw, sy = np.empty(2), np.empty(2)
    segment_sums(w, sw), segment_sums(y, sy)
    assert _segment_bound(sw, sy) == pytest.approx(15 * 9.0 + 5 * 1.0, rel=1e-14)
    # a beam that alone differs is seen at 1/|b| of its square
    y[3] = 2.0
    segment_sums(y, sy)
    assert _segment_bound(sw, sy) == pytest.approx((45.0 - 2.0) ** 2 / 15 + 5.0, rel=1e-14)


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    dim=st.sampled_from([1, 7, 15, 16, 44, 180]),
    scale=st.sampled_from([1e-3, 1.0, 8.0, 1e6]),
    offset=st.sampled_from([0.0, 1.0, 1e6]),
)
def test_segment_bound_never_exceeds_the_distance(seed, dim, scale, offset):
    """``L(w, y) <= ||w - y||^2`` (the bound that skips units), and past ``_segment_limit``
    of a distance the computed ``sqdist`` is strictly above that distance, at any magnitude
    (near-equal large components are where the segment sums lose the most to rounding)."""
    rng = np.random.default_rng(seed)
    w = offset + scale * rng.random(dim)
    y = w + scale * rng.normal(0.0, 10.0 ** rng.uniform(-8, 0), dim)
    n_seg = -(-dim // SEGMENT)
    sw, sy = np.empty(n_seg), np.empty(n_seg)
    top = max(segment_sums(w, sw), segment_sums(y, sy))
    d = sqdist(w, y)
    bound = _segment_bound(sw, sy)
    assert bound <= _segment_limit(d, top, n_seg)
    for best in (0.0, d / 4, d * 0.999999):
        if bound > _segment_limit(best, top, n_seg):
            assert d > best


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_units=st.integers(2, 60),
    dim=st.sampled_from([3, 15, 180]),
    n=st.integers(1, 5),
)
def test_pruned_search_is_exact_on_large_near_equal_components(seed, n_units, dim, n):
    """Winner and Top-n with the segment bound stay the full scan's when every component is
    about 1e6 and units differ in the last digits (ties included)."""
    rng = np.random.default_rng(seed)
    W = 1e6 + rng.integers(0, 3, (n_units, dim)) * 1e-4
    W[: n_units // 2] += rng.random((n_units // 2, dim)) * 1e-3
    fm = FeatureMap(W, np.arange(n_units) * 3 + 1, 1.0)
    seg, sy = fm.unit_segments, np.empty(fm.n_segments)
    out = np.empty(min(n, n_units), np.int64)
    for trial in range(6):
        y = fm.weights[rng.integers(n_units)] + rng.normal(0.0, 1e-4, dim) * (trial % 2)
        want = top_n_indices(fm.weights, fm.ids, y, n).tolist()
        for guess in (0, n_units - 1, want[0]):
            assert winner_near(fm.weights, fm.ids, fm.unit_distances, seg, y, guess, sy) == want[0]
            D, order = fm.unit_distances, fm.unit_order
            out[0] = guess
            top_n_near(
                fm.weights, fm.ids, D, order, seg, y, n, 1, out, sy, np.empty(n), *no_bounds(fm)
            )
            assert out.tolist() == want


def test_an_exact_tie_at_the_segment_bound_still_goes_to_the_smaller_id():
    """Two prototypes at exactly the same distance from the scan, each constant on every
    segment, so the segment bound equals the distance (up to rounding, which here puts it
    just above): the unit with the smaller id must win from either guess, so the bound may
    not rule out a unit it meets with equality."""
    y = np.zeros(180)
    fm = FeatureMap(np.stack([np.full(180, 0.7), np.full(180, -0.7)]), np.array([5, 2]), 1.0)
    seg, sy = fm.unit_segments, np.empty(fm.n_segments)
    out = np.empty(2, np.int64)
    for guess in (0, 1):
        assert winner_near(fm.weights, fm.ids, fm.unit_distances, seg, y, guess, sy) == 1
        D, order = fm.unit_distances, fm.unit_order
        out[:] = [guess, 1 - guess]  # seeded with row 0 alone, then with rows 1 and 0
        top_n_near(
            fm.weights, fm.ids, D, order, seg, y, 2, 1 + guess, out, sy, np.empty(2), *no_bounds(fm)
        )
        assert out.tolist() == [1, 0]
