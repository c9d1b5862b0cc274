"""Does the HC step funnel the robot? (Sec. 3.1 step 5, 6.2), measured without learning.

From ``starts`` random free poses and for every primitive direction i, the open-loop
TF_ij macro runs until the winner changes (to k), then each climber ends the action:

    none      TF alone (what the TF-only ablation does)
    sampling  the sampling climber of Table 3.2 on f_k: it ends where no primitive action
              raises f_k, a true local maximum at the A0 scale (the "oracle" HC)
    model     the linear-model climber (Sec. 5.2.1), the net-progress k-Markov stop

For each climber (``soda.learn.action_stats`` definitions, same noise per start)::

    end_spread_m          spread of the action ends per (w0, i, compass) group
    end_spread_by_k_m     the same per (w0, i, compass, k): within one distinctive state
    hc_moved_m            median distance the climb moved the robot (TF end -> HC end)
    f_gain                mean f_k(end) - f_k(TF end)
    hc_winner_change_rate climbs that ended on another winner than k

If HC funnelled, ``end_spread_by_k_m`` would fall well below ``none``'s.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from soda.learn.action_stats import ActionStats

CLIMBERS = ("none", "sampling", "model")


def run_funnel(
    gng_npz: str | Path,
    out: Path | None = None,
    *,
    map_name: str = "tmaze",
    starts: int = 300,
    seed: int = 0,
    laser_noise: bool = True,
) -> dict[str, Any]:
    """The measurement of the module docstring; writes ``out/results.json`` if ``out``."""
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.hill_climbing import HCParams, model_hc, sampling_hc
    from soda.learn.options import Percept
    from soda.learn.trajectory_following import open_loop_tf
    from soda.sim.mapio import load_map
    from soda.sim.poses import sample_free_poses
    from soda.sim.sensors import compass
    from soda.sim.world import BatchWorld

    t0 = time.perf_counter()
    grid = load_map(map_name)
    pc = Percept(HomeostaticGNG.load(Path(gng_npz).with_suffix("")))
    world = BatchWorld(grid, seed=seed, laser_noise=laser_noise)
    poses = sample_free_poses(grid, starts, world.robot.radius + 0.1, seed=seed + 1)
    hp = HCParams()
    rows: dict[str, Any] = {}
    for m in CLIMBERS:
        by_group, by_k = ActionStats(), ActionStats()
        moved, gain, steps = [], [], []
        for s, p in enumerate(poses):
            for i in range(4):
                world.reset(p[None], steps=(s * 4 + i) * 1_000_000)  # same noise per climber
                w0 = pc.winner(world.ranges[0])
                c = int(compass(world.poses[0, 2]))
                tf = open_loop_tf(world, pc, i, max_steps=hp.max_steps)
                a = world.poses[0, :2].copy()
                k = pc.winner(world.ranges[0])
                n = tf.steps
                hc = None
                if m == "sampling":
                    r = sampling_hc(world, pc, k, hp)
                elif m == "model":
                    r = model_hc(world, pc, k, hp)
                if m != "none":
                    hc, n = (k, r.final_winner), n + r.steps
                    gain.append(r.trace[-1] - r.trace[0])
                b = world.poses[0, :2].copy()
                moved.append(float(np.hypot(*(b - a))))
                w1 = pc.winner(world.ranges[0])
                by_group.add(w0, i, c, w1, tuple(b), tuple(a), hc)
                by_k.add(w0 * 100_000 + k, i, c, w1, tuple(b), tuple(a), hc)
                by_group.end_episode()
                by_k.end_episode()
                steps.append(n)
        sg, sk = by_group.summary(), by_k.summary()
        rows[m] = {
            "end_spread_m": sg["end_spread_m"],
            "end_spread_by_k_m": sk["end_spread_m"],
            "tf_end_spread_by_k_m": sk["tf_end_spread_m"],
            "hc_moved_m": float(np.median(moved)),
            "f_gain": float(np.mean(gain)) if gain else 0.0,
            "hc_winner_change_rate": sg["hc_winner_change_rate"],
            "mean_steps": float(np.mean(steps)),
        }
    res = {
        "format": "soda-funnel",
        "format_version": 1,
        "map": map_name,
        "gng": str(gng_npz),
        "gng_units": int(pc.features.n_units),
        "starts": starts,
        "seed": seed,
        "laser_noise": laser_noise,
        "climbers": rows,
        "definitions": __doc__,
        "wall_s": time.perf_counter() - t0,
    }
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    return res
