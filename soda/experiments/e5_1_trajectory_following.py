"""Experiment E5.1 (Sec. 5.1, Fig. 5.1-5.2, Table 5.1): learned TF options vs open-loop TF.

From a start at the closed end of each of the three T-Maze corridors, facing down it (the
map's ``starts`` top_left, top_right, bottom), the robot follows the forward trajectory
``TF_0j`` (progress action ``a_0 = [1, 0]``, corrective actions ``[1, +-0.1]``, eq. 3.7) with
``j`` the winner of the start scan, until the winner changes (eq. 3.5):

- **learned**: the option ``TF_0j`` (``soda.learn.trajectory_following``, Sarsa(lambda) on
  Top-3, ``alpha 0.1, gamma 1, lambda 0.9``, epsilon 1 -> 0.001 with half-life 400 steps,
  Q = 0), trained for ``episodes`` episodes (thesis: 2000); the last ``eval_last`` (100)
  episodes are the sample compared;
- **open_loop**: the TF macro, ``a_0`` repeated until the winner changes, ``open_loop_runs``
  (100) runs.

Every episode resets the robot to the exact start pose; the noise comes from the world's
running step counters, so no two episodes replay the same noise. With noise the start
winner ``j`` can differ between episodes; each episode runs the option of its own ``j``
(``TFOptions`` creates ``TF_0j`` lazily), as SODA would, and ``results.json`` counts them.

Measured per start and method (formulas in ``results.json["definitions"]``):

    length    = primitive steps of a run, the terminating step included (Fig. 5.2 top)
    spread    = mean over the pairs of runs of the distance between their end points, metres
                (Fig. 5.2 bottom: "average inter-point distance"); sem by jackknife
    p_value   = Welch's two-sided t-test of the learned lengths against the open-loop ones

Top-n convergence (Sec. 5.1: "adding more winners ... converge more slowly, but made no
significant difference in the converged behavior"): the learned option is trained with Top-3,
Top-4 and Top-5 states (each its own learner and world), and its learning curve of episode
length is compared; ``convergence_episode`` = the first episode ``e`` from which the trailing
moving average (window ``smooth``) stays within 10 % of the final mean (last ``eval_last``).

The thin shell: files, processes and figures live here, the maths in ``soda.learn``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_common import (
    STAT_DEFINITIONS,
    ProgressFn,
    condition_seed,
    counts,
    mean_sd_sem,
    moving_average,
    pairwise_spread,
    provide_gng,
    welch,
    write_json,
)
from soda.experiments.runner import run_agents
from soda.learn.trajectory_following import TFParams

RESULTS_FORMAT = "soda-e5.1-tf"
_EXPERIMENT_KEY = 51  # seeds: condition_seed(seed, 51, start index, method code, stream)
_OPEN_LOOP = 0  # method code of the macro; a learned option's code is its top_n


@dataclass(frozen=True)
class TFExperimentConfig:
    """E5.1 set-up; defaults are the thesis's (Sec. 5.1)."""

    episodes: int = 2000
    """Training episodes of each learned option per start (Sec. 5.1: 2000)."""
    eval_last: int = 100
    """Last learned episodes compared with the macro (Sec. 5.1: the last 100)."""
    open_loop_runs: int = 100
    """Runs of the open-loop macro per start (Sec. 5.1: 100)."""
    starts: tuple[str, ...] = ("top_left", "top_right", "bottom")
    """Start poses, names in the map's ``starts`` (each faces down its corridor)."""
    top_ns: tuple[int, ...] = (3, 4, 5)
    """State representations trained; the first is "learned" (Sec. 5.1: Top-3; 4 and 5
    for the convergence comparison)."""
    action: int = 0
    """Progress action i of TF_ij: 0 = forward (Sec. 5.1)."""
    gng_steps: int = 500_000
    """Exploration steps of the GNG trained when none is given (Sec. 4.2: 500,000)."""
    smooth: int = 50
    """Window of the learning curves' trailing moving average, episodes (display only)."""
    tf: TFParams = field(default_factory=TFParams)
    """Option parameters (thesis defaults; ``top_n`` is replaced per condition)."""
    map_name: str = "tmaze"

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.open_loop_runs < 2:
            raise ValueError("episodes must be >= 1 and open_loop_runs >= 2")
        if not 2 <= self.eval_last <= self.episodes:
            raise ValueError(f"eval_last must be in 2..episodes, got {self.eval_last}")
        if not self.top_ns or any(n < 1 for n in self.top_ns):
            raise ValueError(f"top_ns must be positive, got {self.top_ns}")


SCALES: dict[str, TFExperimentConfig] = {
    "full": TFExperimentConfig(),
    "quick": TFExperimentConfig(episodes=200, gng_steps=100_000, smooth=20),
    "tiny": TFExperimentConfig(
        episodes=20, eval_last=10, open_loop_runs=10, gng_steps=20_000, smooth=5
    ),
}
"""``full`` is the thesis's size; ``quick`` runs in a few minutes on two cores (CI);
``tiny`` is the smoke test's."""

DEFINITIONS = {
    "steps": "primitive steps of one run of the option or macro, the terminating step "
    "(the one whose scan has another winner) included",
    "end_point": "robot centre [x m, y m] when the run ended",
    "mean_steps": "mean of steps over the sample (learned: the last eval_last training "
    "episodes; open_loop: all open_loop_runs runs)",
    "sd_steps": "sample standard deviation of steps (ddof = 1), as in Table 5.1",
    "sem_steps": "sd_steps / sqrt(n)",
    "mean_endpoint_spread_m": "mean over all pairs of runs of the sample of the Euclidean "
    "distance between their end points, metres (Fig. 5.2 bottom)",
    "sem_endpoint_spread_m": "jackknife standard error of mean_endpoint_spread_m",
    "p_value": "Welch two-sided t-test of the learned (top_ns[0]) lengths against the "
    "open-loop lengths from the same start (same value on both rows)",
    "t_statistic": "Welch t of learned minus open-loop lengths",
    "learning_curve": "trailing moving average (window smooth) of steps per training episode",
    "convergence_episode": "first episode e (0-based) such that the moving average stays "
    "within 10 % of the final mean (last eval_last episodes) for every episode >= e",
    "reach_episode": "first episode (0-based) at which the moving average comes within 10 % "
    "of the final mean",
    "start_features": "how many runs started with each winner j (the option TF_0j they ran)",
    "causes": "how many runs ended by each termination cause (soda.learn.options CAUSE_*)",
    **STAT_DEFINITIONS,
}


# --------------------------------------------------------------------------------------------
# One condition (runs in a worker process)
# --------------------------------------------------------------------------------------------


def run_condition(task: dict[str, Any], report: Any) -> dict[str, Any]:
    """One start x method: the runs' lengths, end points, start winners and causes."""
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.options import Percept
    from soda.learn.trajectory_following import TFOptions, open_loop_tf
    from soda.sim.mapio import load_map
    from soda.sim.world import BatchWorld

    grid = load_map(task["map"])
    percept = Percept(HomeostaticGNG.load(task["gng"]))
    world = BatchWorld(grid, seed=task["world_seed"])
    pose = np.array([task["pose"]], dtype=np.float64)
    params = TFParams(**task["tf"])
    runs, i = task["runs"], task["action"]
    tf = None if task["top_n"] == _OPEN_LOOP else TFOptions(percept, params, task["learner_seed"])
    steps, ends, feats, causes = [], [], [], []
    path: list[list[float]] = []
    t0 = time.perf_counter()
    for e in range(runs):
        world.reset(pose)  # exact start pose; noise from the running step counters
        last = e == runs - 1
        if tf is None:
            r = open_loop_tf(
                world,
                percept,
                i,
                max_steps=params.max_steps,
                stall_limit=params.stall_limit,
                record_poses=last,
            )
        else:
            r = tf.run(world, i, learn=True, record_poses=last)
        steps.append(r.steps)
        ends.append(r.end_pose.tolist())
        feats.append(r.feature)
        causes.append(r.cause)
        if last and r.poses is not None:
            path = r.poses[:, :2].tolist()
        if (e + 1) % 10 == 0 or last:
            report(10 if (e + 1) % 10 == 0 else (e + 1) % 10)
    options = {}
    if tf is not None:
        for (_, j), opt in tf.items():
            options[str(j)] = {
                "states": opt.learner.n_states(),
                "episodes": opt.episodes,
                "epsilon_end": opt.learner.epsilon(),
            }
    return {
        "steps": steps,
        "end_pose": ends,
        "feature": feats,
        "cause": causes,
        "last_path": path,
        "options": options,
        "wall_s": time.perf_counter() - t0,
    }


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


def conditions(config: TFExperimentConfig, seed: int, gng_npz: Path) -> list[dict[str, Any]]:
    """The independent conditions, in a fixed order: per start, the macro then each Top-n."""
    from soda.sim.mapio import load_map

    grid = load_map(config.map_name)
    tasks = []
    for s, name in enumerate(config.starts):
        x, y, th = grid.meta["starts"][name]
        pose = [float(x), float(y), math.radians(float(th))]
        for code in (_OPEN_LOOP, *config.top_ns):
            tf = asdict(replace(config.tf, top_n=code if code else config.tf.top_n))
            tasks.append(
                {
                    "map": config.map_name,
                    "gng": str(gng_npz),
                    "start": name,
                    "pose": pose,
                    "top_n": code,
                    "action": config.action,
                    "tf": tf,
                    "runs": config.open_loop_runs if code == _OPEN_LOOP else config.episodes,
                    "world_seed": condition_seed(seed, _EXPERIMENT_KEY, s, code, 0),
                    "learner_seed": condition_seed(seed, _EXPERIMENT_KEY, s, code, 1),
                }
            )
    return tasks


def run_tf_experiment(
    config: TFExperimentConfig,
    out_dir: str | Path,
    *,
    seed: int = 0,
    workers: int = 1,
    gng_path: str | Path | None = None,
    scale: str | None = None,
    progress: Any = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Run E5.1 into ``out_dir`` (``results.json`` and the figures); returns the results.

    ``progress`` (optional) has ``gng(step, total)``, ``start(total_runs)`` and
    ``advance(n)`` methods (the command's progress bar).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    gng_npz, gng_prov = provide_gng(
        out,
        steps=config.gng_steps,
        seed=seed,
        map_name=config.map_name,
        gng_path=gng_path,
        progress=None if progress is None else progress.gng,
    )
    tasks = conditions(config, seed, gng_npz)
    if progress is not None:
        progress.start(sum(t["runs"] for t in tasks))
    cb: ProgressFn | None = None if progress is None else (lambda k, n: progress.advance(n))
    raw = run_agents(run_condition, tasks, workers=workers, progress=cb)
    results = analyse(config, tasks, raw)
    results.update(
        {
            "format": RESULTS_FORMAT,
            "format_version": 1,
            "experiment": "E5.1 trajectory following (thesis Sec. 5.1, Fig. 5.1-5.2, Table 5.1)",
            "scale": scale,
            "seed": seed,
            "workers": workers,
            "config": _config_dict(config),
            "gng": gng_prov,
            "thesis": THESIS,
            "definitions": DEFINITIONS,
            "wall_s": time.perf_counter() - t0,
        }
    )
    if figures:
        results["figures"] = plot_all(results, out, config.map_name)
    write_json(out / "results.json", results)
    return results


THESIS = {
    "table_5_1_mean_steps": {
        "top_left": {"open_loop": 56, "learned": 114},
        "top_right": {"open_loop": 26, "learned": 77},
        "bottom": {"open_loop": 86, "learned": 90},
    },
    "table_5_1_sd_steps": {
        "top_left": {"open_loop": 34.3, "learned": 20.1},
        "top_right": {"open_loop": 32.3, "learned": 29.4},
        "bottom": {"open_loop": 12.8, "learned": 9.6},
    },
    "p_value": "all < 6e-5 (learned longer)",
    "spread": "learned end points cluster tighter from every start (Fig. 5.1, 5.2 bottom)",
}


def analyse(
    config: TFExperimentConfig, tasks: list[dict[str, Any]], raw: list[dict[str, Any]]
) -> dict[str, Any]:
    """Statistics of the raw runs (pure): per start, the summary rows, curves and counts."""
    by = {(t["start"], t["top_n"]): r for t, r in zip(tasks, raw)}
    summary, per_start = [], {}
    n_eval = config.eval_last
    main_n = config.top_ns[0]
    for name in config.starts:
        ol, ln = by[(name, _OPEN_LOOP)], by[(name, main_n)]
        samples = {
            "open_loop": (np.array(ol["steps"]), np.array(ol["end_pose"])[:, :2]),
            "learned": (np.array(ln["steps"][-n_eval:]), np.array(ln["end_pose"][-n_eval:])[:, :2]),
        }
        t_stat, p = welch(samples["learned"][0], samples["open_loop"][0])
        entry: dict[str, Any] = {"p_value": p, "t_statistic": t_stat, "methods": {}}
        for method, (steps, ends) in samples.items():
            m, sd, se = mean_sd_sem(steps)
            spread, spread_se = pairwise_spread(ends)
            row = {
                "start": name,
                "method": method,
                "mean_steps": m,
                "sem_steps": se,
                "mean_endpoint_spread_m": spread,
                "p_value": p,
            }
            summary.append(row)
            src = ol if method == "open_loop" else ln
            feats = src["feature"] if method == "open_loop" else src["feature"][-n_eval:]
            causes = src["cause"] if method == "open_loop" else src["cause"][-n_eval:]
            entry["methods"][method] = {
                **row,
                "n": int(steps.size),
                "sd_steps": sd,
                "sem_endpoint_spread_m": spread_se,
                "steps": steps.tolist(),
                "end_points": ends.tolist(),
                "last_path": src["last_path"],
                "start_features": counts(feats),
                "causes": counts(causes),
            }
        curves = {}
        final_main = np.array(ln["steps"][-n_eval:])
        for n in config.top_ns:
            r = by[(name, n)]
            s = np.array(r["steps"], dtype=np.float64)
            ma = moving_average(s, config.smooth)
            final = s[-n_eval:]
            m, sd, se = mean_sd_sem(final)
            _, p_vs_main = welch(final, final_main)
            curves[f"top{n}"] = {
                "learning_curve": ma.tolist(),
                "steps": s.astype(int).tolist(),
                "final_mean_steps": m,
                "final_sem_steps": se,
                "convergence_episode": convergence_episode(ma, float(final.mean())),
                "reach_episode": reach_episode(ma, float(final.mean())),
                "p_value_vs_top" + str(main_n): p_vs_main,
                "options": r["options"],
                "start_features": counts(r["feature"]),
            }
        entry["top_n"] = curves
        per_start[name] = entry
    return {"summary": summary, "starts": per_start, "must_show": must_show(summary)}


def convergence_episode(ma: np.ndarray, final: float, tol: float = 0.1) -> int | None:
    """First episode from which ``ma`` stays within ``tol`` (relative) of ``final``."""
    if not np.isfinite(final) or final == 0:
        return None
    off = np.abs(ma - final) > tol * abs(final)
    bad = np.flatnonzero(off)
    if bad.size == 0:
        return 0
    e = int(bad[-1]) + 1
    return e if e < ma.size else None


def reach_episode(ma: np.ndarray, final: float, tol: float = 0.1) -> int | None:
    """First episode at which ``ma`` comes within ``tol`` (relative) of ``final``."""
    if not np.isfinite(final) or final == 0:
        return None
    hit = np.flatnonzero(np.abs(ma - final) <= tol * abs(final))
    return int(hit[0]) if hit.size else None


def must_show(summary: list[dict[str, Any]]) -> dict[str, Any]:
    """Issue 4's E5.1 claims: learned longer (p < 0.01) from >= 2 starts; tighter ends."""
    rows = {(r["start"], r["method"]): r for r in summary}
    starts = sorted({r["start"] for r in summary}, key=[r["start"] for r in summary].index)
    longer = [
        s
        for s in starts
        if rows[(s, "learned")]["mean_steps"] > rows[(s, "open_loop")]["mean_steps"]
        and rows[(s, "learned")]["p_value"] < 0.01
    ]
    tighter = [
        s
        for s in starts
        if rows[(s, "learned")]["mean_endpoint_spread_m"]
        < rows[(s, "open_loop")]["mean_endpoint_spread_m"]
    ]
    return {
        "learned_longer_p_lt_0.01": longer,
        "learned_tighter_endpoints": tighter,
        "holds_longer_from_2_of_3": len(longer) >= 2,
        "holds_tighter": len(tighter) == len(starts),
        "rule": "learned mean_steps > open_loop and Welch p < 0.01 from at least two starts; "
        "learned mean_endpoint_spread_m < open_loop's (reported per start; holds_tighter "
        "asks it from every start)",
    }


def _config_dict(config: TFExperimentConfig) -> dict[str, Any]:
    d = asdict(config)
    d["starts"] = list(config.starts)
    d["top_ns"] = list(config.top_ns)
    return d


# --------------------------------------------------------------------------------------------
# Figures (matplotlib imported lazily, Agg canvas)
# --------------------------------------------------------------------------------------------

_START_COLOURS = {"top_left": "#1f77b4", "top_right": "#d62728", "bottom": "#2ca02c"}
_METHOD_COLOURS = {"open_loop": "#9e9e9e", "learned": "#1f4e9c"}


def _figure(w: float, h: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def plot_all(results: dict[str, Any], out: Path, map_name: str) -> list[str]:
    """Every figure of E5.1 into ``out``; returns the file names."""
    from soda.sim.mapio import load_map

    grid = load_map(map_name)
    names = [
        plot_endpoints(results, grid, out / "fig5_1_endpoints.png"),
        plot_bars(results, out / "fig5_2_lengths.png"),
        plot_topn(results, out / "fig5_tf_topn_convergence.png"),
    ]
    return [p.name for p in names]


def plot_endpoints(results: dict[str, Any], grid: Any, path: Path) -> Path:
    """Fig. 5.1: end points of the compared runs on the map, open loop (top), learned (below)."""
    from soda.sim.render import map_image

    fig = _figure(8.0, 10.0)
    n_eval = results["config"]["eval_last"]
    n_ol = results["config"]["open_loop_runs"]
    for row, method in enumerate(("open_loop", "learned")):
        ax = fig.add_subplot(2, 1, row + 1)
        ax.imshow(map_image(grid), origin="lower", extent=grid.extent, interpolation="nearest")
        for name, entry in results["starts"].items():
            m = entry["methods"][method]
            c = _START_COLOURS.get(name, "k")
            ends = np.array(m["end_points"])
            x, y, th = grid.meta["starts"][name]
            if m["last_path"]:
                ax.plot(*np.array(m["last_path"]).T, color=c, lw=0.8, alpha=0.6)
            ax.plot(
                ends[:, 0],
                ends[:, 1],
                "+",
                color=c,
                ms=7,
                mew=1.1,
                label=f"{name}: {m['mean_steps']:.0f} steps, spread "
                f"{m['mean_endpoint_spread_m']:.2f} m",
            )
            ax.plot([x], [y], "o", color="k", ms=11)
            t = math.radians(th)
            ax.annotate(
                "",
                xy=(x + 0.6 * math.cos(t), y + 0.6 * math.sin(t)),
                xytext=(x, y),
                arrowprops={"arrowstyle": "-|>", "color": "k", "lw": 1.5},
            )
        xmin, xmax, ymin, ymax = grid.extent
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        what = (
            f"open-loop TF macro, {n_ol} runs"
            if method == "open_loop"
            else f"learned TF option (Top-{results['config']['top_ns'][0]}), last {n_eval} "
            f"of {results['config']['episodes']} training episodes"
        )
        ax.set_title(
            f"{what}\nend points (+), start (black disc, heading arrow), last run's path",
            fontsize=10,
        )
        ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    fig.suptitle("E5.1 (Fig. 5.1): forward trajectory following from the three corridor ends")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_bars(results: dict[str, Any], path: Path) -> Path:
    """Fig. 5.2: mean length (top) and mean inter-end-point distance (bottom), +- 1 sem."""
    fig = _figure(8.0, 7.0)
    starts = list(results["starts"])
    x = np.arange(len(starts))
    wdt = 0.38
    for row, (key, se_key, label) in enumerate(
        (
            ("mean_steps", "sem_steps", "mean trajectory length (primitive steps)"),
            (
                "mean_endpoint_spread_m",
                "sem_endpoint_spread_m",
                "mean inter-end-point distance (m)",
            ),
        )
    ):
        ax = fig.add_subplot(2, 1, row + 1)
        for k, method in enumerate(("open_loop", "learned")):
            vals = [results["starts"][s]["methods"][method][key] for s in starts]
            errs = [results["starts"][s]["methods"][method][se_key] or 0.0 for s in starts]
            bars = ax.bar(
                x + (k - 0.5) * wdt,
                vals,
                wdt,
                yerr=errs,
                capsize=4,
                color=_METHOD_COLOURS[method],
                label=method.replace("_", "-"),
            )
            for b, v, er in zip(bars, vals, errs):
                ax.annotate(
                    f"{v:.0f}" if row == 0 else f"{v:.2f}",
                    (b.get_x() + b.get_width() / 2, v + er),
                    xytext=(0, 3),
                    textcoords="offset points",
                    ha="center",
                    va="bottom",
                    fontsize=8,
                )
        if row == 0:
            thesis = results["thesis"]["table_5_1_mean_steps"]
            for k, method in enumerate(("open_loop", "learned")):
                tv = [thesis.get(s, {}).get(method, np.nan) for s in starts]
                ax.plot(
                    x + (k - 0.5) * wdt,
                    tv,
                    "_",
                    color="#e08000",
                    ms=22,
                    mew=2.5,
                    label="thesis (Table 5.1)" if k == 0 else None,
                )
            for xi, s in zip(x, starts):
                p = results["starts"][s]["p_value"]
                ax.annotate(
                    f"p = {p:.1e}" if p is not None else "p = n/a",
                    (xi, 0),
                    xytext=(0, -26),
                    textcoords="offset points",
                    ha="center",
                    fontsize=8,
                    color="#444",
                )
        ax.set_xticks(x)
        ax.set_xticklabels(starts)
        ax.set_ylabel(label)
        ax.margins(y=0.15)
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(
        "E5.1 (Fig. 5.2): open-loop vs learned TF, error bars +- 1 standard error\n"
        f"(learned: last {results['config']['eval_last']} episodes; Welch p under each pair)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_topn(results: dict[str, Any], path: Path) -> Path:
    """Learning curves of episode length for Top-3/4/5, per start, the macro as reference."""
    starts = list(results["starts"])
    fig = _figure(4.2 * len(starts), 4.0)
    colours = ["#1f4e9c", "#e08000", "#7b3294", "#1b9e77"]
    for k, s in enumerate(starts):
        ax = fig.add_subplot(1, len(starts), k + 1)
        entry = results["starts"][s]
        for c, (key, cur) in zip(colours, entry["top_n"].items()):
            conv, reach = cur["convergence_episode"], cur["reach_episode"]
            ax.plot(
                np.arange(1, len(cur["learning_curve"]) + 1),
                cur["learning_curve"],
                color=c,
                lw=1.2,
                label=f"Top-{key[3:]}: final {cur['final_mean_steps']:.0f}; within 10 % "
                f"at ep. {reach}, " + ("never stays" if conv is None else f"stays from {conv}"),
            )
        ol = entry["methods"]["open_loop"]["mean_steps"]
        ax.axhline(ol, color="#666", ls="--", lw=1.0, label=f"open-loop mean {ol:.0f}")
        ax.set_title(s)
        ax.set_xscale("log")
        ax.set_xlabel("training episode (log scale)")
        if k == 0:
            ax.set_ylabel(f"steps per episode (moving average, {results['config']['smooth']})")
        ax.legend(fontsize=7, loc="lower right")
        ax.set_ylim(bottom=0)
    fig.suptitle(
        "E5.1: learned TF convergence with Top-3, Top-4 and Top-5 states (final = mean of the "
        f"last {results['config']['eval_last']} episodes; dashed: open-loop mean)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
