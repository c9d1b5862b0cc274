"""Counter-based random numbers: every draw is a pure function of (seed, robot, step, stream, i).

Why hand-written: a batched simulator must give robot r the same noise at step t whatever
the batch size K and the order robots are stepped in. Sequential generators (numba's
``np.random``, C ``rand``) cannot; numpy's counter-based ``Philox`` can, but is not callable
from numba kernels. So the kernels hash the key with the SplitMix64 finaliser (Steele, Lea &
Flood 2014; the output function of Java's SplittableRandom), a bijective 64-bit mixer with
full avalanche, which is how counter-based generators are built (Salmon et al. 2011).

    key(seed, robot, step, stream) = mix(mix(mix(mix(seed + G) ^ robot) ^ step) ^ stream)
    h_i = mix(key + (i + 1) * G),      u_i = ((h_i >> 11) + 0.5) / 2^53    in (0, 1)

with ``G = 0x9E3779B97F4A7C15`` (the golden-ratio increment).

Normals use Marsaglia & Tsang's ziggurat (2000; the 128-layer double-precision table of
Doornik 2005): normal j of a stream reads hashes ``j * 256 + attempt`` and, about 97 % of the
time, returns after one hash and one comparison. It replaced Box-Muller (a log, a square
root, a sine and a cosine per pair), which was half the cost of a whole simulator step
(measured 6.0 us of 11.5 us for the 360 range-noise normals per step).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0  # 2^-53

STREAM_MOTOR = 0
STREAM_LASER = 1
STREAM_USER = 2  # first stream free for callers (start poses, exploration policies, ...)


@njit(cache=True, inline="always")
def mix64(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True)
def stream_key(seed: int, robot: int, step: int, stream: int) -> np.uint64:
    h = mix64(np.uint64(seed) + GOLDEN)
    h = mix64(h ^ np.uint64(robot))
    h = mix64(h ^ np.uint64(step))
    return mix64(h ^ np.uint64(stream))


@njit(cache=True, inline="always")
def uniform(key: np.uint64, i: int) -> float:
    """The i-th uniform in (0, 1) of a stream."""
    bits = mix64(key + np.uint64(i + 1) * GOLDEN) >> _S11
    return (float(bits) + 0.5) * _INV53


def _ziggurat_tables(layers: int = 128, r: float = 3.442619855899, v: float = 9.91256303526217e-3):
    """Layer edges x[0..layers] and fast-accept ratios x[i+1]/x[i] (Doornik 2005)."""
    x = np.zeros(layers + 1)
    f = math.exp(-0.5 * r * r)
    x[0] = v / f
    x[1] = r
    for i in range(2, layers):
        x[i] = math.sqrt(-2.0 * math.log(v / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    ratio = x[1:] / x[:-1]
    return x, ratio


_ZIG_X, _ZIG_RATIO = _ziggurat_tables()
_ZIG_R = 3.442619855899
_LOW7 = np.uint64(0x7F)


_WEDGE_MARGIN = 1e-9
"""How far from 1 the bounds of ``wedge_accepts`` must put its sum to decide without ``exp``:
six orders of magnitude above the rounding of the sum and of libm's ``exp`` (1e-15)."""


@njit(cache=True, inline="always")
def _exp_bounds(a: float) -> tuple[float, float]:
    """``lo <= exp(a) <= hi`` for ``|a| <= 0.75``, from Taylor's partial sums ``T_n`` (their
    terms shrink for ``|a| < 1``): for ``a <= 0`` the series alternates, so ``T_3 <= e^a <=
    T_2``; for ``a >= 0`` every term is positive, so ``T_3 <= e^a <= T_3 + e^a a^4 / 24 <=
    T_3 + 0.1 a^4`` (``e^0.75 / 24 = 0.088``). Their own rounding is about 1e-16."""
    t2 = 1.0 + a * (1.0 + 0.5 * a)
    t3 = t2 + a * a * a * (1.0 / 6.0)
    if a <= 0.0:
        return t3, t2
    return t3, t3 + 0.1 * (a * a) * (a * a)


@njit(cache=True, inline="always")
def wedge_accepts(a0: float, a1: float, w: float) -> bool:
    """The ziggurat's wedge test ``f1 + w (f0 - f1) < 1`` with ``f0 = exp(a0)``, ``f1 =
    exp(a1)`` and ``w`` in (0, 1), exactly as computed with ``math.exp``, mostly without it.

    The sum is ``(1 - w) f1 + w f0``, increasing in both, so bounds on ``f0`` and ``f1``
    (``_exp_bounds``) bound it; where they put it farther than ``_WEDGE_MARGIN`` from 1, the
    computed sum (within about 1e-15 of the exact one) falls on the same side, and the
    answer is the same. Otherwise, and for ``|a| > 0.75`` (never: the widest layer's
    exponents stay within 0.732), it calls ``exp``. Two ``exp`` calls were most of a
    rejected fast-path draw's cost, and a step's 360 range normals have about ten of them
    (docs/benchmarks.md). ``tests/test_rng.py`` pins this to the ``exp`` test near the
    boundary.
    """
    if abs(a0) <= 0.75 and abs(a1) <= 0.75:
        lo0, hi0 = _exp_bounds(a0)
        lo1, hi1 = _exp_bounds(a1)
        if (1.0 - w) * hi1 + w * hi0 < 1.0 - _WEDGE_MARGIN:
            return True
        if (1.0 - w) * lo1 + w * lo0 > 1.0 + _WEDGE_MARGIN:
            return False
    f0 = math.exp(a0)
    f1 = math.exp(a1)
    return f1 + w * (f0 - f1) < 1.0


@njit(cache=True)
def _normal_slow(key, base, i, u):
    """The ziggurat's rare paths: the tail (layer 0) and the wedge rejection test."""
    x_tab = _ZIG_X
    attempt = 0
    while True:
        if i == 0:  # tail beyond R (Marsaglia 1964)
            while True:
                attempt += 1
                xt = math.log(uniform(key, base + attempt)) / _ZIG_R
                attempt += 1
                yt = math.log(uniform(key, base + attempt))
                if -2.0 * yt >= xt * xt:
                    return xt - _ZIG_R if u < 0.0 else _ZIG_R - xt
        x = u * x_tab[i]
        a0 = -0.5 * (x_tab[i] * x_tab[i] - x * x)
        a1 = -0.5 * (x_tab[i + 1] * x_tab[i + 1] - x * x)
        attempt += 1
        if wedge_accepts(a0, a1, uniform(key, base + attempt)):
            return x
        # Rejected: draw a fresh layer and uniform, as the fast path would.
        attempt += 1
        h = mix64(key + np.uint64(base + attempt + 1) * GOLDEN)
        i = int(h & _LOW7)
        u = 2.0 * ((float(h >> _S11) + 0.5) * _INV53) - 1.0
        if abs(u) < _ZIG_RATIO[i]:
            return u * x_tab[i]


@njit(cache=True, inline="always")
def normal(key: np.uint64, j: int) -> float:
    """The j-th standard normal of a stream (ziggurat; reads hashes j * 256 + attempt)."""
    base = j * 256
    h = mix64(key + np.uint64(base + 1) * GOLDEN)
    i = int(h & _LOW7)
    u = 2.0 * ((float(h >> _S11) + 0.5) * _INV53) - 1.0
    if abs(u) < _ZIG_RATIO[i]:
        return u * _ZIG_X[i]
    return _normal_slow(key, base, i, u)


@njit(cache=True)
def fill_normals(key: np.uint64, out: np.ndarray, redo: np.ndarray) -> None:
    """Normals 0..len(out) - 1 of a stream into ``out``: exactly ``normal(key, j)`` each.

    Two passes so that the first, the fast path of every draw, has no branch: the indices
    of the rare draws it cannot accept (about 3 % of them) go into ``redo`` (any float64
    buffer of at least ``len(out)`` values), and only those are redone one by one.
    """
    n = out.shape[0]
    n_redo = 0
    for j in range(n):
        h = mix64(key + np.uint64(j * 256 + 1) * GOLDEN)
        i = h & _LOW7
        u = 2.0 * ((float(h >> _S11) + 0.5) * _INV53) - 1.0
        out[j] = u * _ZIG_X[i]
        redo[n_redo] = j
        n_redo += 0 if abs(u) < _ZIG_RATIO[i] else 1
    for k in range(n_redo):
        j = int(redo[k])
        out[j] = normal(key, j)


@njit(cache=True)
def normals(seed: int, robot: int, step: int, stream: int, n: int) -> np.ndarray:
    """n standard normals of one stream (convenience for tests and Python callers)."""
    out = np.empty(n)
    fill_normals(stream_key(seed, robot, step, stream), out, np.empty(n))
    return out


@njit(cache=True)
def uniforms(seed: int, robot: int, step: int, stream: int, n: int) -> np.ndarray:
    key = stream_key(seed, robot, step, stream)
    out = np.empty(n)
    for i in range(n):
        out[i] = uniform(key, i)
    return out
