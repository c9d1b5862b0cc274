"""Experiment E6.1 (Sec. 6.1, Fig. 6.2-6.4): T-Maze navigation over A1 vs A0.

For each of the six ordered pairs of the T-Maze targets top-left, top-right and bottom
(Fig. 6.1), ``agents`` agents per GNG and condition learn to drive from the start target
to the goal target (``soda.learn.navigation``: Sarsa(lambda) over ``<stall, compass,
winner>``, reward 0 / -1 / -6, ``alpha 0.1, gamma 1, lambda 0.9``, epsilon 0.1 -> 0.01 with
a half-life of 100,000 primitive steps, time-out 10,000 primitive steps, goal radius 0.5
m), for ``episodes`` episodes, with the options untrained at the start and learning
alongside. Thesis: 3 GNGs x 3 agents x 1000 episodes per route and condition.

Figures:

- ``fig6_2_learning_curves.png``: primitive steps per episode, mean over agents of the
  moving average, +- one standard error across agents, A1 vs A0, one panel per route;
- ``fig6_3_trace.png``: a recorded late top-left -> bottom A1 episode on the map (the
  successful one with the median number of A1 actions among the recorded last episodes),
  a triangle where each A1 action began, labelled with its winner;
- ``fig6_4_prototypes.png``: the prototypes of those winners (the distinctive states), in
  the order traversed.

``must_show`` (rules in ``MUST_SHOW_RULES``): A1 converged and A0 did not, per route; the
learned route's A1 actions per successful episode (thesis: 10 in the trace of Fig. 6.3, 23
on average in Fig. 6.7).
"""

from __future__ import annotations

import time
from dataclasses import replace
from itertools import permutations
from pathlib import Path
from typing import Any

from soda.experiments.e5_common import write_json
from soda.experiments.e6_common import (
    DEFINITIONS,
    HC_STOP_LABELS,
    NavExperimentConfig,
    group,
    pick_trace,
    plot_decision_prototypes,
    plot_learning_curves,
    plot_trace,
    results_header,
    route_name,
    run_navigation_experiment,
)

RESULTS_FORMAT = "soda-e6.1-tmaze"
TARGETS = ("top_left", "top_right", "bottom")
ROUTES = tuple(permutations(TARGETS, 2))
"""The six start -> goal pairs of Fig. 6.2."""
TRACE_ROUTE = ("top_left", "bottom")
"""The route of Fig. 6.3-6.4."""

SCALES: dict[str, NavExperimentConfig] = {
    "full": NavExperimentConfig(
        experiment="E6.1",
        routes=ROUTES,
        conditions=("A0", "A1"),
        gngs=3,
        agents=3,
        episodes=1000,
        gng_steps=500_000,
        smooth=20,
    ),
    "quick": NavExperimentConfig(
        experiment="E6.1",
        routes=(TRACE_ROUTE,),
        conditions=("A0", "A1"),
        gngs=1,
        agents=5,
        episodes=400,
        gng_steps=500_000,
        smooth=20,
        checkpoint_every=50,
    ),
    "tiny": NavExperimentConfig(
        experiment="E6.1",
        routes=(TRACE_ROUTE,),
        conditions=("A0", "A1"),
        gngs=1,
        agents=1,
        episodes=3,
        gng_steps=20_000,
        max_steps=300,
        smooth=2,
        checkpoint_every=2,
        record_last=1,
    ),
}
"""``full``: the thesis's size (Sec. 6.1); ``quick``: top-left -> bottom only, one
thesis-sized GNG (500,000 steps) and 5 agents x 400 episodes per condition at the thesis's
time-out, about 5 minutes on two quiet cores: A1 learns this route after 0.7-4.9 M of its
primitive steps (episodes 130-630, mostly set by the GNG), so fewer episodes or a shorter
time-out cannot show ``a1_beats_a0``; it holds at seeds 0, 2 and (p = 0.0500) 3, not at 1
(docs/reproduction.md, issue 11); ``tiny``: the smoke tests' (time-out 300)."""

MUST_SHOW_RULES = {
    "converged": "success_rate_last_100 >= 0.9 and final_mean_steps <= 0.25 x time-out",
    "a1_beats_a0": "A1's final_mean_steps below A0's with Welch p < 0.05",
    "order_ten_actions": "A1's abstract_actions_per_success between 3 and 40 (thesis: 10 in "
    "the trace of Fig. 6.3, 23 on average over the last 100 episodes, Fig. 6.7)",
}

THESIS = {
    "claim": "A1 agents converge within 1000 episodes (often much sooner) on every route, A0 "
    "agents do not converge within 1000 episodes (Sec. 6.1, Fig. 6.2)",
    "learned_route_a1_actions": 10,
    "minimum_primitive_path": 300,
    "a1_actions_per_success_fig_6_7": 23,
    "visited_states_tmaze": "500-600 (Sec. 6.4)",
    "trace_winners_fig_6_3": [8, 39, 40, 14, 0, 4, 65, 7, 30, 62],
}


def with_routes(
    cfg: NavExperimentConfig, routes: list[tuple[str, str]] | None
) -> NavExperimentConfig:
    return cfg if not routes else replace(cfg, routes=tuple(routes))


def run_tmaze_experiment(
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
    """Run E6.1 into ``out_dir``: ``results.json``, ``episodes.csv``, the figures."""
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
    summary = run["summary"]
    results: dict[str, Any] = {
        **results_header(
            RESULTS_FORMAT,
            "E6.1 T-Maze navigation, A1 vs A0 (thesis Sec. 6.1, Fig. 6.2-6.4)",
            cfg,
            run,
            seed=seed,
            workers=workers,
            backend=backend,
            scale=scale,
        ),
        "must_show": must_show(cfg, summary, run["tests"]),
        "must_show_rules": MUST_SHOW_RULES,
        "thesis": THESIS,
        "definitions": DEFINITIONS,
        "agents": [_agent_row(a) for a in run["agents"]],
        "figures": [],
    }
    if figures:
        results["figures"], results["trace"] = make_figures(cfg, run, out)
    results["wall_s"] = time.perf_counter() - t0
    write_json(out / "results.json", results)
    return results


def _agent_row(a: dict[str, Any]) -> dict[str, Any]:
    keys = (
        "key",
        "route",
        "condition",
        "gng",
        "agent",
        "seed",
        "visited_states",
        "transition_entropy_bits",
        "transition_pairs",
        "primitive_steps",
        "options",
        "wall_s",
    )
    return {k: a[k] for k in keys}


def must_show(
    cfg: NavExperimentConfig, summary: list[dict[str, Any]], tests: list[dict[str, Any]]
) -> dict[str, Any]:
    timeout = cfg.timeout()
    out: dict[str, Any] = {}
    for row in summary:
        conv = row["success_rate_last_100"] >= 0.9 and row["final_mean_steps"] <= 0.25 * timeout
        out.setdefault(row["route"], {})[f"{row['condition']}_converged"] = bool(conv)
        if row["condition"] == "A1":
            n = row["abstract_actions_per_success"]
            out[row["route"]]["A1_actions_per_success"] = n
            out[row["route"]]["order_ten_actions"] = n is not None and 3 <= n <= 40
    for t in tests:
        if {t["a"], t["b"]} == {"A0", "A1"}:
            rows = {r["condition"]: r for r in summary if r["route"] == t["route"]}
            better = rows["A1"]["final_mean_steps"] < rows["A0"]["final_mean_steps"]
            out[t["route"]]["a1_beats_a0"] = bool(better and t["p_final_steps"] < 0.05)
            out[t["route"]]["p_final_steps"] = t["p_final_steps"]
    routes = [r for r in out if "A1_converged" in out[r] and "A0_converged" in out[r]]
    out["holds_on_routes"] = [
        r for r in routes if out[r]["A1_converged"] and not out[r]["A0_converged"]
    ]
    out["holds_everywhere"] = bool(routes) and len(out["holds_on_routes"]) == len(routes)
    return out


def make_figures(
    cfg: NavExperimentConfig, run: dict[str, Any], out: Path
) -> tuple[list[str], dict[str, Any] | None]:
    from soda.learn.gng import HomeostaticGNG
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    grid = load_map(cfg.map_name)
    est = grid.meta.get("path_estimates") or {}
    min_path = {
        route_name(r): int(est[f"{r[0]}->{r[1]}"]["primitive_actions"])
        for r in cfg.routes
        if f"{r[0]}->{r[1]}" in est
    }
    figs = [
        plot_learning_curves(
            run["agents"],
            out / "fig6_2_learning_curves.png",
            smooth=cfg.smooth,
            title=f"E6.1 (Fig. 6.2): T-Maze learning, {cfg.gngs} GNGs x {cfg.agents} agents "
            f"per condition; A1's HC stop: {HC_STOP_LABELS[cfg.hc.stop]}",
            timeout=cfg.timeout(),
            min_path=min_path,
        ).name
    ]
    trace_doc = None
    route = route_name(TRACE_ROUTE) if TRACE_ROUTE in cfg.routes else route_name(cfg.routes[0])
    a1 = group(run["agents"]).get((route, "A1"))
    picked = pick_trace(a1) if a1 else None
    if picked is not None:
        agent, trace, episode, ok = picked
        task = resolve_task(grid, start=route.split("->")[0], goal=route.split("->")[1])
        n = len(trace.decision_steps)
        state = "successful" if ok else "NOT successful (no recorded episode reached the goal)"
        figs.append(
            plot_trace(
                grid,
                trace,
                out / "fig6_3_trace.png",
                goal=task.goal,
                goal_radius=task.goal_radius,
                title=f"E6.1 (Fig. 6.3): {route}, A1 agent {agent['key']}, episode {episode + 1}: "
                f"{state}, {n} A1 actions, {len(trace.poses) - 1} primitive steps; triangles: "
                f"where each A1 action began (label: winner)",
            ).name
        )
        gng = HomeostaticGNG.load(run["gngs"][agent["gng"]]["path"])
        figs.append(
            plot_decision_prototypes(
                gng,
                trace.decision_winners.tolist(),
                out / "fig6_4_prototypes.png",
                title=f"E6.1 (Fig. 6.4): prototypes of the {n} distinctive states of Fig. 6.3, "
                f"in the order traversed (egocentric: robot at the bottom, heading up)",
            ).name
        )
        trace_doc = {
            "agent": agent["key"],
            "episode": episode,
            "successful": ok,
            "a1_actions": n,
            "primitive_steps": len(trace.poses) - 1,
            "winners": trace.decision_winners.tolist(),
            "actions": trace.decision_actions.tolist(),
        }
    return figs, trace_doc
