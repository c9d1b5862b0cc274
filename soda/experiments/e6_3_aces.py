"""Experiment E6.3 (Sec. 6.3, Fig. 6.9): navigation on the ACES-like floor, A1 vs A0.

The aces4 map (``maps/aces4.yaml``, 40 m x 35 m, drawn by the project after Fig. 4.4),
from the centre-right intersection to the lower-left corner (Fig. 6.8; the map's task
``start`` -> ``goal``), time-out 30,000 primitive steps, state ``<stall, compass, x-bin,
y-bin, winner>`` with 10 m bins (Sec. 6.3), everything else as E6.1; thesis: 10 GNGs x 5
agents x 3000 episodes per condition.

**Exploration** as the thesis's (Sec. 4.3): the GNGs are trained on a random walk over TF
macros (``soda.learn.explore``; the map's ``explore_walk: tf``, thesis GNG parameters) for ``gng_steps``
steps (full: 5,000,000; quick: 500,000) from the map's first start pose. **Decision:** the
macros are open-loop (Table 3.1), not TF policies learned during the walk (the thesis
learned and discarded those). Until 2026-12-16 this experiment used the primitive A0 walk,
which reached 11-15 % of the floor's 1 m bins in 500,000 steps; ``results.json`` records
each GNG's exploration summary and its walk.

Figures: ``fig6_9_learning_curves.png`` (primitive steps per episode, mean +- sem),
``fig6_9b_visited_states.png`` (states in each agent's Q-table; thesis 4000-5000).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_common import write_json
from soda.experiments.e6_1_tmaze import _agent_row
from soda.experiments.e6_common import (
    CONDITION_COLOURS,
    DEFINITIONS,
    NavExperimentConfig,
    _figure,
    group,
    plot_learning_curves,
    results_header,
    route_name,
    run_navigation_experiment,
)

RESULTS_FORMAT = "soda-e6.3-aces"
ROUTE = ("start", "goal")

SCALES: dict[str, NavExperimentConfig] = {
    "full": NavExperimentConfig(
        experiment="E6.3",
        map_name="aces4",
        routes=(ROUTE,),
        conditions=("A0", "A1"),
        gngs=10,
        agents=5,
        episodes=3000,
        gng_steps=5_000_000,
        smooth=50,
        checkpoint_every=100,
        record_last_a0=0,
    ),
    "quick": NavExperimentConfig(
        experiment="E6.3",
        map_name="aces4",
        routes=(ROUTE,),
        conditions=("A0", "A1"),
        gngs=1,
        agents=2,
        episodes=10,
        gng_steps=500_000,
        smooth=3,
        checkpoint_every=5,
        record_last_a0=0,
    ),
    "tiny": NavExperimentConfig(
        experiment="E6.3",
        map_name="aces4",
        routes=(ROUTE,),
        conditions=("A0", "A1"),
        gngs=1,
        agents=1,
        episodes=2,
        gng_steps=20_000,
        max_steps=300,
        smooth=1,
        checkpoint_every=1,
        record_last=1,
        record_last_a0=0,
    ),
}

THESIS = {
    "claim": "A1 agents learn the task, A0 agents do not within the 30,000-step time-out "
    "(Sec. 6.3, Fig. 6.9); minimum path about 1200 primitive actions",
    "visited_states": "4000-5000 (Sec. 6.4)",
    "exploration": "5,000,000 steps of a random walk over TF options (Sec. 4.3)",
}


def run_aces_experiment(
    cfg: NavExperimentConfig,
    out_dir: str | Path,
    *,
    seed: int = 0,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    scale: str | None = None,
    progress: Any = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Run E6.3 into ``out_dir``: ``results.json``, ``episodes.csv``, the figures."""
    out = Path(out_dir)
    t0 = time.perf_counter()
    run = run_navigation_experiment(
        cfg,
        out,
        seed=seed,
        workers=workers,
        backend=backend,
        address=address,
        progress=progress,
    )
    timeout = cfg.timeout()
    ms: dict[str, Any] = {}
    for row in run["summary"]:
        learned = row["success_rate_last_100"] >= 0.9 and row["final_mean_steps"] <= 0.25 * timeout
        ms[f"{row['condition']}_learned"] = bool(learned)
        ms[f"{row['condition']}_visited_states"] = row["visited_states"]
        ms[f"{row['condition']}_success_rate_last_100"] = row["success_rate_last_100"]
    ms["holds"] = bool(ms.get("A1_learned")) and not ms.get("A0_learned", True)
    results: dict[str, Any] = {
        **results_header(
            RESULTS_FORMAT,
            "E6.3 ACES-like floor navigation, A1 vs A0 (thesis Sec. 6.3, Fig. 6.9)",
            cfg,
            run,
            seed=seed,
            workers=workers,
            backend=backend,
            scale=scale,
        ),
        "exploration": (
            "random walk over open-loop TF macros (Sec. 4.3)"
            if cfg.explore_walk() == "tf"
            else "primitive random walk over A0 (not the thesis's TF walk)"
        )
        + f"; {cfg.gng_steps} steps per GNG (soda.learn.explore)",
        "must_show": ms,
        "must_show_rules": {
            "learned": "success_rate_last_100 >= 0.9 and final_mean_steps <= 0.25 x time-out"
        },
        "thesis": THESIS,
        "definitions": DEFINITIONS,
        "agents": [_agent_row(a) for a in run["agents"]],
        "figures": [],
    }
    if figures:
        est = {}
        from soda.sim.mapio import load_map

        pe = (load_map(cfg.map_name).meta.get("path_estimates") or {}).get("start->goal")
        if pe:
            est[route_name(ROUTE)] = int(pe["primitive_actions"])
        figs = [
            plot_learning_curves(
                run["agents"],
                out / "fig6_9_learning_curves.png",
                smooth=cfg.smooth,
                title=f"E6.3 (Fig. 6.9): aces4, centre-right -> lower-left, {cfg.gngs} GNGs x "
                f"{cfg.agents} agents",
                timeout=timeout,
                min_path=est,
                ncols=1,
            ).name
        ]
        fig = _figure(4.4, 3.4)
        ax = fig.add_subplot(1, 1, 1)
        for k, ((_, cond), agents) in enumerate(group(run["agents"]).items()):
            v = [a["visited_states"] for a in agents]
            ax.scatter(
                np.full(len(v), k) + np.linspace(-0.15, 0.15, len(v)),
                v,
                color=CONDITION_COLOURS.get(cond),
                s=12,
                label=cond,
            )
            ax.hlines(np.mean(v), k - 0.3, k + 0.3, color="k", lw=1)
        ax.axhspan(4000, 5000, color="#ddd", zorder=0, label="thesis A1: 4000-5000")
        ax.set_xticks(range(len(group(run["agents"]))), [c for _, c in group(run["agents"])])
        ax.set_ylabel("visited states in the Q-table")
        ax.set_title("E6.3: visited states per agent (bar: mean)", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "fig6_9b_visited_states.png", dpi=110)
        figs.append("fig6_9b_visited_states.png")
        results["figures"] = figs
    results["wall_s"] = time.perf_counter() - t0
    write_json(out / "results.json", results)
    return results
