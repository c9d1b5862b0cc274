"""Experiment A2 (beyond the thesis, Sec. 7.2.2, Fig. 7.1): places, paths and gateways
learned on top of A1, and navigation over them, against A1 (and optionally A0).

Protocol (each step's choices stated; nothing here is the thesis's beyond Sec. 6.1's
navigation set-up):

1. **A1 phase** (``phase1``, the E6 runner ``e6_common.run_navigation_experiment``): per GNG,
   ``agents`` A1 agents learn the route for ``phase1.episodes`` episodes with Sec. 6.1's
   protocol; their last ``phase1.record_last`` episodes are recorded (with
   ``--record-successes``, every successful one too).
2. **Abstraction** (``soda.learn.places``): per GNG, from the recorded *successful*
   episodes of all its A1 agents (one feature set, so one set of distinctive states):
   the k-means split, the gateways, path segments and places. A GNG whose agents recorded
   no successful episode uses their recorded time-outs instead (``from_timeouts`` in
   ``results.json``; ``places.traces_of``).
3. **Phase 2**, ``episodes`` more episodes from each A1 agent's state at the end of phase 1
   (its snapshot ``OUT/a2/snapshots/KEY``):
   - ``A1``: the A1 agent goes on learning (the E6 runner resumes it to ``phase1.episodes +
     episodes``; its phase-2 episodes are the rows' data);
   - ``A2``: an ``A2Agent`` (``soda.learn.a2``) over a copy of the same A1 agent (its TF
     and HC options as phase 1 left them, still learning), A2 learners fresh;
   - ``A0`` (optional): primitive agents for ``phase1.episodes + episodes`` episodes, the
     last ``episodes`` reported (no phase 1 to build on).

Metrics: the E6 rows (``e6_common.summarise``) over the phase-2 episodes of every agent,
``abstract_actions_per_success`` = A2 actions (A2 rows) or A1 actions (A1 rows) per
successful episode among the last 100; plus for A2 rows ``a1_actions_per_success`` (the A1
actions inside the A2 actions), and for every row ``episodes_to_90`` = the median over agents
of the first episode, counted from the start of phase 1 (A2 agents inherit phase 1's
episodes), after which the success rate over the trailing ``success_window_90`` episodes is
at least 0.9 (null if never).

Figures: ``fig7_1_places.png`` (Fig. 7.1's style: the map, each path segment's traversals,
each place's distinctive states where decisions began in them, the gateways as stars where
runs began or ended, labelled with their unit), ``fig7_2_learning_curves.png`` (phase 2).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_common import rounded, write_json
from soda.experiments.e6_common import (
    CONDITION_COLOURS,
    DEFINITIONS,
    NavExperimentConfig,
    _figure,
    agent_tasks,
    plot_learning_curves,
    route_name,
    run_agent_task,
    run_navigation_experiment,
    summarise,
)
from soda.experiments.runner import run_agents
from soda.learn.a2 import A2Params
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import CONDITION_A0, CONDITION_A1, NavParams
from soda.learn.places import NODES, node_json, node_name
from soda.learn.trajectory_following import TFParams

RESULTS_FORMAT = "soda-a2-places"
CONDITION_A2 = "A2"
CONDITION_COLOURS_A2 = {**CONDITION_COLOURS, CONDITION_A2: "#e67e22"}

THESIS = {
    "claim": "an A2 layer of places, paths and gateways would reduce the T-Maze task's "
    "diameter from ten actions to three (to the junction, turn, to the goal) and make large "
    "environments such as ACES quick to learn (Sec. 7.2.2, Fig. 7.1; Sec. 6.4)",
    "a2_actions_tmaze_predicted": 3,
    "a1_actions_per_success_fig_6_7": 23,
    "a1_actions_trace_fig_6_3": 10,
}

MUST_SHOW_RULES = {
    "a2_third_of_a1": "A2's abstract_actions_per_success <= A1's / 3 (T-Maze, quick scale)",
    "a2_five_or_fewer": "A2's abstract_actions_per_success <= 5 (T-Maze, full scale)",
    "a2_sooner_to_90": "A2's episodes_to_90 < A1's (aces4)",
}

A2_DEFINITIONS = {
    **DEFINITIONS,
    "abstract_actions_per_success": "mean number of abstract actions (A2 actions for A2, A1 "
    "actions for A1) over the successful episodes among the last 100 of every agent's phase 2, "
    "pooled; null for A0",
    "a1_actions_per_success": "A2 rows: mean A1 actions inside the A2 actions of the same episodes",
    "episodes_to_90": "median over agents of the first episode (counted from the start of phase "
    "1; A2 agents inherit their A1 agent's phase 1) after which the success rate over the "
    "trailing success_window_90 episodes is >= 0.9; null if never (or not for every agent)",
    "phase1_episodes": "A1 episodes before the abstraction is built (A2 and A1 rows share them)",
}


@dataclass(frozen=True)
class A2ExperimentConfig:
    """The A2 experiment (module docstring)."""

    phase1: NavExperimentConfig
    episodes: int = 100
    """Phase-2 episodes per agent."""
    a0: bool = False
    """Also run A0 agents (``phase1.episodes + episodes`` episodes)."""
    a2: A2Params = field(default_factory=A2Params)
    success_window_90: int = 20
    """Trailing window of ``episodes_to_90`` (episodes)."""
    record_last: int = 3
    """Recorded last phase-2 episodes per A2 agent."""
    log_lengths: bool = False
    """k-means on ln(tau) instead of tau (``places.kmeans_split``)."""
    moving_lengths: bool = False
    """k-means on the moving steps m instead of tau (``places.build_abstraction``)."""
    nodes: str = "winner"
    """What names a distinctive state: ``"winner"`` or ``"state"`` (the navigation state
    without its stall bit; ``places`` module docstring, "Nodes")."""

    def __post_init__(self) -> None:
        if self.nodes not in NODES:
            raise ValueError(f"nodes must be one of {NODES}, got {self.nodes!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["phase1"] = self.phase1.to_dict()
        return d


def _phase1(experiment: str, map_name: str, route: tuple[str, str], **kw: Any) -> Any:
    return NavExperimentConfig(
        experiment=experiment, map_name=map_name, routes=(route,), conditions=(CONDITION_A1,), **kw
    )


SCALES: dict[str, dict[str, A2ExperimentConfig]] = {
    "tmaze": {
        "full": A2ExperimentConfig(
            _phase1(
                "A2",
                "tmaze",
                ("top_left", "bottom"),
                gngs=3,
                agents=3,
                episodes=1000,
                gng_steps=500_000,
                record_last=50,
                smooth=20,
            ),
            episodes=300,
        ),
        "quick": A2ExperimentConfig(
            _phase1(
                "A2",
                "tmaze",
                ("top_left", "bottom"),
                gngs=1,
                agents=2,
                episodes=250,
                gng_steps=500_000,
                record_last=50,
                smooth=10,
                checkpoint_every=50,
            ),
            episodes=60,
        ),
        "tiny": A2ExperimentConfig(
            _phase1(
                "A2",
                "tmaze",
                ("top_left", "bottom"),
                gngs=1,
                agents=1,
                episodes=4,
                gng_steps=20_000,
                max_steps=1500,
                record_last=4,
                smooth=2,
                checkpoint_every=2,
            ),
            episodes=2,
            record_last=1,
            success_window_90=2,
        ),
    },
    "aces4": {
        "full": A2ExperimentConfig(
            _phase1(
                "A2",
                "aces4",
                ("start", "goal"),
                gngs=10,
                agents=5,
                episodes=3000,
                gng_steps=5_000_000,
                record_last=50,
                smooth=50,
                record_last_a0=0,
            ),
            episodes=1000,
        ),
        "quick": A2ExperimentConfig(
            _phase1(
                "A2",
                "aces4",
                ("start", "goal"),
                gngs=1,
                agents=1,
                episodes=10,
                gng_steps=500_000,
                record_last=10,
                smooth=3,
                checkpoint_every=5,
                record_last_a0=0,
            ),
            episodes=10,
            success_window_90=5,
        ),
        "tiny": A2ExperimentConfig(
            _phase1(
                "A2",
                "aces4",
                ("start", "goal"),
                gngs=1,
                agents=1,
                episodes=2,
                gng_steps=20_000,
                max_steps=1000,
                record_last=2,
                smooth=2,
                checkpoint_every=2,
                record_last_a0=0,
            ),
            episodes=1,
            record_last=1,
            success_window_90=1,
        ),
    },
}
"""Per map: ``full`` the thesis's E6.1 / E6.3 sizes for phase 1; ``quick`` the smallest run
that records successful A1 episodes here (T-Maze: a 500,000-step GNG and 250 A1 episodes;
with E6.1's former quick 100,000-step GNG and 150 episodes no recorded episode reached the
goal); ``tiny`` the smoke tests'."""


# --------------------------------------------------------------------------------------------
# One A2 agent (runs in a worker)
# --------------------------------------------------------------------------------------------


def _abstraction_of(task: dict[str, Any]) -> tuple[Any, list[Any], list[bool]]:
    """The abstraction of a task's GNG, and the traces and success flags it was built from."""
    from soda.learn.places import traces_of

    results = [json.loads(Path(p).read_text()) for p in task["trace_sources"]]
    traces, ok = traces_of(results, failed_if_none=True)
    ab = _build(
        traces,
        ok,
        task,
        log_lengths=task["log_lengths"],
        moving_lengths=task["moving_lengths"],
        nodes=task.get("nodes", "winner"),
    )
    return ab, traces, ok


def _build(
    traces: list[Any],
    ok: list[bool],
    route: dict[str, Any],
    *,
    log_lengths: bool,
    moving_lengths: bool,
    nodes: str,
) -> Any:
    """``places.build_abstraction`` of the experiment's options; state nodes are read with
    the coding of the route's task (``route``: an agent task's ``map``, ``start``, ``goal``,
    ``max_steps``)."""
    from soda.learn.navigation import StateCoding
    from soda.learn.places import build_abstraction
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    coding = None
    if nodes == "state":
        grid = load_map(route["map"])
        task = resolve_task(
            grid, start=route["start"], goal=route["goal"], max_steps=route["max_steps"]
        )
        coding = StateCoding.of(task, grid)
    return build_abstraction(
        traces, ok, log_lengths=log_lengths, moving_lengths=moving_lengths, coding=coding
    )


def _a2_signature(task: dict[str, Any]) -> dict[str, Any]:
    """What an A2 agent's result depends on (a saved one is read back only if it matches)."""
    keys = (
        "map",
        "start",
        "goal",
        "max_steps",
        "seed",
        "a1_seed",
        "gng_sha1",
        "nav",
        "tf",
        "hc",
        "a2",
        "record_last",
        "trace_sources",
        "log_lengths",
        "moving_lengths",
    )
    sig = {k: task[k] for k in keys}
    if task.get("record_successes"):  # the abstraction was built from more traces
        sig["record_successes"] = True
    if task.get("nodes", "winner") != "winner":
        sig["nodes"] = task["nodes"]
    return rounded(sig)


def run_a2_task(task: dict[str, Any], report: Callable[[int], None]) -> dict[str, Any]:
    """One A2 agent over a copy of its A1 agent's phase-1 snapshot, ``task["episodes"]``
    episodes; writes and returns ``DIR/result.json``. Not resumable (re-run: from scratch)."""
    from soda.learn.a2 import A2Agent
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.navigation import EpisodeLog, NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    folder = Path(task["dir"])
    n = int(task["episodes"])
    done = folder / "result.json"
    if done.is_file():
        prev = json.loads(done.read_text())
        if prev.get("task") == _a2_signature(task) and len(prev["log"]["steps"]) == n:
            report(n)
            return prev
    folder.mkdir(parents=True, exist_ok=True)
    grid = load_map(task["map"])
    nav_task = resolve_task(
        grid, start=task["start"], goal=task["goal"], max_steps=task["max_steps"]
    )
    percept = Percept(HomeostaticGNG.load(task["gng"]))
    nav = NavigationAgent(
        grid,
        nav_task,
        percept,
        CONDITION_A1,
        task["a1_seed"],
        NavParams(**task["nav"]),
        TFParams(**task["tf"]),
        HCParams(**task["hc"]),
    )
    nav.restore(task["snapshot"])
    ab, sources, ok = _abstraction_of(task)
    params = A2Params(
        fail_reward=task["a2"]["fail_reward"],
        max_a1=task["a2"]["max_a1"],
        nav=NavParams(**task["a2"]["nav"]),
        path_options=task["a2"]["path_options"],
        bootstrap=task["a2"].get("bootstrap", False),
    )
    agent = A2Agent(nav, ab, task["seed"], params)
    seeded = agent.bootstrap(sources, ok) if params.bootstrap else {}
    log = EpisodeLog()
    a1_decisions: list[int] = []
    traces = {}
    t0 = time.perf_counter()
    for e in range(n):
        ep = agent.run_episode(record=e >= n - int(task["record_last"]))
        log.append(ep)
        a1_decisions.append(ep.a1_decisions)
        if ep.trace is not None:
            traces[str(e)] = ep.trace.to_json()
        report(1)
    result = {
        "key": task["key"],
        "task": _a2_signature(task),
        "route": task["route"],
        "condition": CONDITION_A2,
        "gng": task["gng_index"],
        "agent": task["agent_index"],
        "seed": task["seed"],
        "log": log.to_json(),
        "a1_decisions": a1_decisions,
        "visited_states": agent.learner.n_states(),
        "transition_entropy_bits": None,
        "transition_entropy_winner_bits": None,
        "entropy_decomposition": {},
        "action_stats": nav.stats.summary(),
        "primitive_steps": agent.clock,
        "n_options": len(agent.options),
        "n_labels": agent.n_labels,
        "bootstrap": seeded,
        "option_outcomes": {f"{k}/{st}": n for (k, st), n in sorted(agent.outcomes.items())},
        "traces": traces,
        "wall_s": time.perf_counter() - t0,
    }
    result = rounded(result)
    (folder / "result.json").write_text(json.dumps(result) + "\n")
    return result


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


def run_a2_experiment(
    cfg: A2ExperimentConfig,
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
    """Phase 1, the abstraction, phase 2 (module docstring); writes ``results.json``, the
    figures and ``abstraction-gK.json``; returns the results."""
    from soda.learn.places import traces_of
    from soda.sim.mapio import load_map

    t0 = time.perf_counter()
    out = Path(out_dir)
    p1 = cfg.phase1
    n1, n2 = p1.episodes, cfg.episodes
    run1 = run_navigation_experiment(
        p1, out, seed=seed, workers=workers, backend=backend, address=address
    )
    tasks1 = agent_tasks(p1, out, seed, run1["gngs"])
    by_key = {r["key"]: r for r in run1["agents"]}
    abstractions: dict[int, Any] = {}
    traces_by_gng: dict[int, list[Any]] = {}
    abstraction_docs = []
    for g in range(p1.gngs):
        results = [r for r in run1["agents"] if r["gng"] == g]
        traces, ok = traces_of(results, failed_if_none=True)
        doc: dict[str, Any] = {
            "gng": g,
            "traces": len(traces),
            "successful_traces": sum(ok),
            "from_timeouts": bool(traces) and not any(ok),
        }
        if traces:
            route = next(t for t in tasks1 if t["gng_index"] == g)
            ab = _build(
                traces,
                ok,
                route,
                log_lengths=cfg.log_lengths,
                moving_lengths=cfg.moving_lengths,
                nodes=cfg.nodes,
            )
            abstractions[g] = ab
            traces_by_gng[g] = traces
            doc |= ab.summary()
            doc["gateway_events"] = ab.gateway_events()
        abstraction_docs.append(doc)
        write_json(out / f"abstraction-g{g}.json", doc)
    # Phase 2 starts from every A1 agent's state at the end of phase 1 (``DIR/final``): the
    # A1 agents go on in their own folders (a copy of phase 1's), phase 1's stays as it was.
    a2_tasks, a1_tasks = [], []
    for t in tasks1:
        name = t["key"].replace("/", "_").replace(">", "")
        a1dir = out / "a2" / "agents" / name
        if not (a1dir / "result.json").is_file():
            if a1dir.exists():
                shutil.rmtree(a1dir)
            shutil.copytree(Path(t["dir"]) / "final", a1dir / "final")
            shutil.copy2(Path(t["dir"]) / "result.json", a1dir / "result.json")
        a1_tasks.append(
            t | {"dir": str(a1dir), "episodes": n1 + n2, "units": n2, "cost": float(n2)}
        )
        if t["gng_index"] in abstractions:
            key = t["key"].replace(f"/{CONDITION_A1}/", f"/{CONDITION_A2}/")
            a2_tasks.append(
                t
                | {
                    "key": key,
                    "dir": str(out / "a2" / "agents" / key.replace("/", "_").replace(">", "")),
                    "a1_seed": t["seed"],
                    "seed": int(np.random.SeedSequence([t["seed"], 0xA2]).generate_state(1)[0]),
                    "snapshot": str(Path(t["dir"]) / "final"),
                    "trace_sources": [
                        str(Path(x["dir"]) / "result.json")
                        for x in tasks1
                        if x["gng_index"] == t["gng_index"]
                    ],
                    "episodes": n2,
                    "record_last": min(cfg.record_last, n2),
                    "a2": asdict(cfg.a2),
                    "log_lengths": cfg.log_lengths,
                    "moving_lengths": cfg.moving_lengths,
                    "nodes": cfg.nodes,
                    "units": n2,
                    "cost": float(n2),
                }
            )
    a0_tasks = []
    if cfg.a0:
        p0 = replace(p1, conditions=(CONDITION_A0,), episodes=n1 + n2)
        a0_tasks = agent_tasks(p0, out, seed, run1["gngs"])
    if progress is not None:
        progress.start(sum(t["units"] for t in a1_tasks + a2_tasks + a0_tasks))
    adv = (lambda k, n: progress.advance(n)) if progress is not None else None
    res_a2 = run_agents(
        run_a2_task, a2_tasks, workers=workers, backend=backend, address=address, progress=adv
    )
    res_a1 = run_agents(
        run_agent_task,
        a1_tasks + a0_tasks,
        workers=workers,
        backend=backend,
        address=address,
        progress=adv,
    )
    phase2 = [_phase2_part(r, n2) for r in res_a1] + res_a2
    p2cfg = replace(p1, episodes=n2)
    summary, tests = summarise(p2cfg, phase2)
    full_logs = {r["key"]: r["log"]["success"] for r in res_a1}
    for t in a2_tasks:
        ra2 = next(r for r in res_a2 if r["key"] == t["key"])
        base = by_key[t["key"].replace(f"/{CONDITION_A2}/", f"/{CONDITION_A1}/")]
        full_logs[t["key"]] = base["log"]["success"][:n1] + ra2["log"]["success"]
    for row in summary:
        agents = [r for r in phase2 if r["condition"] == row["condition"]]
        row["phase1_episodes"] = 0 if row["condition"] == CONDITION_A0 else n1
        row["episodes_to_90"] = _median_to_90(
            [full_logs[a["key"]] for a in agents], cfg.success_window_90
        )
        row["a1_actions_per_success"] = (
            _a1_per_success(agents, p1.success_window) if row["condition"] == CONDITION_A2 else None
        )
    shown = must_show(p1.map_name, scale, summary)
    if p1.map_name == "tmaze":
        grid = load_map(p1.map_name)
        shown["junction_gateways"] = {
            str(g): junction_gateways(ab, grid) for g, ab in abstractions.items()
        }
    results: dict[str, Any] = {
        "format": RESULTS_FORMAT,
        "format_version": 1,
        "experiment": f"A2 places, paths and gateways over A1 (Sec. 7.2.2), {p1.map_name}",
        "scale": scale,
        "seed": seed,
        "workers": workers,
        "backend": backend,
        "config": cfg.to_dict(),
        "gngs": run1["gngs"],
        "summary": summary,
        "tests": tests,
        "must_show": shown,
        "must_show_rules": MUST_SHOW_RULES,
        "thesis": THESIS,
        "definitions": A2_DEFINITIONS,
        "abstraction": abstraction_docs,
        "phase1_summary": run1["summary"],
        "figures": [],
    }
    if figures:
        results["figures"] = make_figures(
            cfg,
            abstractions,
            traces_by_gng,
            {d["gng"]: d["successful_traces"] for d in abstraction_docs},
            phase2,
            out,
        )
    results["wall_s"] = time.perf_counter() - t0
    write_json(out / "results.json", results)
    return results


def _phase2_part(r: dict[str, Any], n2: int) -> dict[str, Any]:
    """An A1/A0 agent's result with its log cut to the last ``n2`` episodes."""
    return r | {"log": {k: v[-n2:] for k, v in r["log"].items()}}


def first_to_90(success: list[bool], window: int) -> int | None:
    """The first episode (1-based count) after which the trailing ``window`` episodes'
    success rate is >= 0.9; None if never."""
    s = np.asarray(success, np.float64)
    if s.size < window:
        return None
    rate = np.convolve(s, np.ones(window), "valid") / window
    hit = np.flatnonzero(rate >= 0.9 - 1e-12)
    return int(hit[0] + window) if hit.size else None


def _median_to_90(logs: list[list[bool]], window: int) -> float | None:
    firsts = [first_to_90(s, window) for s in logs]
    if not firsts or any(f is None for f in firsts):
        return None
    return float(np.median(firsts))


def _a1_per_success(agents: list[dict[str, Any]], window: int) -> float | None:
    pooled = []
    for a in agents:
        ok = np.asarray(a["log"]["success"][-window:], bool)
        pooled.extend(np.asarray(a["a1_decisions"][-window:], np.float64)[ok].tolist())
    return float(np.mean(pooled)) if pooled else None


def junction_gateways(ab: Any, grid: Any, margin: float = 0.5) -> dict[str, Any]:
    """The T-Maze's gateways entering and leaving the junction, judged from the map's geometry.

    The junction ``J`` is the square where the top corridor and the stem cross: centred on the
    map's ``targets.junction``, half-sides half the stem's and the top corridor's widths
    (``corridor_widths_m``). A gateway *enters* the junction if a run ends in it within
    ``margin`` m of ``J`` having begun outside ``J``; it *leaves* it if a run begins in it
    within ``margin`` of ``J`` and ends outside ``J``. ``holds`` says both exist; with
    aliased units (a winner seen all along a corridor) nearly every unit can be a gateway,
    so ``gateways`` and ``gateways_not_at_junction`` say how selective that is.
    """
    meta = grid.meta
    cx, cy = meta["targets"]["junction"][:2]
    hx = 0.5 * float(meta["corridor_widths_m"]["stem"])
    hy = 0.5 * float(meta["corridor_widths_m"]["top"])

    def inside(p: Any, m: float) -> bool:
        return abs(p[0] - cx) <= hx + m and abs(p[1] - cy) <= hy + m

    entering, leaving = set(), set()
    for ev in ab.gateway_events():
        if inside(ev["pose"], margin) and not inside(ev["other_pose"], 0.0):
            (entering if ev["role"] == "end" else leaving).add(ev["node"])
    return {
        "junction_m": [cx - hx, cx + hx, cy - hy, cy + hy],
        "margin_m": margin,
        "entering": [node_json(v) for v in sorted(entering)],
        "leaving": [node_json(v) for v in sorted(leaving)],
        "holds": bool(entering) and bool(leaving),
        "gateways": len(ab.gateways),
        "gateways_not_at_junction": len(set(ab.gateways) - entering - leaving),
    }


def must_show(map_name: str, scale: str | None, summary: list[dict[str, Any]]) -> dict[str, Any]:
    rows = {r["condition"]: r for r in summary}
    a1, a2 = rows.get(CONDITION_A1), rows.get(CONDITION_A2)
    out: dict[str, Any] = {}
    if a1 is None or a2 is None:
        out["a2_ran"] = False
        return out
    n1, n2 = a1["abstract_actions_per_success"], a2["abstract_actions_per_success"]
    out["A1_actions_per_success"] = n1
    out["A2_actions_per_success"] = n2
    if map_name == "tmaze":
        out["a2_third_of_a1"] = n1 is not None and n2 is not None and n2 <= n1 / 3
        if scale == "full":
            out["a2_five_or_fewer"] = n2 is not None and n2 <= 5
    else:
        e1, e2 = a1["episodes_to_90"], a2["episodes_to_90"]
        out["a2_sooner_to_90"] = e2 is not None and (e1 is None or e2 < e1)
    return out


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------

_PALETTE = ["#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]


def plot_places(grid: Any, ab: Any, traces: list[Any], path: Path, *, title: str) -> Path:
    """Fig. 7.1's style: path segments as the primitive paths of their runs (one colour per
    segment), place states as dots where decisions began in them (one colour per place),
    gateways as stars where runs began (filled) or ended (hollow), labelled with their unit."""
    from soda.learn.places import PLACE
    from soda.sim.render import map_image

    xmin, xmax, ymin, ymax = grid.extent
    w, h = xmax - xmin, ymax - ymin
    s = 9.0 / max(w, h)
    fig = _figure(max(w * s, 4.0) + 0.8, max(h * s, 3.0) + 1.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(map_image(grid), origin="lower", extent=grid.extent, interpolation="antialiased")
    seg_of = {(p.start, p.end): p.id for p in ab.paths}
    for run in ab.runs:
        first = ab.instances[run.instances[0]]
        P = traces[first.episode].poses
        s0 = int(traces[first.episode].decision_steps[first.index])
        s1 = s0 + sum(ab.instances[k].length for k in run.instances)
        seg = seg_of.get((run.start, run.end), 0)
        ax.plot(
            P[s0 : s1 + 1, 0],
            P[s0 : s1 + 1, 1],
            color=_PALETTE[seg % len(_PALETTE)],
            lw=1.4,
            alpha=0.8,
        )
    for q in ab.places:
        col = "#444" if len(ab.places) == 1 else _PALETTE[(q.id + 3) % len(_PALETTE)]
        for wv in q.states:
            for x, y, _ in ab.poses.get(wv, []):
                ax.plot(x, y, ".", color=col, ms=3, alpha=0.6)
    labelled = set()
    for ev in ab.gateway_events():
        x, y, _ = ev["pose"]
        filled = ev["role"] == "begin"
        ax.plot(x, y, "*", ms=11, mec="#b00", mfc="#f33" if filled else "none", mew=1.0)
        if ev["node"] not in labelled:
            labelled.add(ev["node"])
            ax.annotate(
                node_name(ev["node"]),
                (x, y),
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=7,
                color="#700",
            )
    n_place_states = sum(1 for v in ab.element_of.values() if v[0] == PLACE)
    what = "units" if ab.nodes == "winner" else "(heading, unit) states"
    if ab.coding is not None and ab.coding.bin is not None:
        what = "(heading, bin, unit) states"
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        title + f"\n{len(ab.gateways)} gateways, {len(ab.paths)} path segments, "
        f"{len(ab.places)} places ({n_place_states} {what} in places)",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def make_figures(
    cfg: A2ExperimentConfig,
    abstractions: dict[int, Any],
    traces: dict[int, list[Any]],
    ok: dict[int, int],
    phase2: list[dict[str, Any]],
    out: Path,
) -> list[str]:
    from soda.sim.mapio import load_map

    p1 = cfg.phase1
    grid = load_map(p1.map_name)
    figs = []
    if abstractions:
        g = min(abstractions)
        ab = abstractions[g]
        sp = ab.split
        figs.append(
            plot_places(
                grid,
                ab,
                traces[g],
                out / "fig7_1_places.png",
                title=f"A2 (Fig. 7.1): places, paths and gateways on {p1.map_name}, GNG {g}, "
                f"from {len(traces[g])} recorded A1 episodes ({ok[g]} successful); long = "
                f"{'m (moving steps)' if ab.lengths == 'moving' else 'tau'} > {sp.threshold:.0f} steps (k-means centres {sp.short_centre:.0f} / "
                f"{sp.long_centre:.0f})",
            ).name
        )
    figs.append(
        plot_learning_curves(
            phase2,
            out / "fig7_2_learning_curves.png",
            smooth=p1.smooth,
            title=f"A2 vs A1, {route_name(p1.routes[0])}: phase 2 ({cfg.episodes} episodes after "
            f"{p1.episodes} A1 episodes)",
            timeout=p1.timeout(),
        ).name
    )
    return figs
