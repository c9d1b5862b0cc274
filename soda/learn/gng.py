"""Homeostatic Growing Neural Gas (Sec. 2.1.3; Fritzke 1995, 1997; Provost et al. 2006).

The robot's perceptual features are the units of a Growing Neural Gas trained on its raw
scans ``y`` (180-D in the thesis). Every unit ``i`` has a weight vector ``w_i`` (a
*prototype*, same unit as ``y``: metres for laser scans) and an accumulated error ``E_i``;
units are joined by edges carrying an age (in winning steps of an endpoint).

Step order: Fritzke's 1997 handbook order, as in PLASTK's ``gng.py`` (the toolkit the thesis
was built with; spec section 2 allows it or the 1995 order). For one input ``y``:

(iii)  ``s1, s2`` = the nearest and second-nearest alive units (squared Euclidean distance).
(iv)   Connect ``s1`` and ``s2``: create the edge if absent; in any case ``age(s1, s2) = 0``.
(v)    ``E_s1 += e(y)`` with, **before** the move,
       ``e(y) = ||y - w_s1|| / ||y||`` if ``normalize_error`` (PLASTK; spec decision), else
       ``e(y) = ||y - w_s1||^2`` (Fritzke).
(vi)   ``w_s1 += eps_b (y - w_s1)``;  ``w_n += eps_n (y - w_n)`` for every neighbour ``n``
       of ``s1`` (``s2`` included: it was connected in (iv)).
(vii)  ``age(s1, n) += 1`` for every edge of ``s1`` (so the fresh ``s1-s2`` edge ends at 1;
       in the 1995 order it would end at 0: the hand-computed test pins this).
(viii) Remove every edge with ``age > a_max``; then remove the units left without edges.
(ix)   If ``t % lambda == 0`` (``t`` = steps so far, this one included) **and**
       ``mean_i(beta * E_i) > error_threshold`` (the homeostatic rule, Sec. 2.1.3), insert:
       ``q = argmax_i E_i``, ``f = argmax_{n in N(q)} E_n``, a new unit ``r`` with
       ``w_r = (w_q + w_f) / 2``, edges ``q-r`` and ``r-f`` (age 0), the ``q-f`` edge removed,
       ``E_q -= alpha E_q``, ``E_f -= alpha E_f``, ``E_r = (E_q + E_f) / 2`` (new values).
(x)    ``E_i -= beta E_i`` for every unit (``r`` included).

Why the threshold reads as "0.5 %" (spec decision): in steady state ``beta * E_i`` is unit
``i``'s error per input, so (ix) compares (mean relative quantisation error) / (number of
units) with ``error_threshold``; with ``lambda = 2000`` and ``beta = 0.0005``, every error
decays by about ``1/e`` between two growth checks.

Decisions beyond the spec (documented here, tested in ``tests/test_gng.py``):

- Initialisation: two units, either given (``init_weights``, e.g. the first two scans) or
  drawn i.i.d. uniform in ``init_range`` from ``numpy.random.default_rng(seed)``
  ("two units, randomly placed in the input space", Sec. 2.1.3). The seed is used for
  nothing else: training is deterministic given the initial weights and the inputs.
- Ties: the nearest-unit search and ``argmax`` pick the lowest *slot* (array row).
  ``features.top_n`` breaks ties by stable id instead; exact ties have probability zero.
- Stable ids (spec decision): a unit keeps its id for life; ids come from a counter and are
  never reused, so Top-n tuples keyed by ids stay valid when other units are deleted.
  Slots (rows of the preallocated arrays) *are* reused: an insertion takes the lowest free
  slot. ``unit_ids`` and every per-unit accessor list alive units in slot order.
- Capacity: ``max_units`` rows are preallocated. If a growth check fires while the network
  is full, that step completes without the insertion and ``GNGCapacityError`` is raised.
- ``a_max >= 1`` is required: then the ``s1-s2`` edge (age 1 after (vii)) survives (viii),
  so ``s1`` and ``s2`` are never deleted and the network never drops below two units.
  As only the edges of ``s1`` age, only they can pass ``a_max``, and only units that lose
  one can become isolated: (viii) scans those alone, which equals PLASTK's global scan.

Cost per step: O(n_units * dim) for the nearest-two scan plus O(slots) for the edge row of
``s1``; nothing grows with the number of steps (preallocated arrays, an integer counter).
``train(Y)`` runs the whole batch in one numba kernel; ``update(y)`` is ``train(y[None])``,
so the two agree bit for bit by construction.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

import soda
from soda.learn.lanes import add_lanes
from soda.learn.saved import read_pair, write_pair
from soda.sim.borrowed import borrowed

FORMAT_NAME = "soda-gng"
FORMAT_VERSION = 1

# Layout of the int64 counters array shared with the kernel (plumbing).
_STEPS, _NEXT_ID, _HWM, _N_ALIVE, _ADDED, _LAST_GROWTH, _DELETED = range(7)
_N_COUNTERS = 7

# Kernel status codes (plumbing).
_OK = 0
_FULL = 1


class GNGFormatError(ValueError):
    """A saved GNG (or a state handed to ``from_state``) that cannot be used; says why."""


class GNGCapacityError(RuntimeError):
    """The network needed to grow past ``max_units``."""


@dataclass(frozen=True)
class GNGParams:
    """Homeostatic-GNG parameters; defaults are the thesis's (Sec. 4.2, T-Maze and ACES)."""

    lambda_: int = 2000
    """Growth-check period lambda (inputs). Sec. 4.2: 2000, "just over three minutes"."""
    alpha: float = 0.5
    """Fraction of E_q and E_f removed at an insertion (dimensionless). Sec. 4.2: 0.5."""
    beta: float = 0.0005
    """Per-input error decay beta (1/input). Sec. 4.2: 0.0005 = 1/lambda."""
    eps_b: float = 0.05
    """Winner learning rate eps_b (dimensionless). Sec. 4.2: 0.05."""
    eps_n: float = 0.0006
    """Neighbour learning rate eps_n (dimensionless). Sec. 4.2: 0.0006."""
    a_max: int = 100
    """Maximum edge age a_max (winning steps of an endpoint). Sec. 4.2: 100. Must be >= 1."""
    error_threshold: float = 0.005
    """Homeostatic threshold e_tau on mean_i(beta E_i) (unit of e(y): dimensionless when
    normalize_error). Sec. 4.2: "0.5 %"; spec section 2 decision."""
    normalize_error: bool = True
    """Accumulate the relative distance ||y - w_s1|| / ||y|| (PLASTK; spec section 2) instead
    of Fritzke's squared distance ||y - w_s1||^2 (unit of y squared)."""
    max_units: int = 1000
    """Capacity of the preallocated arrays (units). Not a thesis parameter."""
    init_units: int = 2
    """Units at start. Sec. 2.1.3 and Fritzke 1995: "begin with two units"; only 2 is supported
    (any further initial unit would have no edge and be deleted at the first step)."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"GNGParams.{name} = {getattr(self, name)!r}: {why}")

        for name in ("lambda_", "a_max", "max_units", "init_units"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise bad(name, "must be an integer")
        for name in ("alpha", "beta", "eps_b", "eps_n", "error_threshold"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise bad(name, "must be a number")
            if not np.isfinite(v):
                raise bad(name, "must be finite")
        if not isinstance(self.normalize_error, bool | np.bool_):
            raise bad("normalize_error", "must be a bool")
        if self.lambda_ < 1:
            raise bad("lambda_", "must be >= 1")
        if self.a_max < 1:
            raise bad("a_max", "must be >= 1 (else the s1-s2 edge dies in the step that made it)")
        for name in ("alpha", "eps_b", "eps_n"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must lie in [0, 1]")
        if not 0.0 <= self.beta < 1.0:
            raise bad("beta", "must lie in [0, 1)")
        if self.error_threshold < 0:
            raise bad("error_threshold", "must be >= 0")
        if self.init_units != 2:
            raise bad("init_units", "only 2 initial units are supported (Sec. 2.1.3)")
        if self.max_units < self.init_units:
            raise bad("max_units", "must be >= init_units")


# --------------------------------------------------------------------------------------------
# numba kernels: the algorithm itself (plain loops over the preallocated arrays)
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def sqdist(w: np.ndarray, y: np.ndarray) -> float:
    """``||w - y||^2`` with four independent accumulators (lets the CPU overlap the adds):
    component ``k`` goes to accumulator ``k % 4``, the last ``dim % 4`` to the first, and
    the result is ``(a0 + a1) + (a2 + a3)``; the four run as one SIMD vector
    (``lanes.add_lanes``, the same arithmetic bit for bit).

    The one distance used everywhere (GNG search, winner, Top-n, activations), so a GNG's
    ``s1`` and ``features.winner`` agree to the last bit. Callable from other numba kernels.
    """
    dim = y.shape[0]
    top = dim - dim % 4
    a0, a1, a2, a3 = add_lanes(w, y, 0, top, (0.0, 0.0, 0.0, 0.0))
    for k in range(top, dim):
        d0 = w[k] - y[k]
        a0 += d0 * d0
    return (a0 + a1) + (a2 + a3)


@njit(cache=True, inline="always")
def sqdist_below(w: np.ndarray, y: np.ndarray, bound: float) -> float:
    """``sqdist(w, y)``, bit for bit, unless a partial sum exceeds ``bound`` first: then
    that partial sum (checked every 16 components), already above ``bound``. (``sqdist``'s
    arithmetic, kept separate so the GNG's hot loop has no test; ``tests/test_features.py``
    pins the two together.)

    Each accumulator only grows and rounding is monotone, so a partial ``(a0 + a1) +
    (a2 + a3)`` never exceeds the full one: stopping early can only report "above bound"
    for a distance that is above it (``features.winner_near`` drops such units).
    """
    dim = y.shape[0]
    top = dim - dim % 4
    acc = (0.0, 0.0, 0.0, 0.0)
    k = 0
    while k + 16 <= top:
        acc = add_lanes(w, y, k, k + 16, acc)
        k += 16
        partial = (acc[0] + acc[1]) + (acc[2] + acc[3])
        if partial > bound:
            return partial
    a0, a1, a2, a3 = add_lanes(w, y, k, top, acc)
    for k in range(top, dim):
        d0 = w[k] - y[k]
        a0 += d0 * d0
    return (a0 + a1) + (a2 + a3)


@njit(cache=True)
def _first_bad_row(Y: np.ndarray, need_nonzero: bool) -> int:
    """Index of the first row with a non-finite entry (or zero norm if asked), else -1."""
    n, dim = Y.shape
    for t in range(n):
        s = 0.0
        for k in range(dim):
            v = Y[t, k]
            if not np.isfinite(v):
                return t
            s += v * v
        if need_nonzero and not s > 0.0:
            return t
    return -1


@njit(cache=True)
def _has_edge(ages: np.ndarray, i: int, hwm: int) -> bool:
    for j in range(hwm):
        if ages[i, j] >= 0:
            return True
    return False


@njit(cache=True)
def _train_kernel(
    Y: np.ndarray,  # (N, dim) float64
    W: np.ndarray,  # (cap, dim) float64 weights
    E: np.ndarray,  # (cap,) float64 accumulated errors
    alive: np.ndarray,  # (cap,) bool
    ages: np.ndarray,  # (cap, cap) int32 edge ages, -1 = no edge
    ids: np.ndarray,  # (cap,) int64 stable ids, -1 on free slots
    counters: np.ndarray,  # (_N_COUNTERS,) int64
    lam: int,
    alpha: float,
    beta: float,
    eps_b: float,
    eps_n: float,
    a_max: int,
    threshold: float,
    normalize: bool,
) -> tuple[int, int]:
    """Apply steps (iii)-(x) for every row of ``Y``; returns (status, rows consumed)."""
    # Uncounted views: each W[i] of the loops below would otherwise count a reference.
    Y, W, E, alive, ages, ids, counters = borrowed((Y, W, E, alive, ages, ids, counters))
    n_rows, dim = Y.shape
    cap = W.shape[0]
    hwm = counters[_HWM]  # slots [hwm, cap) are free; slot hwm - 1 is alive
    for t in range(n_rows):
        y = Y[t]
        # (iii) nearest and second-nearest alive units
        d1 = np.inf
        d2 = np.inf
        s1 = -1
        s2 = -1
        for i in range(hwm):
            if alive[i]:
                d = sqdist(W[i], y)
                if d < d1:
                    d2 = d1
                    s2 = s1
                    d1 = d
                    s1 = i
                elif d < d2:
                    d2 = d
                    s2 = i
        counters[_STEPS] += 1
        step = counters[_STEPS]

        # (iv) connect s1-s2, age 0
        ages[s1, s2] = 0
        ages[s2, s1] = 0

        # (v) accumulate the error of s1, measured before the move
        if normalize:
            ny = 0.0
            for k in range(dim):
                ny += y[k] * y[k]
            E[s1] += np.sqrt(d1) / np.sqrt(ny)
        else:
            E[s1] += d1

        # (vi) move s1 and its neighbours; (vii) age the edges of s1 (independent, one loop)
        ws = W[s1]
        for k in range(dim):
            ws[k] += eps_b * (y[k] - ws[k])
        for n in range(hwm):
            if ages[s1, n] >= 0:
                wn = W[n]
                for k in range(dim):
                    wn[k] += eps_n * (y[k] - wn[k])
                ages[s1, n] += 1
                ages[n, s1] += 1

        # (viii) prune edges older than a_max (only s1's can be), then units left isolated
        for n in range(hwm):
            if ages[s1, n] > a_max:
                ages[s1, n] = -1
                ages[n, s1] = -1
                if not _has_edge(ages, n, hwm):
                    alive[n] = False
                    E[n] = 0.0
                    ids[n] = -1
                    for k in range(dim):
                        W[n, k] = 0.0
                    counters[_N_ALIVE] -= 1
                    counters[_DELETED] += 1
        while not alive[hwm - 1]:
            hwm -= 1

        # (ix) homeostatic growth, checked every lambda inputs
        status = _OK
        if step % lam == 0:
            n_alive = counters[_N_ALIVE]
            total = 0.0
            for i in range(hwm):
                if alive[i]:
                    total += beta * E[i]
            if total / n_alive > threshold:
                if n_alive >= cap:
                    status = _FULL
                else:
                    q = -1
                    eq = -np.inf
                    for i in range(hwm):
                        if alive[i] and E[i] > eq:
                            q = i
                            eq = E[i]
                    f = -1
                    ef = -np.inf
                    for n in range(hwm):
                        if ages[q, n] >= 0 and E[n] > ef:
                            f = n
                            ef = E[n]
                    r = hwm
                    for i in range(hwm):
                        if not alive[i]:
                            r = i
                            break
                    if r == hwm:
                        hwm += 1
                    for k in range(dim):
                        W[r, k] = 0.5 * (W[q, k] + W[f, k])
                    ages[q, f] = -1
                    ages[f, q] = -1
                    ages[q, r] = 0
                    ages[r, q] = 0
                    ages[r, f] = 0
                    ages[f, r] = 0
                    E[q] -= alpha * E[q]
                    E[f] -= alpha * E[f]
                    E[r] = 0.5 * (E[q] + E[f])
                    alive[r] = True
                    ids[r] = counters[_NEXT_ID]
                    counters[_NEXT_ID] += 1
                    counters[_N_ALIVE] += 1
                    counters[_ADDED] += 1
                    counters[_LAST_GROWTH] = step

        # (x) decay every error
        for i in range(hwm):
            if alive[i]:
                E[i] -= beta * E[i]

        counters[_HWM] = hwm
        if status != _OK:
            return status, t + 1
    counters[_HWM] = hwm
    return _OK, n_rows


@njit(cache=True)
def _nearest_kernel(Y: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each row of Y (N, dim): (index of nearest row of W, its squared distance)."""
    Y, W = borrowed((Y, W))  # uncounted views, as in ``_train_kernel``
    n = Y.shape[0]
    idx = np.empty(n, np.int64)
    d2 = np.empty(n, np.float64)
    for t in range(n):
        best = np.inf
        bi = -1
        for i in range(W.shape[0]):
            d = sqdist(W[i], Y[t])
            if d < best:
                best = d
                bi = i
        idx[t] = bi
        d2[t] = best
    return idx, d2


@njit(cache=True)
def _winner_kernel(
    y: np.ndarray, W: np.ndarray, alive: np.ndarray, ids: np.ndarray, hwm: int
) -> int:
    """Stable id of the alive slot nearest ``y``, ties to the smaller id; -1 if none."""
    best = np.inf
    bi = -1
    for i in range(hwm):
        if not alive[i]:
            continue
        d = sqdist(W[i], y)
        if bi < 0 or d < best or (d == best and ids[i] < ids[bi]):
            best = d
            bi = i
    return -1 if bi < 0 else ids[bi]


# --------------------------------------------------------------------------------------------
# The stateful shell
# --------------------------------------------------------------------------------------------


class HomeostaticGNG:
    """A Homeostatic-GNG over ``dim``-D inputs (see the module docstring for the rules).

    Args:
        dim: input dimension (180 for the thesis's laser scans).
        params: ``GNGParams`` (thesis defaults).
        seed: seeds the random placement of the two initial units (and nothing else).
        init_weights: (2, dim) initial weights, e.g. the first two inputs; overrides the
            random placement.
        init_range: (low, high) of the uniform random placement, in the unit of ``y``
            (PLASTK's ``rmin, rmax``; use ``(0, 8)`` for 8 m laser scans).
    """

    def __init__(
        self,
        dim: int,
        params: GNGParams | None = None,
        seed: int = 0,
        init_weights: np.ndarray | None = None,
        init_range: tuple[float, float] = (0.0, 1.0),
    ) -> None:
        if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        self.dim = int(dim)
        self.params = params if params is not None else GNGParams()
        self.seed = int(seed)
        p = self.params
        if init_weights is None:
            lo, hi = float(init_range[0]), float(init_range[1])
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"init_range must be finite (low, high), got {init_range!r}")
            w0 = np.random.default_rng(self.seed).uniform(lo, hi, (p.init_units, self.dim))
            self.init = f"uniform {lo!r}..{hi!r}, seed {self.seed}"
        else:
            w0 = np.array(init_weights, dtype=np.float64)
            if w0.shape != (p.init_units, self.dim):
                raise ValueError(
                    f"init_weights must have shape ({p.init_units}, {self.dim}), got {w0.shape}"
                )
            if not np.isfinite(w0).all():
                raise ValueError("init_weights must be finite")
            self.init = "given"
        self._allocate()
        n0 = p.init_units
        self._W[:n0] = w0
        self._alive[:n0] = True
        self._ids[:n0] = np.arange(n0)
        self._counters[_NEXT_ID] = n0
        self._counters[_HWM] = n0
        self._counters[_N_ALIVE] = n0

    def _allocate(self) -> None:
        cap = self.params.max_units
        self._W = np.zeros((cap, self.dim), np.float64)
        self._E = np.zeros(cap, np.float64)
        self._alive = np.zeros(cap, np.bool_)
        self._ages = np.full((cap, cap), -1, np.int32)
        self._ids = np.full(cap, -1, np.int64)
        self._counters = np.zeros(_N_COUNTERS, np.int64)

    # -- training ------------------------------------------------------------------------
    def update(self, y: np.ndarray) -> None:
        """One step (iii)-(x) on a single input ``y`` of shape (dim,)."""
        y = np.asarray(y, dtype=np.float64)
        if y.shape != (self.dim,):
            raise ValueError(f"input must have shape ({self.dim},), got {y.shape}")
        self.train(y[None, :])

    def train(self, Y: np.ndarray) -> None:
        """``update(y)`` for every row of ``Y`` (N, dim), in order, in one compiled loop.

        Inputs are checked first (finite; nonzero norm when ``normalize_error``), so a bad
        row leaves the network untouched. ``GNGCapacityError`` leaves it consistent with the
        rows up to the failing one applied (that one without its insertion).
        """
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != self.dim:
            raise ValueError(f"inputs must have shape (N, {self.dim}), got {Y.shape}")
        if Y.shape[0] == 0:
            return
        p = self.params
        bad = _first_bad_row(Y, bool(p.normalize_error))
        if bad >= 0:
            finite = np.isfinite(Y[bad]).all()
            why = "has a zero norm (relative error undefined)" if finite else "is not finite"
            raise ValueError(f"input row {bad} {why}; nothing was trained")
        status, done = _train_kernel(
            Y,
            self._W,
            self._E,
            self._alive,
            self._ages,
            self._ids,
            self._counters,
            int(p.lambda_),
            float(p.alpha),
            float(p.beta),
            float(p.eps_b),
            float(p.eps_n),
            int(p.a_max),
            float(p.error_threshold),
            bool(p.normalize_error),
        )
        if status == _FULL:
            raise GNGCapacityError(
                f"the GNG is full ({p.max_units} units) and had to grow at step {self.steps} "
                f"(input row {done - 1}); that step was applied without the insertion and "
                f"{Y.shape[0] - done} later rows were not. Use a larger GNGParams.max_units."
            )

    # -- accessors -----------------------------------------------------------------------
    def _slots(self) -> np.ndarray:
        hwm = int(self._counters[_HWM])
        return np.flatnonzero(self._alive[:hwm])

    @property
    def n_units(self) -> int:
        """Number of alive units."""
        return int(self._counters[_N_ALIVE])

    @property
    def unit_ids(self) -> np.ndarray:
        """(n_units,) int64 stable ids of the alive units, in slot order."""
        return self._ids[self._slots()].copy()

    @property
    def weights_of_alive(self) -> np.ndarray:
        """(n_units, dim) weights (prototypes) of the alive units, in ``unit_ids`` order."""
        return self._W[self._slots()].copy()

    @property
    def errors(self) -> np.ndarray:
        """(n_units,) accumulated errors E_i, in ``unit_ids`` order."""
        return self._E[self._slots()].copy()

    @property
    def age_matrix(self) -> np.ndarray:
        """(n_units, n_units) int32 edge ages among alive units (``unit_ids`` order); -1: none."""
        s = self._slots()
        return self._ages[np.ix_(s, s)].copy()

    def _edge_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        s = self._slots()
        a = self._ages[np.ix_(s, s)]
        i, j = np.nonzero(np.triu(a >= 0, 1))
        uid = self._ids[s]
        lo = np.minimum(uid[i], uid[j])
        hi = np.maximum(uid[i], uid[j])
        order = np.lexsort((hi, lo))
        pairs = np.stack([lo[order], hi[order]], axis=1).astype(np.int64).reshape(-1, 2)
        return pairs, a[i, j][order].astype(np.int32)

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) int64 stable-id pairs ``(a, b)``, ``a < b``, sorted; ages in ``edge_ages``."""
        return self._edge_arrays()[0]

    @property
    def edge_ages(self) -> np.ndarray:
        """(E,) int32 ages of ``edges``, same order."""
        return self._edge_arrays()[1]

    @property
    def n_edges(self) -> int:
        """Number of edges."""
        s = self._slots()
        return int(np.count_nonzero(self._ages[np.ix_(s, s)] >= 0)) // 2

    def slot_of(self, unit_id: int) -> int:
        """Array row of the alive unit ``unit_id`` (KeyError if there is none)."""
        hwm = int(self._counters[_HWM])
        hit = np.flatnonzero((self._ids[:hwm] == unit_id) & self._alive[:hwm])
        if hit.size == 0:
            raise KeyError(f"no alive unit with id {unit_id}")
        return int(hit[0])

    def weight(self, unit_id: int) -> np.ndarray:
        """(dim,) weight of unit ``unit_id`` (a copy)."""
        return self._W[self.slot_of(unit_id)].copy()

    def neighbours(self, unit_id: int) -> tuple[int, ...]:
        """Stable ids of the units joined to ``unit_id`` by an edge, ascending."""
        slot = self.slot_of(unit_id)
        hwm = int(self._counters[_HWM])
        nb = np.flatnonzero(self._ages[slot, :hwm] >= 0)
        return tuple(sorted(int(v) for v in self._ids[nb]))

    @property
    def mean_edge_length(self) -> float:
        """Eq. 3.2: mean ``||w_i - w_j||`` over edges (unit of y); NaN with no edges."""
        s = self._slots()
        i, j = np.nonzero(np.triu(self._ages[np.ix_(s, s)] >= 0, 1))
        if i.size == 0:
            return float("nan")
        w = self._W[s]
        return float(np.mean(np.linalg.norm(w[i] - w[j], axis=1)))

    def winner(self, y: np.ndarray) -> int:
        """Stable id of the unit nearest ``y`` (dim,) as the network stands: the winner of
        eq. 3.1 (largest activation = smallest distance), ties to the smaller id as in
        ``FeatureMap.winner``; no snapshot is made (a walk asks this every step)."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        hwm = int(self._counters[_HWM])
        return int(_winner_kernel(y, self._W, self._alive, self._ids, hwm))

    def quantisation_error(self, Y: np.ndarray, relative: bool = False) -> float:
        """Mean over rows of ``||y - w_s1(y)||`` (unit of y), or of ``||y - w_s1|| / ||y||``."""
        return float(np.mean(self.quantisation_errors(Y, relative)))

    def quantisation_errors(self, Y: np.ndarray, relative: bool = False) -> np.ndarray:
        """(N,) ``||y - w_s1(y)||`` per row of ``Y`` (N, dim), or ``||y - w_s1|| / ||y||``."""
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        if Y.ndim == 1:
            Y = Y[None, :]
        if Y.ndim != 2 or Y.shape[1] != self.dim or Y.shape[0] == 0:
            raise ValueError(f"inputs must have shape (N, {self.dim}) with N >= 1, got {Y.shape}")
        _, d2 = _nearest_kernel(Y, np.ascontiguousarray(self._W[self._slots()]))
        d = np.sqrt(d2)
        if relative:
            d = d / np.linalg.norm(Y, axis=1)
        return d

    @property
    def steps(self) -> int:
        """Inputs trained on so far."""
        return int(self._counters[_STEPS])

    @property
    def units_added(self) -> int:
        """Units inserted by growth (ix) so far (the two initial units not counted)."""
        return int(self._counters[_ADDED])

    @property
    def units_deleted(self) -> int:
        """Units removed by (viii) so far."""
        return int(self._counters[_DELETED])

    @property
    def last_growth_step(self) -> int:
        """Step (1-based, = ``steps`` then) of the last insertion; 0 if none yet."""
        return int(self._counters[_LAST_GROWTH])

    @property
    def next_id(self) -> int:
        """The id the next inserted unit will get."""
        return int(self._counters[_NEXT_ID])

    def copy(self) -> HomeostaticGNG:
        """An independent deep copy."""
        return HomeostaticGNG.from_state(self.params, **self.state(), seed=self.seed)

    def __repr__(self) -> str:
        return (
            f"HomeostaticGNG(dim={self.dim}, units={self.n_units}, edges={self.n_edges}, "
            f"steps={self.steps})"
        )

    # -- state, save and load ------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        """Everything that determines future training, as arrays (what ``save`` writes).

        ``weights`` (n, dim), ``errors`` (n,), ``ids`` (n,), ``slots`` (n,) (array rows: they
        fix tie-breaking and the slot of the next insertion, so a loaded network continues
        bit for bit), ``edges`` (E, 2) stable ids, ``edge_ages`` (E,), and the counters
        ``steps``, ``next_id``, ``units_added``, ``units_deleted``, ``last_growth_step``.
        """
        s = self._slots()
        pairs, ages = self._edge_arrays()
        c = self._counters
        return {
            "weights": self._W[s].copy(),
            "errors": self._E[s].copy(),
            "ids": self._ids[s].copy(),
            "slots": s.astype(np.int64),
            "edges": pairs,
            "edge_ages": ages,
            "steps": np.int64(c[_STEPS]),
            "next_id": np.int64(c[_NEXT_ID]),
            "units_added": np.int64(c[_ADDED]),
            "units_deleted": np.int64(c[_DELETED]),
            "last_growth_step": np.int64(c[_LAST_GROWTH]),
        }

    @classmethod
    def from_state(
        cls,
        params: GNGParams,
        weights: np.ndarray,
        ids: np.ndarray,
        errors: np.ndarray,
        edges: np.ndarray,
        edge_ages: np.ndarray,
        *,
        slots: np.ndarray | None = None,
        steps: int = 0,
        next_id: int | None = None,
        units_added: int = 0,
        units_deleted: int = 0,
        last_growth_step: int = 0,
        seed: int = 0,
    ) -> HomeostaticGNG:
        """Build a network from explicit state (as ``state()`` returns; used by ``load``).

        Raises ``GNGFormatError`` naming the first inconsistency found.
        """
        bad = GNGFormatError
        w = np.asarray(weights)
        if w.ndim != 2 or w.shape[0] < 2 or w.shape[1] < 1:
            raise bad(f"weights must be (n_units >= 2, dim >= 1), got shape {w.shape}")
        if not np.issubdtype(w.dtype, np.floating) or not np.isfinite(w).all():
            raise bad("weights must be finite floating-point numbers")
        n, dim = w.shape
        if n > params.max_units:
            raise bad(f"{n} units exceed params.max_units = {params.max_units}")

        def ints(name: str, a: Any, shape: tuple[int, ...]) -> np.ndarray:
            a = np.asarray(a)
            if a.shape != shape:
                raise bad(f"{name} must have shape {shape}, got {a.shape}")
            if a.size and not np.issubdtype(a.dtype, np.integer):
                raise bad(f"{name} must be integers, got dtype {a.dtype}")
            return a.astype(np.int64)

        def count(name: str, v: Any) -> int:
            a = np.asarray(v)
            if a.shape != () or not np.issubdtype(a.dtype, np.integer) or int(a) < 0:
                raise bad(f"{name} must be a non-negative integer, got {v!r}")
            return int(a)

        e = np.asarray(errors)
        if e.shape != (n,):
            raise bad(f"errors must have shape ({n},) to match weights, got {e.shape}")
        if not np.issubdtype(e.dtype, np.floating) or not np.isfinite(e).all() or (e < 0).any():
            raise bad("errors must be finite non-negative floating-point numbers")
        uid = ints("ids", ids, (n,))
        if (uid < 0).any() or np.unique(uid).size != n:
            raise bad("ids must be distinct non-negative integers")
        sl = np.arange(n, dtype=np.int64) if slots is None else ints("slots", slots, (n,))
        if (sl < 0).any() or (sl >= params.max_units).any() or np.unique(sl).size != n:
            raise bad(f"slots must be distinct integers in [0, {params.max_units})")
        ed = np.asarray(edges)
        if ed.size == 0:
            ed = ed.reshape(0, 2)
        if ed.ndim != 2 or ed.shape[1] != 2:
            raise bad(f"edges must have shape (E, 2), got {ed.shape}")
        n_e = ed.shape[0]
        ed = ints("edges", ed, (n_e, 2))
        ag = np.asarray(edge_ages)
        ag = ints("edge_ages", ag.reshape(0) if ag.size == 0 else ag, (n_e,))
        if ((ag < 0) | (ag > params.a_max)).any():
            raise bad(f"edge_ages must lie in [0, a_max = {params.a_max}]")
        pos = {int(u): k for k, u in enumerate(uid)}
        unknown = [int(u) for u in ed.ravel() if int(u) not in pos]
        if unknown:
            raise bad(f"edges name unit id {unknown[0]}, which is not among ids")
        if (ed[:, 0] == ed[:, 1]).any():
            raise bad("edges contain a self-loop")
        pairs = {(min(a, b), max(a, b)) for a, b in ed.tolist()}
        if len(pairs) != n_e:
            raise bad("edges contain a duplicate pair")
        steps_i = count("steps", steps)
        nxt = int(uid.max()) + 1 if next_id is None else count("next_id", next_id)
        if nxt <= int(uid.max()):
            raise bad(f"next_id = {nxt} must exceed every id (max id {int(uid.max())})")
        added = count("units_added", units_added)
        deleted = count("units_deleted", units_deleted)
        last = count("last_growth_step", last_growth_step)
        if last > steps_i:
            raise bad(f"last_growth_step = {last} is after steps = {steps_i}")
        degree = np.zeros(n, np.int64)
        for a, b in ed.tolist():
            degree[pos[a]] += 1
            degree[pos[b]] += 1
        fresh = n == params.init_units and n_e == 0
        if not fresh and (degree == 0).any():
            iso = int(uid[np.flatnonzero(degree == 0)[0]])
            raise bad(f"unit {iso} has no edge (only a fresh 2-unit network may have none)")

        self = cls.__new__(cls)
        self.dim = int(dim)
        self.params = params
        self.seed = int(seed)
        self.init = "from state"
        self._allocate()
        self._W[sl] = w
        self._E[sl] = e
        self._alive[sl] = True
        self._ids[sl] = uid
        for (a, b), age in zip(ed.tolist(), ag.tolist(), strict=True):
            i, j = sl[pos[a]], sl[pos[b]]
            self._ages[i, j] = age
            self._ages[j, i] = age
        c = self._counters
        c[_STEPS] = steps_i
        c[_NEXT_ID] = nxt
        c[_HWM] = int(sl.max()) + 1
        c[_N_ALIVE] = n
        c[_ADDED] = added
        c[_LAST_GROWTH] = last
        c[_DELETED] = deleted
        return self

    def save(self, path: str | Path, provenance: dict[str, Any] | None = None) -> Path:
        """Write ``NAME.npz`` (the arrays of ``state()``) and ``NAME.json`` (metadata).

        ``path`` is ``NAME``, ``NAME.npz`` or ``NAME.json``. ``provenance`` (JSON-serialisable:
        e.g. map, exploration seed, wall time) is stored as given. Returns the npz path.
        """
        meta = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "code_version": soda.__version__,
            "params": asdict(self.params),
            "dim": self.dim,
            "seed": self.seed,
            "init": self.init,
            "steps": self.steps,
            "n_units": self.n_units,
            "n_edges": self.n_edges,
            "units_added": self.units_added,
            "units_deleted": self.units_deleted,
            "last_growth_step": self.last_growth_step,
            "mean_edge_length": _json_float(self.mean_edge_length),
            "provenance": dict(provenance or {}),
        }
        arrays = self.state()
        arrays["format_version"] = np.int64(FORMAT_VERSION)
        return write_pair(path, meta, arrays, indent=2)

    @classmethod
    def load(cls, path: str | Path) -> HomeostaticGNG:
        """Read a network written by ``save`` (``NAME``, ``NAME.npz`` or ``NAME.json``).

        Raises ``GNGFormatError`` saying what is wrong: a missing file, unreadable JSON,
        another format or version, bad parameters, a corrupted npz, missing arrays, shapes or
        values that do not fit together.
        """
        json_path, npz_path, meta, params, arr = read_pair(
            path,
            what="a saved GNG",
            error=GNGFormatError,
            format_name=FORMAT_NAME,
            version=FORMAT_VERSION,
            keys=("dim", "seed", "steps", "n_units"),
            params_type=GNGParams,
            arrays=tuple(
                "weights errors ids slots edges edge_ages steps next_id units_added "
                "units_deleted last_growth_step".split()
            ),
        )
        dim = meta["dim"]
        if not isinstance(dim, int) or isinstance(dim, bool) or dim < 1:
            raise GNGFormatError(f"{json_path}: dim must be a positive integer, got {dim!r}")
        w = arr["weights"]
        if w.ndim != 2 or w.shape[1] != dim:
            raise GNGFormatError(
                f"{npz_path}: weights has shape {w.shape}, expected (n_units, dim = {dim})"
            )
        if w.shape[0] != meta["n_units"]:
            raise GNGFormatError(
                f"{npz_path}: weights has {w.shape[0]} rows but {json_path.name} says "
                f"n_units = {meta['n_units']}"
            )
        try:
            gng = cls.from_state(params, **arr, seed=int(meta["seed"]))
        except GNGFormatError as exc:
            raise GNGFormatError(f"{npz_path}: {exc}") from None
        if gng.steps != meta["steps"]:
            raise GNGFormatError(
                f"{npz_path}: steps = {gng.steps} but {json_path.name} says {meta['steps']}"
            )
        gng.init = str(meta.get("init", "loaded"))
        return gng


def _json_float(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None
