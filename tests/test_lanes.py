"""``lanes.add_lanes``: ``gng.sqdist``'s four accumulators as one vector, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from soda.learn.gng import sqdist, sqdist_below


def four_accumulators(w: np.ndarray, y: np.ndarray) -> float:
    """The distance as ``sqdist`` defines it, one scalar at a time in plain Python:
    component ``k`` into accumulator ``k % 4``, the last ``dim % 4`` into the first."""
    a = [0.0, 0.0, 0.0, 0.0]
    top = len(y) - len(y) % 4
    for k in range(len(y)):
        d = float(w[k]) - float(y[k])
        a[k % 4 if k < top else 0] += d * d
    return (a[0] + a[1]) + (a[2] + a[3])


def test_by_hand():
    """Squares 1e16, 1, 1, 1 in the four lanes and 1 more (the tail) in the first. The
    grouping shows in the rounding (doubles at 1e16 are 2 apart, and a tie rounds to 1e16):
    ``a0 = 1e16 + 1`` is 1e16, ``a0 + a1`` is 1e16 again, ``a2 + a3 = 2`` survives, so the
    result is 1e16 + 2, where a sum left to right loses every 1."""
    w = np.array([1e8, 1.0, 1.0, 1.0, 1.0])
    assert sqdist(w, np.zeros(5)) == 1e16 + 2.0
    assert ((1e16 + 1.0) + 1.0 + 1.0) + 1.0 == 1e16  # the order it must not take
    assert sqdist(np.array([3.0, 4.0]), np.zeros(2)) == 25.0  # no full group: all in the first


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    dim=st.integers(1, 200),
    scale=st.sampled_from([1e-300, 1e-3, 1.0, 30.0, 1e6, 1e150]),
    strided=st.booleans(),
)
def test_the_vector_is_the_four_scalar_chains_to_the_bit(seed, dim, scale, strided):
    """Any length (full groups and tails), any magnitude (subnormal squares, overflow to
    inf), contiguous rows or strided columns: ``sqdist`` is the plain four-accumulator sum,
    and ``sqdist_below`` with no bound is the same number."""
    rng = np.random.default_rng(seed)
    M = rng.normal(0.0, scale, (dim, 3))
    M[rng.random((dim, 3)) < 0.1] = 0.0
    if strided:
        w, y = M[:, 0], M[:, 1]  # columns: not contiguous
    else:
        w, y = np.ascontiguousarray(M[:, 0]), np.ascontiguousarray(M[:, 1])
    want = four_accumulators(w, y)
    got = sqdist(w, y)
    assert got == want or (np.isnan(got) and np.isnan(want))
    below = sqdist_below(w, y, np.inf)
    assert below == want or (np.isnan(below) and np.isnan(want))
