"""Simulator speed, measured side by side in one run (``soda bench sim``).

Three implementations of the same full primitive step -- kinematics with motor noise,
stall check, 180-beam scan, range noise -- on the same walls, timed in the same process:

- ``steps_per_s``: the compiled batched kernel (``world.rollout``), K robots per call;
- ``baseline_steps_per_s``: the same compiled step with the baseline scan kernel, the
  beam-by-beam bucket walk (``BatchWorld(scan="buckets")``), timed in alternation with
  the first so that both see the same machine (ir-sim's own rate swings 1.3k-2.2k);
- ``reference_steps_per_s``: the straightforward numpy implementation (``reference.step``);
- ``peer_steps_per_s``: ir-sim (a published Python robot simulator) with a 180-beam
  lidar over the same wall segments, rendering off (``peers``), its runs taking turns with
  the two compiled ones; null when not asked for.

Steps per second count robot-steps: K robots advanced once is K steps. Each timing is the
best of ``repeats`` runs (the machines are noisy; the minimum is the least disturbed).
The world's default scan kernel is picked per map (``geometry.default_scan_kernel``);
``scan_kernel`` says which one ``steps_per_s`` used.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from soda.sim import reference
from soda.sim.geometry import BUCKET_WALK
from soda.sim.grid import OccupancyGrid
from soda.sim.motor import A0
from soda.sim.poses import default_start, sample_free_poses
from soda.sim.world import BatchWorld


def _best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_alternating(fns, repeats: int) -> list[float]:
    """Best of ``repeats`` for each of ``fns``, run in turn so drifting load hits them all."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def bench_sim(
    grid: OccupancyGrid,
    *,
    batch: int = 1,
    steps: int = 100_000,
    reference_steps: int = 300,
    peer: str | None = None,
    peer_steps: int = 300,
    repeats: int = 3,
    seed: int = 0,
) -> dict[str, Any]:
    """Measure the three step rates on ``grid``; returns the ``--json`` document."""
    if batch < 1 or steps < 1:
        raise ValueError("batch and steps must be positive")
    if peer not in (None, "irsim"):
        raise ValueError(f"unknown peer simulator '{peer}' (known: irsim)")
    world = BatchWorld(grid, n_robots=batch, seed=seed)
    baseline = BatchWorld(grid, n_robots=batch, seed=seed, scan=BUCKET_WALK)
    starts = (
        np.array([default_start(grid)] * batch)
        if batch == 1
        else sample_free_poses(grid, batch, world.robot.radius, seed)
    )
    rng = np.random.default_rng(seed)
    t_per_robot = max(steps // batch, 1)
    velocities = world.motor.velocities(A0[rng.integers(0, 4, (t_per_robot, batch))])

    def rollout(w: BatchWorld):
        def run() -> None:
            w.reset(starts)
            w.rollout(velocities)

        return run

    for w in (world, baseline):
        w.reset(starts)
        w.rollout(velocities[:2])  # compile (or load the cache) outside the timing
    peer_rates: list[float] = []
    runs = [rollout(world), rollout(baseline)]
    if peer == "irsim":
        from soda.sim.peers import irsim_steps_per_s

        def run_peer() -> None:
            peer_rates.append(
                irsim_steps_per_s(
                    world.geometry.as_xyxy(),
                    tuple(starts[0]),
                    n_steps=peer_steps,
                    max_range=world.laser.max_range,
                )
            )

        runs.append(run_peer)
    compiled_s, baseline_s = _best_alternating(runs, repeats)[:2]
    peer_steps_per_s = max(peer_rates) if peer_rates else None
    steps_per_s = t_per_robot * batch / compiled_s
    baseline_steps_per_s = t_per_robot * batch / baseline_s

    ref_velocities = velocities[:reference_steps, 0]

    def run_reference() -> None:
        pose = starts[0].copy()
        for t, command in enumerate(ref_velocities):
            pose, _, _ = reference.step(
                world.geometry, grid, pose, tuple(command), seed=seed, robot_id=0, step_index=t
            )

    reference_steps_per_s = len(ref_velocities) / _best_of(run_reference, repeats)

    return {
        "map": grid.name,
        "map_size_m": [round(grid.width_m, 3), round(grid.height_m, 3)],
        "resolution_m": grid.resolution,
        "wall_segments": world.geometry.n_segments,
        "bucket_size_m": world.geometry.bucket_size,
        "batch": batch,
        "steps_timed": t_per_robot * batch,
        "scan_kernel": world.scan_kernel,
        "steps_per_s": steps_per_s,
        "us_per_step": 1e6 / steps_per_s,
        "baseline_steps_per_s": baseline_steps_per_s,
        "ratio_vs_baseline": steps_per_s / baseline_steps_per_s,
        "reference_steps_per_s": reference_steps_per_s,
        "peer": peer,
        "peer_steps_per_s": peer_steps_per_s,
        "ratio_vs_reference": steps_per_s / reference_steps_per_s,
        "ratio_vs_peer": None if peer_steps_per_s is None else steps_per_s / peer_steps_per_s,
        "stall_fraction_last_step": float(world.stall.mean()),
    }
