"""Experiment E4 (Sec. 4.2-4.4, Fig. 4.2-4.6): feature sets learned by random exploration.

One run = ``soda.learn.explore.explore`` on a map, written to a folder::

    DIR/gng.npz, DIR/gng.json   the trained network (``HomeostaticGNG.save``) + provenance
    DIR/explore.json            what happened: summary scalars, parameters, history, trail
    DIR/prototypes.png          the prototypes, egocentric and sensor-centric (Fig. 4.2)
    DIR/walk.png                the map with the walk's trail (coverage at a glance)

Several runs (the thesis trained ten GNGs per map, Sec. 4.2-4.3) go to ``DIR/run-XX`` with
seeds ``S .. S + runs - 1``, in parallel through the one runner (``runner.run_agents``:
spawn-context worker processes, each loading the map itself; in this process with one
worker), plus
``DIR/summary.json``: per-run unit counts and their ``mean`` (arithmetic), ``std`` (sample
standard deviation, ddof = 1; 0 for a single run), ``sem`` (std / sqrt(runs)), ``min``, ``max``.

The thin shell over ``explore``: files and processes live here, never in ``soda.learn``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

import soda
from soda.experiments.runner import run_agents
from soda.learn.explore import DEFINITIONS, ExploreConfig, ExploreProgress, explore

EXPLORE_FORMAT = "soda-explore"
SUMMARY_FORMAT = "soda-explore-summary"

ProgressFn = Callable[[int, ExploreProgress], None]
"""Progress callback of ``run_many``: (run index, progress of that run)."""


def source_digest() -> str:
    """SHA-1 (16 hex digits) of the sources an exploration depends on: ``soda/sim/*.py``,
    ``soda/learn/gng.py`` and ``soda/learn/explore.py`` (not the rest of the package, so
    unrelated edits elsewhere leave it unchanged)."""
    digest = hashlib.sha1()
    root = Path(soda.__file__).resolve().parent
    files = [*(root / "sim").glob("*.py"), root / "learn" / "gng.py", root / "learn" / "explore.py"]
    for path in sorted(files):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _load(spec: str, load_options: dict[str, Any]):
    from soda.sim.mapio import load_map

    return load_map(spec, **load_options)


def run_explore(
    map_spec: str,
    load_options: dict[str, Any],
    config: ExploreConfig,
    out_dir: str | Path,
    progress: Callable[[ExploreProgress], None] | None = None,
    figure: bool = True,
) -> dict[str, Any]:
    """One exploration on ``map_spec`` (loaded with ``load_options``) into ``out_dir``.

    Returns the run's summary (the scalars of ``explore.json``).
    """
    grid = _load(map_spec, load_options)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = explore(grid, config, progress)
    summary = result.summary()
    map_info = {
        "name": grid.name,
        "spec": str(map_spec),
        "source": grid.meta.get("source"),
        "load_options": grid.meta.get("load_options", load_options),
        "width_m": grid.width_m,
        "height_m": grid.height_m,
        "resolution_m": grid.resolution,
    }
    code = {"code_version": soda.__version__, "source_digest": source_digest()}
    provenance = {
        "map": map_info,
        "seed": config.seed,
        "steps": result.steps,
        "steps_requested": config.steps,
        "stopped_early": result.stopped_early,
        "reason": result.reason,
        "explore": _config_dict(config),
        "wall_s": result.wall_s,
        **code,
    }
    result.gng.save(out / "gng", provenance=provenance)
    doc = {
        "format": EXPLORE_FORMAT,
        "format_version": 1,
        **code,
        **summary,
        "map": map_info,
        "params": asdict(config.gng),
        "config": _config_dict(config),
        "history": result.history,
        "trail": np.round(result.trail, 4).tolist(),
        "definitions": DEFINITIONS,
    }
    (out / "explore.json").write_text(json.dumps(doc, indent=1) + "\n")
    if figure:
        from soda.learn.prototypes import plot_prototypes
        from soda.sim.render import render_map

        early = f", stopped early ({result.reason})" if result.stopped_early else ""
        plot_prototypes(
            result.gng,
            out / "prototypes.png",
            title=(
                f"{grid.name}: {result.gng.n_units} prototypes, {result.gng.n_edges} edges "
                f"after {result.steps:,} random A0 steps, seed {config.seed}{early}"
            ),
        )
        render_map(
            grid,
            out / "walk.png",
            trail=result.trail,
            poses=[result.trail[-1]],
            title=f"{grid.name}: random walk over "
            f"{'TF macros' if config.walk == 'tf' else 'A0'}, {result.steps:,} steps, seed {config.seed} "
            f"(pose every {config.pose_every} steps)",
        )
    return summary


def _config_dict(config: ExploreConfig) -> dict[str, Any]:
    d = asdict(config)
    d.pop("gng")  # written separately as "params"
    return d


# -- many runs in parallel ---------------------------------------------------------------


def _explore_task(task: dict[str, Any], report: Callable[[Any], None]) -> dict[str, Any]:
    """One run of ``run_many`` (a ``runner.run_agents`` task): ``report`` gets its
    ``ExploreProgress``."""
    return run_explore(
        task["map_spec"],
        task["load_options"],
        task["config"],
        task["out_dir"],
        report,
        task["figure"],
    )


def run_many(
    map_spec: str,
    load_options: dict[str, Any],
    config: ExploreConfig,
    out_dir: str | Path,
    runs: int,
    workers: int | None = None,
    progress: ProgressFn | None = None,
    figure: bool = True,
) -> dict[str, Any]:
    """``runs`` independent explorations (seeds ``config.seed + k``) into ``out_dir/run-XX``.

    ``workers`` processes (default: all cores, at most ``runs``). Writes and returns
    ``summary.json``'s content.
    """
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    workers = min(runs, workers or cores or 1)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    _load(map_spec, load_options)  # fail here, once, on a bad map
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    width = max(2, len(str(runs - 1)))
    dirs = [out / f"run-{k:0{width}d}" for k in range(runs)]
    configs = [replace(config, seed=config.seed + k) for k in range(runs)]
    tasks = [
        {
            "map_spec": map_spec,
            "load_options": load_options,
            "config": configs[k],
            "out_dir": str(dirs[k]),
            "figure": figure,
        }
        for k in range(runs)
    ]
    summaries = run_agents(_explore_task, tasks, workers=workers, progress=progress)
    done = [s for s in summaries if s is not None]
    doc = {
        "format": SUMMARY_FORMAT,
        "format_version": 1,
        "code_version": soda.__version__,
        "map": done[0]["map"],
        "runs": runs,
        "workers": workers,
        "seeds": [c.seed for c in configs],
        "steps_requested": config.steps,
        "stop_after": config.stop_after,
        "params": asdict(config.gng),
        "dirs": [d.name for d in dirs],
        "units": _stats([s["units"] for s in done]),
        "edges": _stats([s["edges"] for s in done]),
        "steps": _stats([s["steps"] for s in done]),
        "units_added": _stats([s["units_added"] for s in done]),
        "units_deleted": _stats([s["units_deleted"] for s in done]),
        "quantisation_error": _stats([s["quantisation_error"] for s in done]),
        "coverage_error": _stats([s["coverage_error"] for s in done]),
        "wall_s": _stats([s["wall_s"] for s in done]),
        "stopped_early": [s["stopped_early"] for s in done],
        "definitions": {
            "per_run": "the value of each run, in seed order",
            "mean": "arithmetic mean over runs",
            "std": "sample standard deviation over runs (ddof = 1; 0 for one run)",
            "sem": "std / sqrt(runs)",
            **DEFINITIONS,
        },
    }
    (out / "summary.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def _stats(values: list[float]) -> dict[str, Any]:
    a = np.asarray(values, dtype=np.float64)
    std = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return {
        "per_run": values,
        "mean": float(a.mean()),
        "std": std,
        "sem": std / math.sqrt(a.size),
        "min": float(a.min()),
        "max": float(a.max()),
    }


# -- figures over runs ------------------------------------------------------------------------


def plot_unit_history(
    groups: dict[str, list[str | Path]],
    out_path: str | Path,
    title: str | None = None,
    log_steps: bool = True,
) -> Path:
    """Units against steps for every run of every group (label -> run folders or
    ``explore.json`` paths), one colour per group, the group's mean count in the legend;
    steps on a log axis by default (early growth and long equilibria in one picture)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 3.6), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    colours = ("#1f4e8c", "#c0392b", "#27864a", "#8e44ad", "#d68910")
    for (label, runs), colour in zip(groups.items(), colours, strict=False):
        finals = []
        for run in runs:
            p = Path(run)
            doc = json.loads((p / "explore.json" if p.is_dir() else p).read_text())
            h = doc["history"]
            ax.plot(np.asarray(h["step"]) / 1e3, h["units"], color=colour, lw=0.8, alpha=0.6)
            finals.append(doc["units"])
        sd = np.std(finals, ddof=1) if len(finals) > 1 else 0.0
        ax.plot(
            [],
            [],
            color=colour,
            label=f"{label}: {len(finals)} runs, final units {np.mean(finals):.1f} ± {sd:.1f} (sd)",
        )
    if log_steps:
        ax.set_xscale("log")
    ax.set_xlabel("steps (thousands)" + (", log scale" if log_steps else ""))
    ax.set_ylabel("GNG units")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
