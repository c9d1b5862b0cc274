"""What the Chapter-6 navigation experiments (E6.1 T-Maze, E6.2 ablation, E6.3 ACES) share.

- **Feature sets**: ``gngs`` Homeostatic-GNGs per experiment, GNG ``k`` trained by the
  thesis's exploration (``soda.learn.explore``: a uniformly random A0 walk, every scan
  trained on, thesis parameters) from the seed ``gng_seed(seed, k)`` and cached as
  ``OUT/gngs/gng-K/gng.npz`` (``e5_common.provide_gng``), so a repeated run reuses them.
- **Agents**: one task per (route, condition, GNG, agent), seeded by
  ``runner.agent_seed(seed, route, condition, gng, agent)``, run by ``run_agent_task`` in
  its own folder ``OUT/agents/ROUTE/CONDITION/gK-aA/``: checkpoints every
  ``checkpoint_every`` episodes, at least ``checkpoint_s`` seconds apart
  (``NavigationAgent.save`` + the episode log), the final learned tables in ``final/`` and
  the agent's result in ``result.json``. Run again with the
  same arguments, a finished agent is read back and an unfinished one continues from its
  checkpoint (bit for bit the run it would have been).
- **Metrics**, one formula each (``DEFINITIONS``, copied into ``results.json``):

      final_mean_steps   = mean over agents of (mean primitive steps of its last 50 episodes)
      final_sem_steps    = sd / sqrt(agents) of those per-agent means (ddof = 1)
      success_rate_last_100 = successful / all of the last 100 episodes of every agent
      abstract_actions_per_success = mean A1/TF actions over the successful episodes among
                           the last 100 of every agent (pooled; Fig. 6.7); null for A0
      transition_entropy_bits = mean over agents of its transition entropy over the whole
                           run (``navigation.transition_entropy``, Sec. 6.2)
      visited_states     = mean over agents of the states in its navigation Q-table (Sec. 6.4)
      learning curve     = per agent the trailing moving average (window ``smooth``) of
                           primitive steps per episode; mean over agents +- sem band

  (windows are clipped to the episodes run when a scale runs fewer).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import textwrap
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_common import mean_sd_sem, moving_average, provide_gng, rounded, welch
from soda.experiments.runner import agent_seed, run_agents
from soda.learn.action_stats import STAT_DEFINITIONS
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import (
    CONDITION_A0,
    CONDITION_A1,
    CONDITION_A1_ORACLE,
    ENTROPY_PARTS,
    EPISODE_DEFINITIONS,
    EpisodeLog,
    EpisodeTrace,
    NavParams,
    entropy_decomposition,
    transition_entropy,
)
from soda.learn.trajectory_following import TFParams

CONDITION_LABELS = {
    "A0": "A0 (primitive actions)",
    "A1": "A1 (TF + HC)",
    "TF": "TF only (no HC)",
    "A1-oracle": "A1 with the sampling climber (oracle HC)",
    "A2": "A2 (options over A1, Sec. 7.2.2)",
    "A2/A0": "A2, options re-learned over A0",
}
CONDITION_COLOURS = {
    "A0": "#c0392b",
    "A1": "#1f5fbf",
    "TF": "#27ae60",
    "A1-oracle": "#8e44ad",
    "A2": "#e67e22",
    "A2/A0": "#7f8c8d",
}
HC_STOP_LABELS = {"signed": "net progress (signed mean delta f)", "abs": "eq. 3.12 mean |delta f|"}
"""How the HC step of A1 stops (``HCParams.stop``); shown in the summary rows."""

DEFINITIONS = {
    "final_mean_steps": "mean over agents of the mean primitive steps of its last 50 "
    "episodes (fewer if fewer were run)",
    "final_sem_steps": "sample sd (ddof 1) / sqrt(agents) of those per-agent means",
    "success_rate_last_100": "successful / all episodes among the last 100 of every agent",
    "abstract_actions_per_success": "mean number of A1/TF actions over the successful episodes "
    "among the last 100 of every agent, pooled (Fig. 6.7); null for A0",
    "abstract_actions_per_success_sem": "sd / sqrt(agents) of the per-agent means of the same",
    "transition_entropy_bits": "mean over agents of the mean over its (s, a) pairs of the "
    "entropy in bits of the empirical P(s'|s,a), counted over the whole run (Sec. 6.2)",
    "visited_states": "mean over agents of the number of states in its navigation Q-table",
    "hc_stop": "A1 rows: the k-Markov test ending the HC step: net progress (signed mean "
    "delta f over c_w steps < c_stop, the default) or eq. 3.12 as printed (mean |delta f|)",
    "transition_entropy_winner_bits": "as transition_entropy_bits with s' seen as its winner "
    "alone (stall and compass dropped)",
    "entropy_decomposition": "mean over agents of the transition entropy with s' seen as its "
    "winner, as (stall, winner), and whole; plug-in and Miller-Madow-corrected "
    "((m - 1) / (2 N ln 2) bits added per (s, a) pair with m outcomes seen in N decisions)",
    **{k: f"mean over agents of its {k}: {v}" for k, v in STAT_DEFINITIONS.items()},
    "learning_curve": "per agent the trailing moving average (window smooth) of primitive "
    "steps per episode; mean over agents, band +- one standard error across agents",
    "p_final_steps": "Welch two-sided t-test of the per-agent final means against those of the "
    "other condition(s) on the same route",
    **{f"episode.{k}": v for k, v in EPISODE_DEFINITIONS.items()},
}


@dataclass(frozen=True)
class NavExperimentConfig:
    """One navigation experiment (defaults: E6.1's set-up, Sec. 6.1)."""

    experiment: str = "E6.1"
    map_name: str = "tmaze"
    routes: tuple[tuple[str, str], ...] = (("top_left", "bottom"),)
    """(start, goal) names in the map's meta (Fig. 6.1, 6.8)."""
    conditions: tuple[str, ...] = ("A0", "A1")
    gngs: int = 3
    """Feature sets (Sec. 6.1: 3; Sec. 6.2, 6.3: 10)."""
    agents: int = 3
    """Agents per GNG and condition (Sec. 6.1: 3; Sec. 6.2, 6.3: 5)."""
    episodes: int = 1000
    """Episodes per agent (Sec. 6.1: 1000; 6.2: 5000; 6.3: 3000)."""
    gng_steps: int = 500_000
    """Exploration steps per GNG (Sec. 4.2: 500,000 in the T-Maze)."""
    walk: str | None = None
    """The exploration's walk (``ExploreConfig.walk``); None: the map's (``map_walk``: TF
    macros on aces4, Sec. 4.3; A0 elsewhere, Sec. 4.2)."""
    max_steps: int | None = None
    """Time-out in primitive steps; None: the map's ``timeout_steps`` (ACES 30,000, Sec. 6.3),
    else the thesis's 10,000 (Sec. 6.1), as ``soda.sim.env.resolve_task`` reads them."""
    checkpoint_every: int = 100
    """Episodes between two checkpoints of an agent (plumbing)."""
    checkpoint_s: float = 30.0
    """And at least this many seconds of the agent's wall time between two checkpoints
    (plumbing): a checkpoint of a TF agent at full scale costs about 0.6 s, against 2-3 s
    for its 250 episodes (docs/benchmarks.md, "E6.2 at the thesis's size"). An interrupted
    agent loses at most this long and ``checkpoint_every`` episodes of work; its results
    do not depend on where it stopped."""
    record_last: int = 3
    """The last this-many episodes of every A1/TF agent are recorded (poses, decisions)."""
    record_last_a0: int = 1
    """The same for A0 agents (their episodes are long)."""
    record_successes: bool = False
    """Also keep the trace of every successful episode of an A1/TF agent (``soda experiment
    a2 --record-successes``: an abstraction built early has few successful episodes, and
    the last ``record_last`` may hold none)."""
    smooth: int = 10
    """Window of the learning curves' moving average, episodes (display)."""
    final_window: int = 50
    success_window: int = 100
    nav: NavParams = field(default_factory=NavParams)
    tf: TFParams = field(default_factory=TFParams)
    hc: HCParams = field(default_factory=HCParams)

    def timeout(self) -> int:
        from soda.sim.env import resolve_task
        from soda.sim.mapio import load_map

        return resolve_task(load_map(self.map_name), max_steps=self.max_steps).max_steps

    def explore_walk(self) -> str:
        from soda.learn.explore import map_walk
        from soda.sim.mapio import load_map

        return self.walk if self.walk is not None else map_walk(load_map(self.map_name))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["timeout"] = self.timeout()
        d["walk"] = self.explore_walk()
        return d


def route_name(route: Sequence[str]) -> str:
    return f"{route[0]}->{route[1]}"


def _route_dir(route: Sequence[str]) -> str:
    return f"{route[0]}-to-{route[1]}"


def gng_seed(seed: int, k: int) -> int:
    """Seed of the experiment's GNG ``k``."""
    return int(np.random.SeedSequence([int(seed), 0x6E6, int(k)]).generate_state(1)[0])


# --------------------------------------------------------------------------------------------
# GNGs (tasks for the runner)
# --------------------------------------------------------------------------------------------


def gng_task(task: dict[str, Any], report: Callable[[int], None]) -> dict[str, Any]:
    """Train (or read back from the cache) one GNG; runs in a worker."""
    path, prov = provide_gng(
        Path(task["dir"]),
        steps=task["steps"],
        seed=task["seed"],
        map_name=task["map"],
        walk=task.get("walk", "a0"),
    )
    report(1)
    return {"path": str(path), **prov}


def provide_gngs(
    cfg: NavExperimentConfig,
    out: Path,
    seed: int,
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
) -> list[dict[str, Any]]:
    tasks = [
        {
            "dir": str(out / "gngs" / f"gng-{k}"),
            "steps": cfg.gng_steps,
            "seed": gng_seed(seed, k),
            "map": cfg.map_name,
            "walk": cfg.explore_walk(),
        }
        for k in range(cfg.gngs)
    ]
    return run_agents(gng_task, tasks, workers=workers, backend=backend, address=address)


# --------------------------------------------------------------------------------------------
# One agent (runs in a worker)
# --------------------------------------------------------------------------------------------


def _task_signature(task: dict[str, Any]) -> dict[str, Any]:
    """What an agent's results depend on: a saved run is reused only if this matches.

    The learners' parameters go through their dataclasses (a field added later with its
    default keeps old runs valid); A0 agents do not depend on the options' parameters, TF
    agents not on HC's. The number of episodes is not part of it: a finished agent asked
    for more episodes continues from where it ended (episode ``e`` of a run does not depend
    on how many follow it), so a reduced-scale run can be resumed to full scale.
    ``record_successes`` is, when on: a run saved without it holds too few traces.
    """
    keys = ("map", "start", "goal", "max_steps", "condition", "seed", "gng_sha1")
    sig: dict[str, Any] = {k: task[k] for k in keys}
    sig["nav"] = asdict(NavParams(**task["nav"]))
    if task["condition"] != CONDITION_A0:
        sig["tf"] = asdict(TFParams(**task["tf"]))
    if task["condition"] in (CONDITION_A1, CONDITION_A1_ORACLE):
        sig["hc"] = asdict(HCParams(**task["hc"]))
    if task.get("record_successes"):  # a run saved without them lacks their traces
        sig["record_successes"] = True
    return rounded(sig)


def _same_run(saved: Any, sig: dict[str, Any]) -> bool:
    if not isinstance(saved, dict):
        return False
    try:
        return _task_signature({"tf": {}, "hc": {}, **saved}) == sig
    except (KeyError, TypeError, ValueError):
        return False


def run_agent_task(task: dict[str, Any], report: Callable[[int], None]) -> dict[str, Any]:
    """Run one agent to ``task["episodes"]`` episodes, resuming from its checkpoint.

    Returns (and writes to ``DIR/result.json``) the per-episode log, the visited states,
    the transition entropy, the recorded traces and the timing.
    """
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.navigation import NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    folder = Path(task["dir"])
    result_file = folder / "result.json"
    sig = _task_signature(task)
    n = int(task["episodes"])
    done: dict[str, Any] | None = None
    if result_file.is_file():
        try:
            done = json.loads(result_file.read_text())
        except (OSError, ValueError):
            done = None
        if done is not None and not _same_run(done.get("signature"), sig):
            done = None
        if done is not None:
            _check_not_longer(folder, len(done["log"]["steps"]), n)
            if len(done["log"]["steps"]) == n:
                report(n)
                return done
    folder.mkdir(parents=True, exist_ok=True)
    grid = load_map(task["map"])
    nav_task = resolve_task(
        grid, start=task["start"], goal=task["goal"], max_steps=task["max_steps"]
    )
    percept = Percept(HomeostaticGNG.load(task["gng"]))
    agent = NavigationAgent(
        grid,
        nav_task,
        percept,
        task["condition"],
        task["seed"],
        NavParams(**task["nav"]),
        TFParams(**task["tf"]),
        HCParams(**task["hc"]),
    )
    log = EpisodeLog()
    traces: dict[int, EpisodeTrace] = {}
    ckpt = folder / "checkpoint"
    wall_before = 0.0
    if done is not None and (folder / "final" / "agent.json").is_file():
        # A finished agent asked for more episodes: continue from its final state.
        agent.restore(folder / "final")
        log = EpisodeLog.from_json(done["log"])
        traces = {int(k): EpisodeTrace.from_json(v) for k, v in done["traces"].items()}
        wall_before = float(done["wall_s"])
        report(len(log))
    elif (ckpt / "agent.json").is_file():
        extra = json.loads((ckpt / "run.json").read_text())
        if _same_run(extra.get("signature"), sig):
            _check_not_longer(folder, len(extra["log"]["steps"]), n)
            agent.restore(ckpt)
            log = EpisodeLog.from_json(extra["log"])
            traces = {int(k): EpisodeTrace.from_json(v) for k, v in extra["traces"].items()}
            wall_before = float(extra["wall_s"])
            report(len(log))
    record = set(range(n - int(task["record_last"]), n))
    successes = bool(task.get("record_successes", False))

    def kept(e: int) -> bool:
        return e in record or (successes and log.success[e])

    every = int(task["checkpoint_every"])
    min_s = float(task.get("checkpoint_s", 0.0))
    t0 = last_save = time.perf_counter()
    for e in range(len(log), n):
        ep = agent.run_episode(record=successes or e in record)
        log.append(ep)
        if ep.trace is not None and kept(e):
            traces[e] = ep.trace
        report(1)
        if (e + 1) % every == 0 and e + 1 < n and time.perf_counter() - last_save >= min_s:
            wall = wall_before + time.perf_counter() - t0
            agent.save(ckpt, extra={"run.json": _run_doc(sig, log, traces, wall)})
            last_save = time.perf_counter()
    wall = wall_before + time.perf_counter() - t0
    # Only the last record_last episodes of *this* length are kept, as in an unbroken run
    # (and, with record_successes, every successful one).
    traces = {k: v for k, v in traces.items() if kept(k)}
    agent.save(folder / "final")
    counts = agent.transition_counts()
    result = {
        "key": task["key"],
        "route": task["route"],
        "condition": task["condition"],
        "gng": task["gng_index"],
        "agent": task["agent_index"],
        "seed": task["seed"],
        "signature": sig,
        "log": log.to_json(),
        "visited_states": agent.n_states(),
        "transition_entropy_bits": agent.transition_entropy(),
        "transition_entropy_winner_bits": transition_entropy(counts, ENTROPY_PARTS["winner"]),
        "entropy_decomposition": entropy_decomposition(counts),
        "action_stats": agent.stats.summary(),
        "action_spread_groups": agent.stats.group_spreads(),
        "transition_pairs": len({(s, a) for s, a, _ in counts}),
        "primitive_steps": agent.clock,
        "options": 0 if agent.tf is None else len(agent.tf) + (len(agent.hc) if agent.hc else 0),
        "traces": {str(k): v.to_json() for k, v in traces.items()},
        "wall_s": wall,
    }
    result = rounded(result)
    result_file.write_text(json.dumps(result) + "\n")
    if ckpt.exists():
        shutil.rmtree(ckpt)
    return result


def _check_not_longer(folder: Path, have: int, asked: int) -> None:
    if have > asked:
        raise ValueError(
            f"{folder} already holds {have} episodes of this agent, more than the {asked} "
            "asked for: ask for at least that many (--episodes) or use another --out"
        )


def _run_doc(
    sig: dict[str, Any], log: EpisodeLog, traces: dict[int, EpisodeTrace], wall: float
) -> dict[str, Any]:
    return rounded(
        {
            "signature": sig,
            "log": log.to_json(),
            "traces": {str(k): v.to_json() for k, v in traces.items()},
            "wall_s": wall,
        }
    )


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


def agent_tasks(
    cfg: NavExperimentConfig, out: Path, seed: int, gngs: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """One task per (route, condition, GNG, agent), in that order."""
    tasks = []
    timeout = cfg.timeout()
    for r, route in enumerate(cfg.routes):
        for cond in cfg.conditions:
            for g, gng in enumerate(gngs):
                for a in range(cfg.agents):
                    last = cfg.record_last_a0 if cond == CONDITION_A0 else cfg.record_last
                    tasks.append(
                        {
                            "key": f"{route_name(route)}/{cond}/g{g}-a{a}",
                            "dir": str(out / "agents" / _route_dir(route) / cond / f"g{g}-a{a}"),
                            "route": route_name(route),
                            "route_index": r,
                            "map": cfg.map_name,
                            "start": route[0],
                            "goal": route[1],
                            "max_steps": timeout,
                            "condition": cond,
                            "gng_index": g,
                            "agent_index": a,
                            "seed": agent_seed(seed, r, cond, g, a),
                            "gng": gng["path"],
                            "gng_sha1": gng["sha1"],
                            "episodes": cfg.episodes,
                            "record_last": min(last, cfg.episodes),
                            "record_successes": cfg.record_successes and cond != CONDITION_A0,
                            "checkpoint_every": cfg.checkpoint_every,
                            "checkpoint_s": cfg.checkpoint_s,
                            "nav": asdict(cfg.nav),
                            "tf": asdict(cfg.tf),
                            "hc": asdict(cfg.hc),
                            # A0 agents run their time-outs early on: submit them first.
                            "cost": cfg.episodes * (3.0 if cond == CONDITION_A0 else 1.0),
                            "units": cfg.episodes,
                        }
                    )
    return tasks


def run_navigation_experiment(
    cfg: NavExperimentConfig,
    out: Path,
    *,
    seed: int = 0,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    """GNGs, then every agent (resuming), then the per-episode CSV and the summary rows.

    ``progress`` (optional) has ``start(total_episodes)`` and ``advance(n)``. Returns
    ``{"gngs", "agents" (results in task order), "summary", "tests", "wall_s"}``.
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    gngs = provide_gngs(cfg, out, seed, workers=workers, backend=backend, address=address)
    tasks = agent_tasks(cfg, out, seed, gngs)
    if progress is not None:
        progress.start(sum(t["episodes"] for t in tasks))
    results = run_agents(
        run_agent_task,
        tasks,
        workers=workers,
        backend=backend,
        address=address,
        progress=(lambda k, n: progress.advance(n)) if progress is not None else None,
    )
    write_episode_csv(out / "episodes.csv", results)
    summary, tests = summarise(cfg, results)
    return {
        "gngs": [
            {k: v for k, v in g.items() if k != "explore_summary"}
            | {"explore_summary": g.get("explore_summary")}
            for g in gngs
        ],
        "agents": results,
        "summary": summary,
        "tests": tests,
        "wall_s": time.perf_counter() - t0,
    }


def results_header(
    fmt: str,
    experiment: str,
    cfg: NavExperimentConfig,
    run: dict[str, Any],
    *,
    seed: int,
    workers: int,
    backend: str,
    scale: str | None,
) -> dict[str, Any]:
    """The first keys of every E6 ``results.json``: what ran, how, and its summary rows."""
    return {
        "format": fmt,
        "format_version": 1,
        "experiment": experiment,
        "scale": scale,
        "seed": seed,
        "workers": workers,
        "backend": backend,
        "config": cfg.to_dict(),
        "gngs": run["gngs"],
        "summary": run["summary"],
        "tests": run["tests"],
    }


def write_episode_csv(path: Path, results: list[dict[str, Any]]) -> Path:
    """One row per (agent, episode): route, condition, gng, agent, episode, steps,
    decisions, reward, success, stalls."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "route",
                "condition",
                "gng",
                "agent",
                "episode",
                "steps",
                "decisions",
                "reward",
                "success",
                "stalls",
            ]
        )
        for r in results:
            lg = r["log"]
            for e in range(len(lg["steps"])):
                w.writerow(
                    [
                        r["route"],
                        r["condition"],
                        r["gng"],
                        r["agent"],
                        e,
                        lg["steps"][e],
                        lg["decisions"][e],
                        lg["reward"][e],
                        int(lg["success"][e]),
                        lg["stalls"][e],
                    ]
                )
    return path


def group(results: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Agents' results by (route, condition), in task order."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in results:
        out.setdefault((r["route"], r["condition"]), []).append(r)
    return out


def summarise(
    cfg: NavExperimentConfig, results: list[dict[str, Any]]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The ``summary`` rows (one per route x condition) and Welch tests between conditions."""
    rows = []
    finals: dict[tuple[str, str], np.ndarray] = {}
    for (route, cond), agents in group(results).items():
        steps = [np.asarray(a["log"]["steps"], dtype=np.float64) for a in agents]
        n_ep = min(len(s) for s in steps)
        fw = min(cfg.final_window, n_ep)
        sw = min(cfg.success_window, n_ep)
        final = np.array([s[-fw:].mean() for s in steps])
        finals[(route, cond)] = final
        m, _, sem = mean_sd_sem(final)
        succ = np.concatenate([np.asarray(a["log"]["success"][-sw:], bool) for a in agents])
        abstract = sem_abstract = None
        if cond != CONDITION_A0:
            per_agent = []
            pooled = []
            for a in agents:
                ok = np.asarray(a["log"]["success"][-sw:], bool)
                dec = np.asarray(a["log"]["decisions"][-sw:], dtype=np.float64)[ok]
                pooled.extend(dec.tolist())
                if dec.size:
                    per_agent.append(dec.mean())
            abstract = float(np.mean(pooled)) if pooled else None
            sem_abstract = mean_sd_sem(per_agent)[2] if len(per_agent) > 1 else None
        ent = [
            a["transition_entropy_bits"] for a in agents if a["transition_entropy_bits"] is not None
        ]
        rows.append(
            {
                "route": route,
                "condition": cond,
                "agents": len(agents),
                "episodes": n_ep,
                "final_mean_steps": m,
                "final_sem_steps": sem,
                "success_rate_last_100": float(succ.mean()),
                "abstract_actions_per_success": abstract,
                "abstract_actions_per_success_sem": sem_abstract,
                "transition_entropy_bits": float(np.mean(ent)) if ent else None,
                "visited_states": float(np.mean([a["visited_states"] for a in agents])),
                "transition_entropy_winner_bits": _mean_of(
                    agents, "transition_entropy_winner_bits"
                ),
                "entropy_decomposition": _mean_decomposition(agents),
                **{k: _mean_of(agents, "action_stats", k) for k in STAT_DEFINITIONS},
                "hc_stop": _hc_stop_label(cfg, cond),
                "first_success_episode_median": _median_first_success(agents),
                "primitive_steps_total": int(sum(a["primitive_steps"] for a in agents)),
                "agent_wall_s_total": float(sum(a["wall_s"] for a in agents)),
            }
        )
    tests = []
    routes = list(dict.fromkeys(r for r, _ in finals))
    for route in routes:
        conds = [c for r, c in finals if r == route]
        for i, c1 in enumerate(conds):
            for c2 in conds[i + 1 :]:
                with warnings.catch_warnings():  # scipy warns on near-constant samples
                    warnings.filterwarnings("ignore", "Precision loss", RuntimeWarning)
                    t, p = welch(finals[(route, c1)], finals[(route, c2)])
                tests.append({"route": route, "a": c1, "b": c2, "welch_t": t, "p_final_steps": p})
    return rows, tests


def _hc_stop_label(cfg: NavExperimentConfig, cond: str) -> str | None:
    """How the HC step of the condition's actions stops (None without one)."""
    if cond == CONDITION_A1:
        stall = ", may stop on a stall" if cfg.hc.stop_when_stalled else ", never on a stall"
        return HC_STOP_LABELS[cfg.hc.stop] + stall
    if cond == CONDITION_A1_ORACLE:
        return "sampling climber (oracle): every sampled delta <= 0"
    return None


def _mean_of(agents: list[dict[str, Any]], *keys: str) -> float | None:
    """Mean over agents of ``agent[k0][k1]...``, skipping agents where it is missing or None
    (A0 agents have no action statistics)."""
    vals = []
    for a in agents:
        v: Any = a
        for k in keys:
            v = v.get(k) if isinstance(v, dict) else None
        if v is not None and math.isfinite(float(v)):
            vals.append(float(v))
    return float(np.mean(vals)) if vals else None


def _mean_decomposition(agents: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    return {
        part: {
            est: _mean_of(agents, "entropy_decomposition", part, est)
            for est in ("plugin", "miller_madow")
        }
        for part in ENTROPY_PARTS
    }


def _median_first_success(agents: list[dict[str, Any]]) -> float | None:
    firsts = []
    for a in agents:
        ok = np.flatnonzero(np.asarray(a["log"]["success"], bool))
        firsts.append(float(ok[0]) if ok.size else math.inf)
    med = float(np.median(firsts))
    return med if math.isfinite(med) else None


# --------------------------------------------------------------------------------------------
# Figures (matplotlib imported lazily)
# --------------------------------------------------------------------------------------------


def _figure(w: float, h: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def learning_curve(agents: list[dict[str, Any]], smooth: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, sem) over agents of the moving average of primitive steps per episode."""
    n = min(len(a["log"]["steps"]) for a in agents)
    curves = np.array([moving_average(a["log"]["steps"][:n], smooth) for a in agents])
    mean = curves.mean(axis=0)
    sem = (
        curves.std(axis=0, ddof=1) / math.sqrt(len(agents))
        if len(agents) > 1
        else np.zeros_like(mean)
    )
    return mean, sem


def plot_learning_curves(
    results: list[dict[str, Any]],
    path: Path,
    *,
    smooth: int,
    title: str,
    timeout: int,
    min_path: dict[str, int] | None = None,
    ncols: int = 3,
) -> Path:
    """One panel per route: mean primitive steps per episode over agents, +- sem band."""
    groups = group(results)
    routes = list(dict.fromkeys(r for r, _ in groups))
    nc = min(ncols, len(routes))
    nr = math.ceil(len(routes) / nc)
    pw = 4.6 if nc > 1 else 6.4  # inches per panel
    fig = _figure(pw * nc, 3.4 * nr + 0.6)
    for k, route in enumerate(routes):
        ax = fig.add_subplot(nr, nc, k + 1)
        for (r, cond), agents in groups.items():
            if r != route:
                continue
            mean, sem = learning_curve(agents, smooth)
            x = np.arange(1, mean.size + 1)
            colour = CONDITION_COLOURS.get(cond, None)
            ax.plot(
                x,
                mean,
                color=colour,
                lw=1.2,
                label=f"{CONDITION_LABELS.get(cond, cond)}, n = {len(agents)}",
            )
            ax.fill_between(x, mean - sem, mean + sem, color=colour, alpha=0.25, lw=0)
        ax.axhline(timeout, color="#888", lw=0.6, ls=":")
        if min_path and route in min_path:
            ax.axhline(min_path[route], color="#444", lw=0.6, ls="--")
        ax.set_title(route, fontsize=9)
        ax.set_xlabel("episode")
        ax.set_ylabel("primitive steps per episode")
        ax.set_ylim(0, timeout * 1.05)
        ax.legend(fontsize=7, loc="best")
    note = (
        f"mean over agents of the {smooth}-episode moving average, band +- 1 s.e.; "
        "dotted: time-out, dashed: shortest-path estimate"
    )
    width = int(13 * pw * nc)  # characters that fit the figure's width at 9 pt
    fig.suptitle(textwrap.fill(title, width) + "\n" + textwrap.fill(note, width), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def pick_trace(
    agents: list[dict[str, Any]],
) -> tuple[dict[str, Any], EpisodeTrace, int, bool] | None:
    """A representative recorded episode of these agents: among the recorded *successful*
    episodes the one with the median number of decisions (ties: fewer steps); with none
    successful, the recorded episode that came closest... by the fewest steps left (the
    last recorded one). Returns (agent result, trace, episode index, success)."""
    cands = []
    for a in agents:
        for k, tr in a.get("traces", {}).items():
            e = int(k)
            ok = bool(a["log"]["success"][e])
            cands.append((not ok, a["log"]["decisions"][e], a["log"]["steps"][e], e, a, tr))
    if not cands:
        return None
    good = [c for c in cands if not c[0]]
    if good:
        good.sort(key=lambda c: (c[1], c[2]))
        c = good[(len(good) - 1) // 2]
    else:
        c = sorted(cands, key=lambda c: (c[2], c[1]))[0]
    return c[4], EpisodeTrace.from_json(c[5]), c[3], not c[0]


def plot_trace(
    grid: Any,
    trace: EpisodeTrace,
    path: Path,
    *,
    goal: Sequence[float],
    goal_radius: float,
    title: str,
) -> Path:
    """Fig. 6.3: the map, the primitive path (thin line) and a triangle, pointing along the
    heading, at the pose where each decision began, labelled with its winner's id."""
    from matplotlib.patches import Circle

    from soda.sim.render import map_image

    xmin, xmax, ymin, ymax = grid.extent
    w, h = xmax - xmin, ymax - ymin
    s = 9.0 / max(w, h)
    fig = _figure(max(w * s, 4.0) + 0.8, max(h * s, 3.0) + 1.0)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(map_image(grid), origin="lower", extent=grid.extent, interpolation="antialiased")
    P = trace.poses
    ax.plot(P[:, 0], P[:, 1], color="#1f6fd1", lw=0.7, label="primitive (A0) steps")
    ax.add_patch(Circle(tuple(goal), goal_radius, fill=False, edgecolor="red", lw=1.4))
    ax.plot(*P[0, :2], "o", color="green", ms=6, label="start")
    D = P[trace.decision_steps]
    size = max(0.12, 0.018 * max(w, h))
    font = 6 if len(D) > 30 else 7
    for k, (x, y, th) in enumerate(D):
        tri = np.array([[size * 1.6, 0.0], [-size, size * 0.9], [-size, -size * 0.9]])
        c, sn = math.cos(th), math.sin(th)
        pts = tri @ np.array([[c, sn], [-sn, c]]) + [x, y]
        ax.fill(
            pts[:, 0],
            pts[:, 1],
            color="#ff9900",
            ec="#7a4f00",
            lw=0.6,
            label="start of an abstract action" if k == 0 else None,
        )
        if len(D) <= 60:
            ax.annotate(
                str(int(trace.decision_winners[k])),
                (x, y),
                xytext=(3, 3),
                textcoords="offset points",
                fontsize=font,
                color="#5a3500",
            )
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(textwrap.fill(title, int(13 * (max(w * s, 4.0) + 0.8))), fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def plot_decision_prototypes(
    gng: Any, unit_ids: Sequence[int], path: Path, *, title: str, max_range: float = 8.0
) -> Path:
    """Fig. 6.4: the prototype (egocentric: robot at the bottom centre heading up, beam 0 to
    the right) of each distinctive state's unit, in the order traversed."""
    ids = [int(u) for u in unit_ids][:60]
    n = max(1, len(ids))
    nc = min(10, n)
    nr = math.ceil(n / nc)
    fig = _figure(1.5 * nc + 0.4, 1.0 * nr + 0.8)
    phi = np.arange(gng.dim) * (math.pi / (gng.dim - 1))
    for k, uid in enumerate(ids):
        ax = fig.add_subplot(nr, nc, k + 1)
        r = np.clip(gng.weight(uid), 0.0, max_range)
        x, y = r * np.cos(phi), r * np.sin(phi)
        ax.fill(np.r_[0.0, x, 0.0], np.r_[0.0, y, 0.0], color="#cfe0f3")
        ax.plot(x, y, color="#1f4e8c", lw=0.7)
        ax.plot([0], [0], "^", color="#333", ms=3)
        ax.set_xlim(-max_range, max_range)
        ax.set_ylim(0, max_range)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{k + 1}: unit {uid}", fontsize=7)
    fig.suptitle(textwrap.fill(title, int(13 * (1.5 * nc + 0.4))), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def thesis_vs_ours(rows: list[dict[str, Any]], route: str, cond: str) -> dict[str, Any] | None:
    for r in rows:
        if r["route"] == route and r["condition"] == cond:
            return r
    return None
