"""The winner search at thesis GNG sizes: plain ``winner_index`` vs pruned ``winner_near``.

    .venv/bin/python benchmarks/winner_speed.py [--units 30,66,91] [--scans 20000]

Prototypes: distinct scans of a random A0 walk on the T-Maze (as ``soda bench agent
--units``); inputs: the scans of a second walk, in order (each search starts from the last
winner, as the A0 agent's does). Checks that both give the same winners, then prints us per
winner, best of three, side by side in one process.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from soda.experiments.nav_commands import _benchmark_features
from soda.learn.features import winner_index, winner_near
from soda.sim.mapio import load_map
from soda.sim.motor import A0
from soda.sim.poses import default_start
from soda.sim.world import BatchWorld


@njit(cache=True)
def _walk_near(W, ids, D, Y, out):
    g = 0
    for t in range(Y.shape[0]):
        g = winner_near(W, ids, D, Y[t], g)
        out[t] = g


@njit(cache=True)
def _walk_plain(W, ids, Y, out):
    for t in range(Y.shape[0]):
        out[t] = winner_index(W, ids, Y[t])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", default="30,66,91")
    ap.add_argument("--scans", type=int, default=20_000)
    args = ap.parse_args()
    grid = load_map("tmaze")
    world = BatchWorld(grid, seed=1)
    world.reset(np.array([default_start(grid)]))
    rng = np.random.default_rng(1)
    u = world.motor.velocities(A0)[rng.integers(0, 4, (args.scans, 1))]
    Y = world.rollout(u, record=True)[:, 0].astype(np.float64)
    print("| units | plain `winner_index` us | `winner_near` us | speed-up |")
    print("|---|---|---|---|")
    for n in (int(v) for v in args.units.split(",")):
        fm = _benchmark_features(grid, n, 0)
        W, ids, D = fm.weights, fm.ids, fm.unit_distances
        a, b = np.zeros(len(Y), np.int64), np.zeros(len(Y), np.int64)
        _walk_near(W, ids, D, Y, a)
        _walk_plain(W, ids, Y, b)
        assert np.array_equal(a, b), "winner_near disagrees with winner_index"
        near = plain = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            _walk_near(W, ids, D, Y, a)
            near = min(near, time.perf_counter() - t0)
            t0 = time.perf_counter()
            _walk_plain(W, ids, Y, b)
            plain = min(plain, time.perf_counter() - t0)
        us = 1e6 / len(Y)
        print(f"| {n} | {plain * us:.2f} | {near * us:.2f} | {plain / near:.1f} |")


if __name__ == "__main__":
    main()
