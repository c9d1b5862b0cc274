"""The winner and Top-n searches at thesis GNG sizes: a full scan, the triangle inequality
alone, the triangle inequality with the segment bound (``features.segment_sums``), and
(Top-n) those with the drift bounds carried from scan to scan (``features.top_n_near``).

    .venv/bin/python benchmarks/winner_speed.py [--units 30,66,91] [--scans 20000] [--n 3]

Prototypes: distinct scans of a random A0 walk on the T-Maze (as ``soda bench agent
--units``); inputs: the scans of a second walk, in order (each search starts from the last
scan's answer, as the agents' do). Checks that all three give the same winners and Top-n, then
prints us per search, best of three, side by side in one process. "Triangle only" is the
same kernel given no segments (a bound of 0, which never rules a unit out). Top-n is timed
twice: its search seeded with the last scan's winner alone, and with its whole Top-n (as
``options.observe`` seeds it). Without drift bounds each search is told there is no
previous scan (its bounds are dropped, a fill of one value per unit).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

# isort: off
import soda  # noqa: F401 (before numba: numba's cache then goes to soda's source-keyed folder)
from numba import njit

# isort: on

from soda.experiments.nav_commands import _benchmark_features
from soda.learn.features import drift, top_n_indices, top_n_near, winner_index, winner_near
from soda.sim.mapio import load_map
from soda.sim.motor import A0
from soda.sim.poses import default_start
from soda.sim.world import BatchWorld


@njit(cache=True)
def _walk_near(W, ids, D, seg, sy, Y, out):
    g = 0
    for t in range(Y.shape[0]):
        g = winner_near(W, ids, D, seg, Y[t], g, sy)
        out[t, 0] = g


@njit(cache=True)
def _walk_top_near(W, ids, D, order, seg, sy, Y, out, seeded, drifting):
    """Top-n of each scan in turn from the last scan's winner, or (``seeded``) from its
    whole Top-n, as ``options.observe`` does; with drift bounds from the last scan
    (``drifting``) or none."""
    dist = np.empty(out.shape[1])
    bounds = (np.full(W.shape[0], -np.inf), np.zeros(1))
    out[0, 0] = 0
    for t in range(Y.shape[0]):
        n_seed = 1
        moved = np.inf
        if t > 0:
            out[t] = out[t - 1]
            n_seed = out.shape[1] if seeded else 1
            if drifting:
                moved = drift(Y[t], Y[t - 1])
        top_n_near(
            W, ids, D, order, seg, Y[t], out.shape[1], n_seed, out[t], sy, dist, bounds, moved
        )


@njit(cache=True)
def _walk_plain(W, ids, Y, out):
    for t in range(Y.shape[0]):
        if out.shape[1] == 1:
            out[t, 0] = winner_index(W, ids, Y[t])
        else:
            out[t] = top_n_indices(W, ids, Y[t], out.shape[1])


def _best_of_three(fn, *args) -> float:
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", default="30,66,91")
    ap.add_argument("--scans", type=int, default=20_000)
    ap.add_argument("--n", type=int, default=3, help="Top-n's n (the options' Top-3)")
    args = ap.parse_args()
    grid = load_map("tmaze")
    world = BatchWorld(grid, seed=1)
    world.reset(np.array([default_start(grid)]))
    rng = np.random.default_rng(1)
    u = world.motor.velocities(A0)[rng.integers(0, 4, (args.scans, 1))]
    Y = world.rollout(u, record=True)[:, 0].astype(np.float64)
    print(
        "| units | search | full scan us | triangle only us | with segments us | x triangle "
        "| with drift bounds us |"
    )
    print("|---|---|---|---|---|---|---|")
    for units in (int(v) for v in args.units.split(",")):
        fm = _benchmark_features(grid, units, 0)
        W, ids, D, order = fm.weights, fm.ids, fm.unit_distances, fm.unit_order
        kinds = {
            "triangle": ((np.empty((units, 0)), 0.0), np.empty(0)),
            "segments": (fm.unit_segments, np.empty(fm.n_segments)),
        }
        for n in (1, args.n):
            m = min(n, units)
            want = np.zeros((len(Y), m), np.int64)
            _walk_plain(W, ids, Y, want)
            t = {"plain": _best_of_three(_walk_plain, W, ids, Y, want)}
            for seeded in (False, True) if n > 1 else (False,):
                for name, (seg, sy) in kinds.items():
                    got = np.zeros((len(Y), m), np.int64)
                    if n == 1:
                        run = (_walk_near, W, ids, D, seg, sy, Y, got)
                    else:
                        run = (_walk_top_near, W, ids, D, order, seg, sy, Y, got, seeded, False)
                    run[0](*run[1:])
                    assert np.array_equal(got, want), f"{name} pruning disagrees with the full scan"
                    t[name] = _best_of_three(*run)
                drift_us = "-"
                if n > 1:
                    seg, sy = kinds["segments"]
                    got = np.zeros((len(Y), m), np.int64)
                    run = (_walk_top_near, W, ids, D, order, seg, sy, Y, got, seeded, True)
                    run[0](*run[1:])
                    assert np.array_equal(got, want), "drift bounds disagree with the full scan"
                    drift_us = f"{_best_of_three(*run) * 1e6 / len(Y):.2f}"
                us = 1e6 / len(Y)
                label = (
                    "winner"
                    if n == 1
                    else f"Top-{n}, from the last " + (f"Top-{n}" if seeded else "winner")
                )
                print(
                    f"| {units} | {label} | {t['plain'] * us:.2f} | {t['triangle'] * us:.2f} | "
                    f"{t['segments'] * us:.2f} | {t['triangle'] / t['segments']:.2f} | {drift_us} |"
                )


if __name__ == "__main__":
    main()
