"""Perceptual features of a GNG: activations, winner, Top-n, perceptual neighbourhoods.

Eq. 3.1-3.3 (Sec. 3.1 step 2), for the GNG's units ``i`` with weights ``w_i``::

    f_i(y) = exp(-||w_i - y||^2 / sigma^2)                                     (3.1)
    sigma  = sum_{i, j<=i} n(i, j) ||w_i - w_j|| / sum_{i, j<=i} n(i, j)       (3.2)
    n(i, j) = 1 if units i and j share an edge, else 0                         (3.3)

i.e. ``sigma`` is the mean edge length (spec section 2 note: eq. 3.1 as written, not PLASTK's
``exp(-2 d^2 / m^2)``; rankings are the same, the scale of ``f`` differs).

- ``winner(y)`` = the id of ``argmax_i f_i(y)``; the *perceptual neighbourhood* of unit
  ``i`` is the set of inputs whose winner is ``i`` (Sec. 3.2).
- ``top_n(y, n)`` = ``Top^n(y) = <i_1, ..., i_n>``, the ids of the ``n`` largest ``f_i(y)`` in
  decreasing order (Sec. 3.2), hashed by callers into tabular Q indices.

Units are named by their stable GNG ids (never slot numbers), so tuples stay meaningful
when the GNG deletes units. Winner and Top-n rank by squared distance, ascending, which is
the same order as ``f`` decreasing because ``exp(-d / sigma^2)`` is strictly decreasing in
``d``; ranking distances also avoids the ties ``f`` would get where ``exp`` underflows to 0
(``d^2 / sigma^2 > 745``, common in 180-D). Exact distance ties go to the smaller id.
If ``n`` exceeds the number of units, ``top_n`` returns all of them.

``FeatureMap`` is a frozen snapshot (weights, ids, sigma) taken once from a trained GNG;
its numba kernels (``winner_index``, ``top_n_indices``) scan the weights once per call and
can be called from other numba kernels (TF and HC options run one per primitive step).

Speed (plumbing): ``winner_near`` finds the same winner as ``winner_index`` while computing
the distances of only the units the triangle inequality cannot rule out, starting from a
guess (the previous step's winner); the compiled A0 episode uses it every primitive step.
``top_n_near`` does the same for Top-n (the options' percept, ``options.Percept``),
starting from the previous step's Top-n. Both
also skip, before any distance, a unit whose *segment bound* (``segment_sums``) already
exceeds the best distance so far; ``top_n_near`` first skips, with one comparison, a unit
whose *drift bound* (its last known distance less how far the scans have moved since,
``drift``) does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

from soda.learn.gng import HomeostaticGNG, sqdist, sqdist_below

# --------------------------------------------------------------------------------------------
# numba kernels over (n, dim) weights and (n,) ids
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _ranks_before(d: float, i: int, d_other: float, other: int, ids: np.ndarray) -> bool:
    """Whether unit row ``i`` at squared distance ``d`` ranks before row ``other``:
    nearer, or as near with the smaller id (the one tie rule of winner and Top-n)."""
    return d < d_other or (d == d_other and ids[i] < ids[other])


@njit(cache=True)
def winner_index(W: np.ndarray, ids: np.ndarray, y: np.ndarray) -> int:
    """Row of ``W`` (n, dim) nearest to ``y`` (dim,); ties to the smaller id. One scan."""
    best = np.inf
    bi = -1
    for i in range(W.shape[0]):
        d = sqdist(W[i], y)
        if bi < 0 or _ranks_before(d, i, best, bi, ids):
            best = d
            bi = i
    return bi


@njit(cache=True, inline="always")
def _insert_ranked(
    bd: np.ndarray, bi: np.ndarray, j: int, di: float, i: int, ids: np.ndarray
) -> None:
    """Put row ``i`` (distance ``di``) into the sorted best-n buffer ``bd``/``bi`` at slot
    ``j`` or before it: the entries it ranks before (distance, then id) move one down."""
    while j > 0 and _ranks_before(di, i, bd[j - 1], bi[j - 1], ids):
        bd[j] = bd[j - 1]
        bi[j] = bi[j - 1]
        j -= 1
    bd[j] = di
    bi[j] = i


@njit(cache=True)
def top_n_of(d: np.ndarray, ids: np.ndarray, n: int) -> np.ndarray:
    """Rows of the ``min(n, len(d))`` smallest distances ``d`` (n_units,), nearest first;
    ties by id. A sorted buffer of the best ``n`` (insertion: O(n) per accepted unit)."""
    m = d.shape[0]
    n = min(n, m)
    bd = np.empty(n, np.float64)
    bi = np.empty(n, np.int64)
    cnt = 0
    for i in range(m):
        di = d[i]
        if cnt == n:
            if not _ranks_before(di, i, bd[n - 1], bi[n - 1], ids):
                continue
            j = n - 1
        else:
            j = cnt
            cnt += 1
        _insert_ranked(bd, bi, j, di, i, ids)
    return bi


@njit(cache=True)
def top_n_indices(W: np.ndarray, ids: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """Rows of the ``min(n, len(W))`` units nearest ``y``, nearest first; ties by id."""
    d = np.empty(W.shape[0], np.float64)
    for i in range(W.shape[0]):
        d[i] = sqdist(W[i], y)
    return top_n_of(d, ids, n)


PRUNE_MARGIN = 1e-9
"""Relative margin of ``winner_near``'s triangle-inequality test: far above the rounding
of a 180-term squared distance (about 180 x 2^-53 = 2e-14 relative)."""

SEGMENT = 15
"""Components per segment of ``segment_sums`` (180 beams: 12 segments)."""
_EPS = 2.0**-52
_INV_SQRT_SEGMENT = 1.0 / math.sqrt(SEGMENT)


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"})
def segment_sums(x: np.ndarray, out: np.ndarray) -> float:
    """The scaled segment sums of ``x`` (dim,) into ``out`` (ceil(dim / SEGMENT),):
    ``s_b = sum_{k in b} x_k / sqrt(|b|)`` over consecutive segments ``b`` of ``SEGMENT``
    components (the last may be shorter); returns a bound on ``max_k |x_k|``: the largest
    segment's ``sum_{k in b} |x_k|`` (``_segment_limit``'s ``magnitude``; a loose bound
    costs nothing there, its error terms being far inside ``PRUNE_MARGIN``, and summing it
    beside the sums is cheaper than a running maximum, whose chain of ``max`` was half the
    function's time).

    **The segment bound.** For a prototype ``w`` and a scan ``y``, Cauchy-Schwarz on each
    segment, ``(sum_{k in b} (w_k - y_k))^2 <= |b| sum_{k in b} (w_k - y_k)^2``, gives

        L(w, y) = sum_b (s_b(w) - s_b(y))^2  <=  ||w - y||^2,

    a lower bound from 12 numbers instead of 180. Laser scans are smooth along the beams, so
    it is close: on the T-Maze it rules out most of the units the triangle inequality leaves
    (PCA-like projections were tried and cost more than they saved; docs/benchmarks.md).
    It only ever *skips* units (``_segment_limit`` bounds its rounding), so it is computed
    with reassociated sums (vectorised); the distances that rank units stay ``sqdist``'s.
    """
    dim = x.shape[0]
    n_seg = out.shape[0]
    full = min(dim // SEGMENT, n_seg)
    top = 0.0
    for b in range(full):  # a constant trip count: unrolled and vectorised (2.2x faster)
        base = b * SEGMENT
        acc = 0.0
        mag = 0.0
        for k in range(SEGMENT):
            v = x[base + k]
            acc += v
            mag += abs(v)
        out[b] = acc * _INV_SQRT_SEGMENT
        top = max(top, mag)
    if n_seg > full:  # the shorter last segment
        lo = full * SEGMENT
        acc = 0.0
        mag = 0.0
        for k in range(lo, dim):
            acc += x[k]
            mag += abs(x[k])
        out[full] = acc / math.sqrt(dim - lo)
        top = max(top, mag)
    return top


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"}, inline="always")
def _segment_bound(sw: np.ndarray, sy: np.ndarray) -> float:
    """``L(w, y)`` of ``segment_sums``, from the two segment-sum vectors."""
    acc = 0.0
    for b in range(sy.shape[0]):
        d = sw[b] - sy[b]
        acc += d * d
    return acc


@njit(cache=True, inline="always")
def _segment_limit(best: float, magnitude: float, n_seg: int) -> float:
    """A value of the computed segment bound above which a unit is strictly farther than
    squared distance ``best``, rounding included.

    Each segment sum of at most ``SEGMENT`` terms of size at most ``magnitude`` (in any order)
    is off by at most ``SEGMENT^2 eps magnitude``, so each difference ``s_b(w) - s_b(y)`` by
    ``e = 2 SEGMENT^1.5 eps magnitude`` (doubled again here) and ``sqrt(L)`` by
    ``sqrt(n_seg) e``; the sum of squares' own rounding and ``sqdist``'s are far inside
    ``PRUNE_MARGIN``. So ``L > (sqrt(best) (1 + margin) + sqrt(n_seg) e + 1e-12)^2`` means
    ``||w - y||^2 > best`` with room to spare, and the computed ``sqdist`` too."""
    e = 4.0 * SEGMENT**1.5 * _EPS * magnitude
    r = math.sqrt(best) * (1.0 + PRUNE_MARGIN) + math.sqrt(n_seg) * e + 1e-12
    return r * r


@njit(cache=True)
def winner_near(
    W: np.ndarray,
    ids: np.ndarray,
    D: np.ndarray,
    seg: tuple[np.ndarray, float],
    y: np.ndarray,
    guess: int,
    sy: np.ndarray,
) -> int:
    """``winner_index(W, ids, y)``, exactly, skipping units that cannot win.

    ``D`` (n, n) holds the prototypes' distances ``||w_i - w_j||`` (``FeatureMap.
    unit_distances``); ``guess`` is a likely winner (the previous step's). With ``b`` the
    best unit so far at distance ``d_b = ||y - w_b||``, the triangle inequality gives
    ``||y - w_i|| >= ||w_i - w_b|| - d_b``, so a unit with ``||w_i - w_b|| > 2 d_b`` is
    strictly farther than ``b``: it is skipped. The test has a margin (``PRUNE_MARGIN``)
    that dwarfs rounding, so a skipped unit's computed ``sqdist`` is strictly above the
    best one's: it could neither win nor tie, and the result is ``winner_index``'s, ties
    included. Consecutive scans are close, so most units are skipped after one lookup.
    Of the others, those whose segment bound is above the best are skipped too (``seg`` =
    ``FeatureMap.unit_segments``: the prototypes' segment sums and largest component;
    ``sy`` a buffer for the scan's, ``segment_sums``), and most of the rest stop part-way
    (``gng.sqdist_below``).
    """
    S, w_top = seg
    top = max(segment_sums(y, sy), w_top)
    n_seg = sy.shape[0]
    bi = guess
    best = sqdist(W[bi], y)
    reach = 2.0 * math.sqrt(best) * (1.0 + PRUNE_MARGIN) + 1e-12
    limit = _segment_limit(best, top, n_seg)
    for i in range(W.shape[0]):
        if i == guess or D[bi, i] > reach:
            continue
        if _segment_bound(S[i], sy) > limit:
            continue
        d = sqdist_below(W[i], y, best)  # stops once above the best: cannot win or tie
        if _ranks_before(d, i, best, bi, ids):
            best = d
            bi = i
            reach = 2.0 * math.sqrt(best) * (1.0 + PRUNE_MARGIN) + 1e-12
            limit = _segment_limit(best, top, n_seg)
    return bi


DRIFT_CAP = 1e3
"""Largest total drift ``top_n_near``'s bounds run up before they are dropped (reset):
below it, each addition's rounding (at most ``DRIFT_CAP`` x 2^-53 = 1.1e-13) is inside
the 1e-12 that ``drift`` adds to every step, and so is that of ``base - total``."""


@njit(cache=True, fastmath={"reassoc", "contract", "nsz"})
def drift(y: np.ndarray, y_prev: np.ndarray) -> float:
    """An upper bound on ``||y - y_prev||`` for ``top_n_near``'s ``moved`` (the computed
    distance, raised by ``PRUNE_MARGIN`` and 1e-12); ``inf`` if ``y_prev`` is not finite
    (no previous scan: the bounds are dropped). Only a bound, so the sum is reassociated
    (vectorised; 27 against 35 ns at 180 components for ``sqdist``'s four lanes): its
    rounding, at most ``dim`` x 2^-53 relative, is far inside ``PRUNE_MARGIN``."""
    d = 0.0
    for b in range(y.shape[0]):
        e = y[b] - y_prev[b]
        d += e * e
    if not math.isfinite(d):
        return math.inf
    return math.sqrt(d) * (1.0 + PRUNE_MARGIN) + 1e-12


@njit(cache=True, inline="always")
def _lower(d2: float) -> float:
    """A lower bound on a distance whose computed square (or a partial sum of it,
    ``sqdist_below``'s) is ``d2``, rounding included (``PRUNE_MARGIN`` and 1e-12 below
    ``sqrt(d2)``); a segment bound's is ``_lower_segment``."""
    return math.sqrt(d2) * (1.0 - PRUNE_MARGIN) - 1e-12


@njit(cache=True, inline="always")
def _lower_segment(bound: float, magnitude: float, n_seg: int) -> float:
    """A lower bound on a unit's distance from its computed segment bound ``L``: ``sqrt(L)``
    less its rounding (``_segment_limit``'s ``sqrt(n_seg) e``), then as ``_lower``."""
    e = 4.0 * SEGMENT**1.5 * _EPS * magnitude
    return (math.sqrt(bound) - math.sqrt(n_seg) * e) * (1.0 - PRUNE_MARGIN) - 1e-12


@njit(cache=True)
def top_n_near(
    W: np.ndarray,
    ids: np.ndarray,
    D: np.ndarray,
    order: np.ndarray,
    seg: tuple[np.ndarray, float],
    y: np.ndarray,
    n: int,
    n_seed: int,
    out: np.ndarray,
    sy: np.ndarray,
    dist: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    moved: float,
) -> None:
    """``top_n_indices(W, ids, y, n)``, exactly, into ``out`` (min(n, len(W)),), skipping
    units that cannot be among the n nearest.

    ``out[:n_seed]`` (``1 <= n_seed <= len(out)``) holds, on entry, distinct rows that are
    likely in the answer: the last scan's Top-n (or only its winner), nearest first. Their
    distances are computed first, so the n-th best distance ``d_n`` is tight from the
    start; ``out[0]`` is the *guess* ``g``. ``D`` (n, n) holds the prototypes' distances
    (``FeatureMap.unit_distances``), ``order`` each row of ``D`` in increasing order
    (``FeatureMap.unit_order``). The other units are visited nearest to ``w_g`` first.
    Once ``n`` are known, the triangle inequality ``||y - w_i|| >= ||w_i - w_g|| -
    ||y - w_g||`` rules out every unit with ``||w_i - w_g|| > ||y - w_g|| + d_n``: it is
    strictly farther than the n-th best (which only gets nearer), and so is every unit
    after it in ``order[g]``, so the scan stops there. The test has ``winner_near``'s
    margin (``PRUNE_MARGIN``), far above rounding, so no unit that could be in Top-n or tie
    with its last one is skipped. Of the units visited, most stop part-way
    (``gng.sqdist_below`` against ``d_n^2``). Ties go to the smaller id, as in
    ``top_n_of``: (distance, id) is a total order, so neither the seeds nor the order of
    the visits matters; a unit already in the buffer is not visited again, and a seed that
    was pushed out cannot come back (the n-th best only gets nearer). Before its distance,
    a unit whose segment bound is above ``d_n`` is skipped (``winner_near``; ``seg``,
    ``sy`` as there). ``dist`` (at least n,) receives the Top-n's squared distances, each
    ``sqdist``'s to the bit (a unit is kept only when its distance was not cut short).

    **Drift bounds** (Elkan's and Hamerly's k-means bounds, carried from scan to scan).
    ``bounds = (base, total)`` holds, for every unit, a lower bound ``l_i`` on its distance
    to the scan of an earlier call, as ``base_i = l_i + T_s``, where ``total[0] = T`` sums
    the scans' moves since the bounds were last dropped; ``moved`` (``drift``) bounds
    ``||y - y'||`` from above, ``y'`` the scan of the last call with these bounds, or is
    ``inf`` (unknown: every bound is dropped). Since ``||w_i - y|| >= l_i - sum of the moves
    since``, a unit with ``base_i - T`` above ``sqrt(d_n)`` (with ``PRUNE_MARGIN``) is
    strictly farther than the n-th best: skipped before its segment bound, one comparison.
    Consecutive scans are close (a median move of 0.3 against ``d_n`` of about 18 on the
    T-Maze), so most units stop there. Every distance, partial sum or segment bound this
    call computes becomes its unit's new bound (``_lower``); the bounds are dropped when
    ``T`` passes ``DRIFT_CAP``. Rounding: ``drift`` and ``_lower`` each give 1e-12 and
    ``PRUNE_MARGIN`` away, far above the additions' own (``DRIFT_CAP``). The segment sums of
    ``y`` are computed only once a unit passes the drift test.
    """
    S, w_top = seg
    base, total = bounds
    if not moved < DRIFT_CAP or total[0] + moved > DRIFT_CAP:
        base[:] = -math.inf
        total[0] = 0.0
    else:
        total[0] += moved
    t_now = total[0]
    n_seg = sy.shape[0]
    top = -1.0  # the segment sums of y: not yet computed
    m = W.shape[0]
    n = min(n, m)
    bd = dist
    bi = out
    guess = bi[0]
    bd[0] = sqdist(W[guess], y)
    base[guess] = _lower(bd[0]) + t_now
    r_g = math.sqrt(bd[0])
    for k in range(1, n_seed):  # the other seeds, sorted in place (each distance in full)
        i = bi[k]
        di = sqdist(W[i], y)
        base[i] = _lower(di) + t_now
        _insert_ranked(bd, bi, k, di, i, ids)
    cnt = n_seed
    row = order[guess]
    reach = far = limit = 0.0  # the tests' thresholds, from d_n: set once n are known
    if cnt == n:
        r_n = math.sqrt(bd[n - 1])
        reach = (r_g + r_n) * (1.0 + PRUNE_MARGIN) + 1e-12
        far = r_n * (1.0 + PRUNE_MARGIN) + 1e-12 + t_now
    for k in range(m):
        i = row[k]
        if cnt == n:
            if D[guess, i] > reach:
                break  # order[g] is increasing: every later unit is ruled out too
            if base[i] > far:
                continue  # the drift bound: strictly farther than the n-th best
        kept = False
        for q in range(cnt):
            kept = kept or bi[q] == i
        if kept:
            continue
        if cnt == n:
            if top < 0.0:
                top = max(segment_sums(y, sy), w_top)
                limit = _segment_limit(bd[n - 1], top, n_seg)
            lb = _segment_bound(S[i], sy)
            if lb > limit:
                base[i] = max(base[i], _lower_segment(lb, top, n_seg) + t_now)
                continue
            di = sqdist_below(W[i], y, bd[n - 1])
            base[i] = _lower(di) + t_now
            if not _ranks_before(di, i, bd[n - 1], bi[n - 1], ids):
                continue
            j = n - 1
        else:
            di = sqdist(W[i], y)
            base[i] = _lower(di) + t_now
            j = cnt
            cnt += 1
        _insert_ranked(bd, bi, j, di, i, ids)
        if cnt == n:  # d_n is new (or known for the first time)
            r_n = math.sqrt(bd[n - 1])
            reach = (r_g + r_n) * (1.0 + PRUNE_MARGIN) + 1e-12
            far = r_n * (1.0 + PRUNE_MARGIN) + 1e-12 + t_now
            if top >= 0.0:
                limit = _segment_limit(bd[n - 1], top, n_seg)


@njit(cache=True)
def _sqdists(W: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(N, n) squared distances between rows of Y (N, dim) and W (n, dim)."""
    out = np.empty((Y.shape[0], W.shape[0]), np.float64)
    for t in range(Y.shape[0]):
        for i in range(W.shape[0]):
            out[t, i] = sqdist(W[i], Y[t])
    return out


@njit(cache=True)
def _winners(W: np.ndarray, ids: np.ndarray, Y: np.ndarray) -> np.ndarray:
    out = np.empty(Y.shape[0], np.int64)
    for t in range(Y.shape[0]):
        out[t] = ids[winner_index(W, ids, Y[t])]
    return out


# --------------------------------------------------------------------------------------------
# Snapshot and functions
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FeatureMap:
    """A frozen snapshot of a GNG's features.

    Attributes:
        weights: (n_units, dim) float64 prototypes, read-only, in ``ids`` order.
        ids: (n_units,) int64 stable GNG ids.
        sigma: eq. 3.2 mean edge length (unit of y); NaN for a network without edges
            (then ``activations`` refuses, winner and Top-n still work).
    """

    weights: np.ndarray
    ids: np.ndarray
    sigma: float

    def __post_init__(self) -> None:
        w = np.array(self.weights, dtype=np.float64, order="C")
        ids = np.array(self.ids, dtype=np.int64)
        if w.ndim != 2 or w.shape[0] < 1:
            raise ValueError(f"weights must be (n_units >= 1, dim), got shape {w.shape}")
        if ids.shape != (w.shape[0],) or np.unique(ids).size != ids.size:
            raise ValueError(f"ids must be {w.shape[0]} distinct integers, got shape {ids.shape}")
        w.setflags(write=False)
        ids.setflags(write=False)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "sigma", float(self.sigma))

    @classmethod
    def from_gng(cls, gng: HomeostaticGNG) -> FeatureMap:
        """Snapshot of ``gng`` now: O(n_units * dim + n_units^2)."""
        return cls(gng.weights_of_alive, gng.unit_ids, gng.mean_edge_length)

    @cached_property
    def unit_distances(self) -> np.ndarray:
        """(n_units, n_units) ``||w_i - w_j||`` between prototypes (``winner_near``'s ``D``)."""
        d = np.sqrt(_sqdists(self.weights, self.weights))
        d.setflags(write=False)
        return d

    @cached_property
    def unit_order(self) -> np.ndarray:
        """(n_units, n_units) int64: row ``g`` lists the units by increasing ``||w_i - w_g||``
        (ties by row; ``top_n_near``'s ``order``)."""
        order = np.argsort(self.unit_distances, axis=1, kind="stable").astype(np.int64)
        order.setflags(write=False)
        return order

    @cached_property
    def unit_segments(self) -> tuple[np.ndarray, float]:
        """(the prototypes' segment sums (n_units, n_segments), their largest ``|w_k|``):
        ``winner_near``'s and ``top_n_near``'s ``seg`` (``segment_sums``)."""
        S = np.empty((self.n_units, self.n_segments))
        top = 0.0
        for i in range(self.n_units):
            top = max(top, segment_sums(self.weights[i], S[i]))
        S.setflags(write=False)
        return S, float(top)

    @property
    def n_segments(self) -> int:
        """Length of a ``segment_sums`` vector (``winner_near``'s buffer ``sy``)."""
        return -(-self.dim // SEGMENT)

    @property
    def n_units(self) -> int:
        return int(self.ids.shape[0])

    @property
    def dim(self) -> int:
        return int(self.weights.shape[1])

    def index_of(self, unit_id: int) -> int:
        """Row of unit ``unit_id`` in ``weights`` (KeyError if absent)."""
        hit = np.flatnonzero(self.ids == unit_id)
        if hit.size == 0:
            raise KeyError(f"no unit with id {unit_id}")
        return int(hit[0])

    def _input(self, y: np.ndarray, batch: bool) -> np.ndarray:
        y = np.ascontiguousarray(y, dtype=np.float64)
        ok = y.ndim == 2 if batch else y.ndim == 1
        if not ok or y.shape[-1] != self.dim:
            want = f"(N, {self.dim})" if batch else f"({self.dim},)"
            raise ValueError(f"input must have shape {want}, got {y.shape}")
        if not np.isfinite(y).all():
            raise ValueError("input must be finite")
        return y

    def activations(self, y: np.ndarray) -> np.ndarray:
        """Eq. 3.1: (n_units,) ``f_i(y)`` for y (dim,), or (N, n_units) for Y (N, dim)."""
        if not (np.isfinite(self.sigma) and self.sigma > 0):
            raise ValueError(
                f"sigma (mean edge length) is {self.sigma}: activations need a GNG with edges "
                "of positive length"
            )
        y = np.ascontiguousarray(y, dtype=np.float64)
        d2 = _sqdists(self.weights, self._input(y, batch=y.ndim == 2).reshape(-1, self.dim))
        f = np.exp(-d2 / (self.sigma * self.sigma))
        return f if y.ndim == 2 else f[0]

    def winner(self, y: np.ndarray) -> int:
        """Stable id of ``argmax_i f_i(y)``."""
        return int(self.ids[winner_index(self.weights, self.ids, self._input(y, False))])

    def top_n(self, y: np.ndarray, n: int) -> tuple[int, ...]:
        """``Top^n(y)``: ids of the ``n`` largest activations, decreasing (Sec. 3.2)."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        rows = top_n_indices(self.weights, self.ids, self._input(y, False), int(n))
        return tuple(int(self.ids[r]) for r in rows)

    def perceptual_neighbourhood(self, Y: np.ndarray) -> np.ndarray:
        """(N,) int64 winner id of every row of ``Y`` (N, dim).

        ``Y[fm.perceptual_neighbourhood(Y) == i]`` are the inputs in unit ``i``'s
        perceptual neighbourhood (Sec. 3.2).
        """
        return _winners(self.weights, self.ids, self._input(Y, True))


def check_fits_laser(dim: int, n_beams: int) -> None:
    """A clear error where a feature map's prototypes (``dim`` components) cannot be
    compared with the laser's scans (``n_beams`` ranges): a network saved for another robot."""
    if dim != n_beams:
        raise ValueError(
            f"the GNG's prototypes have {dim} components but the laser gives {n_beams} "
            "ranges: a network trained on another robot's scans"
        )


def feature_map(gng: HomeostaticGNG | FeatureMap) -> FeatureMap:
    """``FeatureMap.from_gng(gng)``, or ``gng`` itself if already a snapshot."""
    return gng if isinstance(gng, FeatureMap) else FeatureMap.from_gng(gng)


def activations(gng: HomeostaticGNG | FeatureMap, y: np.ndarray) -> np.ndarray:
    """Eq. 3.1 activations: (n_units,) for y (dim,), (N, n_units) for Y (N, dim)."""
    return feature_map(gng).activations(y)


def winner(gng: HomeostaticGNG | FeatureMap, y: np.ndarray) -> int:
    """Stable id of the unit with the largest activation for ``y``."""
    return feature_map(gng).winner(y)


def top_n(gng: HomeostaticGNG | FeatureMap, y: np.ndarray, n: int) -> tuple[int, ...]:
    """``Top^n(y)`` as a tuple of stable ids, largest activation first (Sec. 3.2)."""
    return feature_map(gng).top_n(y, n)


def perceptual_neighbourhood(gng: HomeostaticGNG | FeatureMap, Y: np.ndarray) -> np.ndarray:
    """(N,) int64 winner ids of the rows of ``Y``; select ``Y[ids == i]`` for unit ``i``."""
    return feature_map(gng).perceptual_neighbourhood(Y)
