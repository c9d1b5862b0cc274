"""Gymnasium env shell speed against the bare kernel, side by side in one run.

    .venv/bin/python benchmarks/env_speed.py [--steps N] [--batch K]

On the T-Maze, random A0 actions, drawn up front (no sampling in the timed loop):

- kernel:  ``BatchWorld.step`` with the A0 rows' velocities, one robot (the simulator alone);
- single:  ``SodaNavEnv.step`` (``soda/TMaze-v0`` unwrapped: obs dict, reward, info);
- single (gym.make): the same through ``gymnasium.make`` (``TimeLimit``, ``OrderEnforcing``
  and ``PassiveEnvChecker`` wrappers);
- kernel xK / vector xK: ``BatchWorld.step`` and ``SodaNavVectorEnv.step`` for K robots
  (robot steps per second), in NEXT_STEP and SAME_STEP autoreset modes.

Every figure is the best of three timed repeats after a warm-up (numba compiled). Prints a
Markdown table for ``docs/benchmarks.md``; the ratio column is env / kernel.
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import soda  # noqa: F401  (registers the ids)
from soda.sim.env import SodaNavEnv, SodaNavVectorEnv
from soda.sim.mapio import load_map
from soda.sim.motor import A0
from soda.sim.world import BatchWorld


def best_rate(run: Callable[[int], None], steps: int, per_call: int = 1) -> float:
    run(min(steps, 2_000))  # warm-up: compile, caches
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        run(steps)
        best = max(best, steps * per_call / (time.perf_counter() - t0))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--batch", type=int, default=64)
    args = parser.parse_args()
    n, k = args.steps, args.batch
    grid = load_map("tmaze")
    rng = np.random.default_rng(0)
    actions = rng.integers(0, len(A0), size=max(n, 2_000))
    batch_actions = rng.integers(0, len(A0), size=(max(n // 10, 200), k))

    world = BatchWorld(grid, 1, 0)
    world.reset(np.array([[0.9, 5.0, 0.0]]))
    vel = world.motor.velocities(A0)[:, None, :]

    def kernel(m: int) -> None:
        for t in range(m):
            world.step(vel[actions[t]])

    def env_loop(env: gym.Env) -> Callable[[int], None]:
        env.reset(seed=0)

        def run(m: int) -> None:
            for t in range(m):
                _, _, term, trunc, _ = env.step(int(actions[t]))
                if term or trunc:
                    env.reset()

        return run

    worldk = BatchWorld(grid, k, 0)
    worldk.reset(np.tile([0.9, 5.0, 0.0], (k, 1)))
    velk = worldk.motor.velocities(A0)

    def kernel_k(m: int) -> None:
        for t in range(m):
            worldk.step(velk[batch_actions[t % len(batch_actions)]])

    def vec_loop(mode: str) -> Callable[[int], None]:
        env = SodaNavVectorEnv(k, autoreset_mode=mode)
        env.reset(seed=0)

        def run(m: int) -> None:
            for t in range(m):
                env.step(batch_actions[t % len(batch_actions)])

        return run

    rows = [
        ("kernel, 1 robot (BatchWorld.step)", best_rate(kernel, n), None),
        ("SodaNavEnv.step", best_rate(env_loop(SodaNavEnv("tmaze")), n), "kernel1"),
        (
            "gym.make('soda/TMaze-v0').step",
            best_rate(env_loop(gym.make("soda/TMaze-v0")), n),
            "kernel1",
        ),
        (f"kernel, {k} robots", best_rate(kernel_k, n // 10, k), None),
        (
            f"SodaNavVectorEnv x{k}, NEXT_STEP",
            best_rate(vec_loop("NextStep"), n // 10, k),
            "kernelk",
        ),
        (
            f"SodaNavVectorEnv x{k}, SAME_STEP",
            best_rate(vec_loop("SameStep"), n // 10, k),
            "kernelk",
        ),
    ]
    base = {"kernel1": rows[0][1], "kernelk": rows[3][1]}
    print(f"python {platform.python_version()}, {platform.machine()}, T-Maze, {n} steps\n")
    print("| loop | robot steps/s | us/robot step | env / kernel |")
    print("|---|---|---|---|")
    for name, rate, ref in rows:
        ratio = "-" if ref is None else f"{rate / base[ref]:.2f}"
        print(f"| {name} | {rate:,.0f} | {1e6 / rate:.1f} | {ratio} |")


if __name__ == "__main__":
    main()
