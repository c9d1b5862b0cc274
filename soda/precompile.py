"""Fill numba's on-disk cache with the package's kernels, before anything needs them.

``soda compile`` (and ``.ci/run`` before the tests). The first use of a kernel compiles it
(the simulator's step and rollout about 70 s on one core, the options episode about 45 s)
and writes it to the cache folder of this source tree (``soda._numba_cache_dir``); later
processes load it in well under a second. Processes that start at once with an empty cache
each compile the same kernels, which is what a fresh test run does: two test workers and
the lab's and the command line's subprocesses. Compiling them once, in two processes that
share the work, first, makes a cold run of the suite about as fast as a warm one
(docs/benchmarks.md, "A cold numba cache").

Each part runs tiny workloads through the public API, so whatever a real run compiles, this
compiles: the parts are the unit of work, not a list of kernel names to keep up to date.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context


def _simulator_and_a0() -> None:
    """The simulator (rollout, the env shell's packed step), exploration (the GNG), A0."""
    import gymnasium as gym
    import numpy as np

    from soda.learn.batch import run_a0_lockstep
    from soda.learn.explore import ExploreConfig, explore
    from soda.learn.navigation import NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map
    from soda.sim.motor import A0
    from soda.sim.world import BatchWorld

    grid = load_map("tmaze")
    task = resolve_task(grid)
    world = BatchWorld(grid, 1, 0)
    world.reset(np.array([task.start]))
    world.rollout(world.motor.velocities(A0)[np.zeros(20, np.int64)][:, None, :], record=True)
    world.step(world.motor.velocities(A0)[:1])
    env = gym.make("soda/TMaze-v0")
    env.reset(seed=0)
    env.step(0)
    env.close()
    percept = Percept(explore(grid, ExploreConfig(steps=2_000, seed=0)).gng)
    NavigationAgent(grid, task, percept, "A0", 0).run_episode()
    run_a0_lockstep([NavigationAgent(grid, task, percept, "A0", s) for s in (1, 2)])


def _options() -> None:
    """The options: the TF and A1 episode kernel, and the Python steppers' percept. Over a
    made-up feature map: a grown one would compile the exploration again, here too."""
    import numpy as np

    from soda.learn.features import FeatureMap
    from soda.learn.hill_climbing import HillClimbing
    from soda.learn.navigation import NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    grid = load_map("tmaze")
    task = resolve_task(grid)
    prototypes = np.random.default_rng(0).uniform(0.5, 8.0, (8, 180))
    percept = Percept(FeatureMap(prototypes, np.arange(8), 1.0))
    agent = NavigationAgent(grid, task, percept, "A1", 0)
    agent.run_episode()
    winner = percept.winner(agent.world.ranges[0])
    HillClimbing(winner, percept).run(agent.world, require_initiation=False)


PARTS: dict[str, Callable[[], None]] = {
    "simulator, exploration and A0": _simulator_and_a0,
    "options (TF, HC, A1)": _options,
}


def _timed(name: str) -> float:
    t0 = time.perf_counter()
    PARTS[name]()
    return time.perf_counter() - t0


def precompile(workers: int = 2) -> dict[str, float]:
    """Run every part (``workers`` processes at once; 1: here, one after the other) and
    return each one's wall seconds. On a warm cache the whole takes a few seconds."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1:
        return {name: _timed(name) for name in PARTS}
    # Fresh interpreters (spawn), as the lab's and the runner's workers are.
    with ProcessPoolExecutor(min(workers, len(PARTS)), mp_context=get_context("spawn")) as pool:
        futures = {name: pool.submit(_timed, name) for name in PARTS}
        return {name: f.result() for name, f in futures.items()}


def cache_dir() -> str:
    """The numba cache folder this process uses (``NUMBA_CACHE_DIR``)."""
    return os.environ.get("NUMBA_CACHE_DIR", "")
