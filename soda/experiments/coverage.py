"""The feature set's coverage, and the thesis's rule for the growth threshold (Sec. 4.2).

The thesis chose its growth threshold (0.5 %) as "the maximum value that produced
reasonably full coverage of environmental features" (Sec. 4.2). This module makes that rule
measurable and applies it:

    class_complete(G)  = every view class of ``e5_2_hill_climbing.CLASSES`` (dead end,
                         junction, corridor, wall; ``classify`` of the prototype) has at least
                         one unit of G
    q95(G)             = 95th percentile over a census of ``census_poses`` uniform free poses
                         (noisy scans y) of the relative quantisation error
                         ||y - w_s1(y)|| / ||y||
    full coverage      = class_complete (q95 is reported beside it, not thresholded: the text
                         gives no number to hold it to)
    threshold(rule)    = the largest candidate ``error_threshold`` for which every one of the
                         ``seeds`` explorations (thesis walk, ``steps`` steps) has full coverage

Every (threshold, seed) network is an ordinary cached exploration (``provide_gng``), so a
rerun with more seeds or thresholds reuses the finished ones.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_2_hill_climbing import CLASSES, classify
from soda.experiments.e5_common import provide_gng
from soda.experiments.runner import run_agents

RESULTS_FORMAT = "soda-coverage"
DEFINITIONS = {
    "units": "alive units of the network after the walk",
    "classes": "number of units per view class (e5_2_hill_climbing.classify of the prototype)",
    "class_complete": "every class of dead_end, junction, corridor, wall has >= 1 unit",
    "q95_relative_error": "95th percentile over the pose census of ||y - w_s1(y)|| / ||y||",
    "mean_relative_error": "mean over the pose census of ||y - w_s1(y)|| / ||y||",
    "rule_threshold": "the largest error_threshold for which every seed's network is "
    "class_complete (the thesis's 'maximum value that produced reasonably full coverage')",
}


@dataclass(frozen=True)
class CoverageConfig:
    """The sweep: thresholds x seeds, each a thesis exploration of ``steps`` steps."""

    thresholds: tuple[float, ...] = (0.005, 0.0035, 0.0025, 0.00175, 0.00125)
    seeds: int = 10
    steps: int = 500_000
    """Exploration steps per network (Sec. 4.2: 500,000 in the T-Maze)."""
    census_poses: int = 20_000
    map_name: str = "tmaze"

    def __post_init__(self) -> None:
        if not self.thresholds or any(t <= 0 for t in self.thresholds):
            raise ValueError(f"thresholds must be positive, got {self.thresholds}")
        if self.seeds < 1 or self.steps < 2 or self.census_poses < 100:
            raise ValueError("seeds >= 1, steps >= 2 and census_poses >= 100 are needed")


SCALES = {
    "full": CoverageConfig(),
    "quick": CoverageConfig(thresholds=(0.005, 0.0025), seeds=2, steps=100_000, census_poses=5000),
    "tiny": CoverageConfig(thresholds=(0.005,), seeds=1, steps=5000, census_poses=500),
}


def coverage_of(gng: Any, census: np.ndarray) -> dict[str, Any]:
    """Coverage facts of one network (a ``HomeostaticGNG``) over census scans (n, beams)."""
    counts = {c: 0 for c in (*CLASSES, "other")}
    for w in gng.weights_of_alive:
        counts[classify(w)] += 1
    err = gng.quantisation_errors(census, relative=True)
    return {
        "units": int(gng.n_units),
        "classes": counts,
        "class_complete": all(counts[c] > 0 for c in CLASSES),
        "q95_relative_error": float(np.percentile(err, 95)),
        "mean_relative_error": float(err.mean()),
    }


def census_scans(map_name: str, n: int, seed: int = 0) -> np.ndarray:
    """(n, beams) noisy scans at uniform free poses (the same for every network)."""
    from soda.sim.mapio import load_map
    from soda.sim.poses import sample_free_poses
    from soda.sim.world import BatchWorld

    grid = load_map(map_name)
    world = BatchWorld(grid, n_robots=n, seed=seed)
    poses = sample_free_poses(grid, n, world.robot.radius + 0.05, seed=seed)
    world.reset(poses)
    return world.ranges.astype(np.float64)


def network_task(task: dict[str, Any], report: Any) -> dict[str, Any]:
    """One (threshold, seed) network: trained or read back, then measured (a worker)."""
    from soda.learn.gng import GNGParams, HomeostaticGNG

    params = replace(GNGParams(), error_threshold=float(task["threshold"]))
    npz, prov = provide_gng(
        Path(task["dir"]),
        steps=task["steps"],
        seed=task["seed"],
        map_name=task["map"],
        params=params,
    )
    gng = HomeostaticGNG.load(npz.with_suffix(""))
    census = census_scans(task["map"], task["census_poses"])
    report(1)
    return {
        "threshold": task["threshold"],
        "seed": task["seed"],
        "source": prov["source"],
        **coverage_of(gng, census),
    }


def run_coverage(
    cfg: CoverageConfig, out: Path, *, seed: int = 0, workers: int = 1, scale: str | None = None
) -> dict[str, Any]:
    """Every network of the sweep, the per-threshold summary and the rule's threshold."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [
        {
            "dir": str(out / f"t{t:g}" / f"seed-{k}"),
            "threshold": t,
            "seed": seed * 1000 + k,
            "steps": cfg.steps,
            "map": cfg.map_name,
            "census_poses": cfg.census_poses,
        }
        for t in cfg.thresholds
        for k in range(cfg.seeds)
    ]
    nets = run_agents(network_task, tasks, workers=workers)
    summary = []
    for t in cfg.thresholds:
        rows = [r for r in nets if r["threshold"] == t]
        summary.append(
            {
                "threshold": t,
                "networks": len(rows),
                "units_mean": float(np.mean([r["units"] for r in rows])),
                "units_min": min(r["units"] for r in rows),
                "units_max": max(r["units"] for r in rows),
                "class_complete_all": all(r["class_complete"] for r in rows),
                "class_complete_count": sum(r["class_complete"] for r in rows),
                "missing_classes": sorted(
                    {c for r in rows for c in CLASSES if r["classes"][c] == 0}
                ),
                "q95_relative_error_mean": float(np.mean([r["q95_relative_error"] for r in rows])),
            }
        )
    ok = [r["threshold"] for r in summary if r["class_complete_all"]]
    res = {
        "format": RESULTS_FORMAT,
        "format_version": 1,
        "experiment": "E4 coverage rule (Sec. 4.2)",
        "scale": scale,
        "seed": seed,
        "config": asdict(cfg),
        "summary": summary,
        "rule_threshold": max(ok) if ok else None,
        "networks": nets,
        "definitions": DEFINITIONS,
        "wall_s": time.perf_counter() - t0,
    }
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    return res
