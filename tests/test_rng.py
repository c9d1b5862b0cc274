"""The counter-based random stream: distribution, independence, purity."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import stats

from soda.sim import rng


def test_normals_are_standard_normal():
    z = np.concatenate([rng.normals(1, robot, 0, rng.STREAM_LASER, 2000) for robot in range(100)])
    assert abs(z.mean()) < 0.01
    assert abs(z.std() - 1.0) < 0.01
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # The ziggurat's tail beyond R = 3.44 has the right mass (2 * 2.9e-4).
    tail = np.mean(np.abs(z) > 3.442619855899)
    assert abs(tail - 2 * stats.norm.sf(3.442619855899)) < 3e-4


def test_uniforms_are_uniform_and_streams_uncorrelated():
    u = rng.uniforms(5, 0, 0, rng.STREAM_USER, 100_000)
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    a = rng.normals(5, 0, 0, rng.STREAM_MOTOR, 50_000)
    b = rng.normals(5, 1, 0, rng.STREAM_MOTOR, 50_000)
    c = rng.normals(5, 0, 1, rng.STREAM_MOTOR, 50_000)
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.02
    assert abs(np.corrcoef(a, c)[0, 1]) < 0.02


def test_draws_are_pure_functions_of_the_key():
    assert np.array_equal(rng.normals(3, 7, 11, 1, 64), rng.normals(3, 7, 11, 1, 64))
    # The first draws do not depend on how many are asked for.
    assert np.array_equal(rng.normals(3, 7, 11, 1, 10), rng.normals(3, 7, 11, 1, 64)[:10])
    assert not np.array_equal(rng.normals(3, 7, 11, 1, 8), rng.normals(4, 7, 11, 1, 8))


@njit(cache=True)
def _wedge_by_exp(a0: float, a1: float, w: float) -> bool:
    """The wedge test as the ziggurat states it, with both ``exp`` calls."""
    f0 = math.exp(a0)
    f1 = math.exp(a1)
    return f1 + w * (f0 - f1) < 1.0


@njit(cache=True)
def _wedge_disagreements(a0s, a1s, ws) -> int:
    n = 0
    for k in range(a0s.shape[0]):
        n += rng.wedge_accepts(a0s[k], a1s[k], ws[k]) != _wedge_by_exp(a0s[k], a1s[k], ws[k])
    return n


def _wedge_cases(n: int, seed: int, near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wedge inputs of every layer, as ``_normal_slow`` forms them, with ``w`` put within
    ``near`` (relative) of the accept/reject boundary ``w* = (f1 - 1) / (f1 - f0)``."""
    g = np.random.default_rng(seed)
    x_tab = rng._ZIG_X
    i = g.integers(1, len(x_tab) - 1, n)
    u = g.uniform(rng._ZIG_RATIO[i], 1.0) * g.choice([-1.0, 1.0], n)
    x = u * x_tab[i]
    a0 = -0.5 * (x_tab[i] * x_tab[i] - x * x)
    a1 = -0.5 * (x_tab[i + 1] * x_tab[i + 1] - x * x)
    f0, f1 = np.exp(a0), np.exp(a1)
    w_star = (f1 - 1.0) / (f1 - f0)
    w = np.clip(w_star * (1.0 + near * g.uniform(-1.0, 1.0, n)), 1e-300, 1.0 - 2**-53)
    return a0, a1, w


def test_the_wedge_test_without_exp_decides_as_exp_does():
    # Far from the boundary the bounds decide; near it (down to a relative 1e-15, the
    # sum's own rounding) they must hand over to exp. Every layer's exponents fit the
    # bounds' range.
    for near in (1.0, 1e-3, 1e-6, 1e-9, 1e-12, 1e-15):
        a0, a1, w = _wedge_cases(200_000, int(-np.log10(near)), near)
        assert _wedge_disagreements(a0, a1, w) == 0, near
    x = rng._ZIG_X
    assert np.max(0.5 * (x[1:-1] ** 2 - x[2:] ** 2)) < 0.75


def test_the_normals_are_the_ziggurat_with_exp():
    """``fill_normals`` (fast pass, then the listed rejections) against a readable
    ziggurat that calls ``exp`` in its wedge test, draw for draw over 2000 keys."""
    x_tab, ratio = rng._ZIG_X, rng._ZIG_RATIO
    wedges: list[int] = []

    def normal(key: np.uint64, j: int) -> float:
        def hashed(i: int) -> int:
            return int(rng.mix64(np.uint64((int(key) + i * int(rng.GOLDEN)) % 2**64)))

        def unit(i: int) -> float:
            return ((hashed(i + 1) >> 11) + 0.5) * 2.0**-53

        base, attempt = j * 256, 0
        h = hashed(base + 1)
        layer, u = h & 0x7F, 2.0 * (((h >> 11) + 0.5) * 2.0**-53) - 1.0
        while True:
            if abs(u) < ratio[layer]:
                return u * x_tab[layer]
            if layer == 0:
                while True:
                    attempt += 1
                    xt = math.log(unit(base + attempt)) / rng._ZIG_R
                    attempt += 1
                    yt = math.log(unit(base + attempt))
                    if -2.0 * yt >= xt * xt:
                        return xt - rng._ZIG_R if u < 0.0 else rng._ZIG_R - xt
            x = u * x_tab[layer]
            attempt += 1
            wedges.append(layer)
            if _wedge_by_exp(
                -0.5 * (x_tab[layer] * x_tab[layer] - x * x),
                -0.5 * (x_tab[layer + 1] * x_tab[layer + 1] - x * x),
                unit(base + attempt),
            ):
                return x
            attempt += 1
            h = hashed(base + attempt + 1)
            layer, u = h & 0x7F, 2.0 * (((h >> 11) + 0.5) * 2.0**-53) - 1.0

    out, redo = np.empty(360), np.empty(360)
    for t in range(2000):
        key = np.uint64(rng.stream_key(7, t % 3, t, rng.STREAM_LASER))
        rng.fill_normals(key, out, redo)
        assert out.tolist() == [normal(key, j) for j in range(360)], t
    assert len(wedges) > 10_000  # about ten a scan
