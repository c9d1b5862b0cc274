"""Experiment E6.2 (Sec. 6.2, Fig. 6.5-6.7): the role of hill-climbing.

Top-left -> bottom in the T-Maze, three conditions with the E6.1 set-up: A1 (TF then HC),
TF only (no HC step) and A0; thesis: 10 GNGs x 5 agents x 5000 episodes per condition.

Figures:

- ``fig6_5_learning_curves.png``: primitive steps per episode, the three conditions;
- ``fig6_6_transition_entropy.png``: per GNG, the mean transition entropy (Sec. 6.2) of its
  A1 agents (x) against its TF-only agents (y), 95 % confidence intervals (t over agents),
  the line y = x;
- ``fig6_7_abstract_actions.png``: A1/TF actions per successful episode among the last
  100, A1 vs TF: the summary's ``abstract_actions_per_success`` (pooled over agents), +- its
  ``abstract_actions_per_success_sem`` (one standard error of the per-agent means).

``must_show``: TF learns as fast as A1 (the first-1000-episode mean steps, ratio TF / A1),
TF uses more abstract actions per successful episode, HC lowers the transition entropy
(mean paired difference over GNGs, TF - A1, in bits), and A1's actions end less spread than
TF's (``a1_end_spread_below_tf``: like with like, over the (start winner, action, compass)
groups of both conditions with the same weights, ``end_spread_shared_weights``; each
condition's own-weighted ``end_spread_m`` stands beside it); thesis: 23 vs 67 actions, 0.4
bits, last-50 steps about 600 (A1) vs 400 (TF). With ``A1-oracle`` among the conditions (A1
whose HC step is the sampling climber, which ends at a local maximum of f_k: issue 11's
settling experiment), ``must_show["oracle"]`` holds the same comparisons of it against TF,
and the figures show it beside A1.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from soda.experiments.e5_common import mean_sd_sem, welch, write_json
from soda.experiments.e6_1_tmaze import _agent_row
from soda.experiments.e6_common import (
    CONDITION_COLOURS,
    CONDITION_LABELS,
    DEFINITIONS,
    HC_STOP_LABELS,
    NavExperimentConfig,
    _figure,
    group,
    plot_learning_curves,
    results_header,
    route_name,
    run_navigation_experiment,
)
from soda.learn.action_stats import pool_group_spreads, shared_weight_spreads
from soda.learn.navigation import CONDITION_A1_ORACLE, ENTROPY_PARTS

RESULTS_FORMAT = "soda-e6.2-ablation"
ORACLE = CONDITION_A1_ORACLE
ROUTE = ("top_left", "bottom")

SCALES: dict[str, NavExperimentConfig] = {
    "full": NavExperimentConfig(
        experiment="E6.2",
        routes=(ROUTE,),
        conditions=("A1", "TF", "A0"),
        gngs=10,
        agents=5,
        episodes=5000,
        gng_steps=500_000,
        smooth=50,
        checkpoint_every=250,
    ),
    "quick": NavExperimentConfig(
        experiment="E6.2",
        routes=(ROUTE,),
        conditions=("A1", "TF", "A0"),
        gngs=2,
        agents=1,
        episodes=60,
        gng_steps=100_000,
        smooth=10,
        checkpoint_every=20,
    ),
    "tiny": NavExperimentConfig(
        experiment="E6.2",
        routes=(ROUTE,),
        conditions=("A1", "TF", "A0"),
        gngs=2,
        agents=1,
        episodes=3,
        gng_steps=20_000,
        max_steps=300,
        smooth=2,
        checkpoint_every=2,
        record_last=1,
    ),
}

THESIS = {
    "final_mean_steps_last_50": {"A1": 600, "TF": 400},
    "p_a1_vs_tf_last_50": "< 0.0001",
    "abstract_actions_per_success_last_100": {"A1": 23, "TF": 67},
    "transition_entropy_reduction_bits": 0.4,
    "claim": "TF-only learns as fast as A1; HC lowers transition entropy by about 0.4 bits "
    "and cuts the abstract actions per successful episode from 67 to 23 (Sec. 6.2)",
}


def run_ablation_experiment(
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
    """Run E6.2 into ``out_dir``: ``results.json``, ``episodes.csv``, the figures."""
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
    per_gng = entropy_per_gng(run["agents"], cfg.gngs)
    results: dict[str, Any] = {
        **results_header(
            RESULTS_FORMAT,
            "E6.2 ablation: A1 vs TF-only vs A0 (thesis Sec. 6.2, Fig. 6.5-6.7)",
            cfg,
            run,
            seed=seed,
            workers=workers,
            backend=backend,
            scale=scale,
        ),
        "entropy_per_gng": per_gng,
        "must_show": must_show(cfg, run, per_gng),
        "thesis": THESIS,
        "definitions": {
            **DEFINITIONS,
            "early_mean_steps": "mean over agents of the mean primitive steps of the first "
            "min(1000, episodes) episodes (learning speed)",
            "entropy_difference_bits": "mean over GNGs of (TF-only mean entropy - A1 mean "
            "entropy); paired t over GNGs",
            "end_spread_shared_weights_m": "per GNG, over the (start winner, action, compass) "
            "groups with >= 2 finished actions in both A1 and TF, each condition's within-agent "
            "RMS end spread weighted by the groups' A1 + TF action counts (the same weights for "
            "both); A1_tf_part: A1's TF-part ends; then the mean over GNGs "
            "(soda.learn.action_stats.shared_weight_spreads)",
            "oracle": "the same comparisons for A1-oracle (the sampling climber as A1's HC "
            "step) against TF, when it ran; its keys say A1 for the oracle",
        },
        "agents": [_agent_row(a) for a in run["agents"]],
        "figures": [],
    }
    if figures:
        results["figures"] = make_figures(cfg, run, per_gng, out)
    results["wall_s"] = time.perf_counter() - t0
    write_json(out / "results.json", results)
    return results


def entropy_per_gng(agents: list[dict[str, Any]], n_gngs: int) -> list[dict[str, Any]]:
    """Per GNG and condition: mean, sem and 95 % half-width (t over agents) of the entropy
    (A1 and TF always; A1-oracle when it ran)."""
    from scipy import stats

    oracle = any(a["condition"] == ORACLE for a in agents)
    rows = []
    for g in range(n_gngs):
        row: dict[str, Any] = {"gng": g}
        for cond in ("A1", "TF", ORACLE)[: 3 if oracle else 2]:
            h = [
                a["transition_entropy_bits"]
                for a in agents
                if a["gng"] == g
                and a["condition"] == cond
                and a["transition_entropy_bits"] is not None
            ]
            m, _, sem = mean_sd_sem(h)
            ci = float(stats.t.ppf(0.975, len(h) - 1) * sem) if len(h) > 1 else math.nan
            row[cond] = {"mean": m, "sem": sem, "ci95": ci, "n": len(h)}
        rows.append(row)
    return rows


def must_show(
    cfg: NavExperimentConfig, run: dict[str, Any], per_gng: list[dict[str, Any]]
) -> dict[str, Any]:
    groups = group(run["agents"])
    route = route_name(ROUTE)
    rows = {r["condition"]: r for r in run["summary"] if r["route"] == route}
    early = {}
    for cond in ("A1", "TF", "A0"):
        agents = groups.get((route, cond), [])
        if agents:
            n = min(1000, cfg.episodes)
            early[cond] = float(np.mean([np.mean(a["log"]["steps"][:n]) for a in agents]))
    out: dict[str, Any] = {
        "early_mean_steps": early,
        "tf_learns_as_fast": bool(
            "TF" in early and "A1" in early and early["TF"] <= 1.1 * early["A1"]
        ),
        **against_tf("A1", cfg, run, per_gng),
    }
    if ORACLE in rows:
        out["oracle"] = against_tf(ORACLE, cfg, run, per_gng)
    if "A1" in rows and "TF" in rows:
        out["entropy_decomposition"] = {
            c: rows[c]["entropy_decomposition"] for c in ("A1", "TF", "A0", ORACLE) if c in rows
        }
    return out


def against_tf(
    cond: str, cfg: NavExperimentConfig, run: dict[str, Any], per_gng: list[dict[str, Any]]
) -> dict[str, Any]:
    """The thesis's three HC claims for condition ``cond`` (A1, or A1-oracle) against TF
    only; the keys name A1 for either (``must_show``'s top level is A1's)."""
    from scipy import stats

    groups = group(run["agents"])
    route = route_name(ROUTE)
    rows = {r["condition"]: r for r in run["summary"] if r["route"] == route}
    diffs = [
        r["TF"]["mean"] - r[cond]["mean"]
        for r in per_gng
        if cond in r and math.isfinite(r["TF"]["mean"]) and math.isfinite(r[cond]["mean"])
    ]
    p_ent = float(stats.ttest_1samp(diffs, 0.0).pvalue) if len(diffs) > 1 else math.nan
    out: dict[str, Any] = {
        "entropy_difference_bits": float(np.mean(diffs)) if diffs else None,
        "entropy_p_paired": p_ent,
        "hc_lowers_entropy": bool(diffs) and float(np.mean(diffs)) > 0,
    }
    a1, tf = rows.get(cond), rows.get("TF")
    if not (a1 and tf):
        return out
    out["abstract_actions_per_success"] = {
        "A1": a1["abstract_actions_per_success"],
        "TF": tf["abstract_actions_per_success"],
    }
    n1, n2 = a1["abstract_actions_per_success"], tf["abstract_actions_per_success"]
    out["tf_uses_more_abstract_actions"] = n1 is not None and n2 is not None and n2 > n1
    out["final_mean_steps"] = {"A1": a1["final_mean_steps"], "TF": tf["final_mean_steps"]}
    fa1 = [np.mean(a["log"]["steps"][-50:]) for a in groups[(route, cond)]]
    ftf = [np.mean(a["log"]["steps"][-50:]) for a in groups[(route, "TF")]]
    out["p_final_steps_a1_vs_tf"] = welch(fa1, ftf)[1]
    out["end_spread_m"] = {"A1": a1.get("end_spread_m"), "TF": tf.get("end_spread_m")}
    shared = end_spread_shared_weights(run["agents"], cfg.gngs, route, cond)
    out["end_spread_shared_weights_m"] = shared
    out["a1_end_spread_below_tf"] = shared is not None and shared["A1"] < shared["TF"]
    return out


def end_spread_shared_weights(
    agents: list[dict[str, Any]], n_gngs: int, route: str, cond: str = "A1"
) -> dict[str, float | int] | None:
    """A1's and TF's end spreads like with like (``soda.learn.action_stats.
    shared_weight_spreads``): per GNG (its winners name the groups) over the groups both
    conditions finished twice or more, with the same weights, then the mean over GNGs.
    ``A1_tf_part`` is A1's TF-part ends under those weights (what HC started from).
    ``cond``: the HC condition (``A1`` or ``A1-oracle``; the keys say A1 for either)."""
    per_gng = []
    for g in range(n_gngs):
        rows = {}
        for c in (cond, "TF"):
            mine = [a for a in agents if a["gng"] == g and a["route"] == route]
            mine = [a.get("action_spread_groups") for a in mine if a["condition"] == c]
            if not mine or any(r is None for r in mine):  # an agent run before the field
                return None
            rows[c] = pool_group_spreads(mine)
        s = shared_weight_spreads(rows[cond], rows["TF"])
        if s is not None:
            per_gng.append(s)
    if not per_gng:
        return None
    return {
        "A1": float(np.mean([s["a"] for s in per_gng])),
        "A1_tf_part": float(np.mean([s["a_tf"] for s in per_gng])),
        "TF": float(np.mean([s["b"] for s in per_gng])),
        "groups": int(sum(s["groups"] for s in per_gng)),
        "gngs": len(per_gng),
    }


def make_figures(
    cfg: NavExperimentConfig, run: dict[str, Any], per_gng: list[dict[str, Any]], out: Path
) -> list[str]:
    figs = [
        plot_learning_curves(
            run["agents"],
            out / "fig6_5_learning_curves.png",
            smooth=cfg.smooth,
            title=f"E6.2 (Fig. 6.5): A1 vs TF-only vs A0, top-left -> bottom, {cfg.gngs} GNGs "
            f"x {cfg.agents} agents; A1's HC stop: {HC_STOP_LABELS[cfg.hc.stop]}",
            timeout=cfg.timeout(),
            ncols=1,
        ).name
    ]
    fig = _figure(4.6, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    xs, ys = [], []
    for cond, colour in (("A1", "#444"), (ORACLE, CONDITION_COLOURS[ORACLE])):
        shown = 0
        for r in per_gng:
            if cond not in r:
                continue
            x, y = r[cond]["mean"], r["TF"]["mean"]
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            xs.append(x)
            ys.append(y)
            ax.errorbar(
                x,
                y,
                xerr=r[cond]["ci95"] if math.isfinite(r[cond]["ci95"]) else None,
                yerr=r["TF"]["ci95"] if math.isfinite(r["TF"]["ci95"]) else None,
                fmt="o",
                color=colour,
                ms=4,
                capsize=2,
                lw=0.8,
                label=None if shown else CONDITION_LABELS[cond],
            )
            shown += 1
            ax.annotate(
                f"g{r['gng']}", (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6
            )
    lim = [0.0, max([*xs, *ys, 0.5]) * 1.15]
    ax.plot(lim, lim, color="k", lw=0.8, label="y = x")
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_xlabel("transition entropy with HC (A1), bits")
    ax.set_ylabel("transition entropy without HC (TF only), bits")
    ax.set_title("E6.2 (Fig. 6.6): mean over agents per GNG, 95 % CI", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig6_6_transition_entropy.png", dpi=110)
    figs.append("fig6_6_transition_entropy.png")

    fig = _figure(4.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    route = route_name(ROUTE)
    rows = {r["condition"]: r for r in run["summary"] if r["route"] == route}
    bars = [c for c in ("A1", "TF", ORACLE) if c in rows]
    for k, cond in enumerate(bars):  # the summary's pooled mean and its per-agent s.e.
        m = rows[cond]["abstract_actions_per_success"]
        sem = rows[cond]["abstract_actions_per_success_sem"]
        ax.bar(
            k,
            0.0 if m is None else m,
            yerr=sem,
            color=CONDITION_COLOURS[cond],
            capsize=4,
            label=f"{CONDITION_LABELS[cond]}, {rows[cond]['agents']} agents",
        )
    names = {"A1": "A1 (TF + HC)", "TF": "TF only", ORACLE: "A1-oracle"}
    ax.set_xticks(range(len(bars)), [names[c] for c in bars])
    ax.set_ylabel("abstract actions per successful episode")
    ax.set_title("E6.2 (Fig. 6.7): last 100 episodes, +- 1 s.e.", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig6_7_abstract_actions.png", dpi=110)
    figs.append("fig6_7_abstract_actions.png")
    figs.append(plot_entropy_decomposition(run["summary"], out / "fig6_6b_entropy_parts.png"))
    return figs


def plot_entropy_decomposition(summary: list[dict[str, Any]], path: Path) -> str:
    """Transition entropy with s' seen as its winner, (stall, winner) and whole, per
    condition; plug-in bars and Miller-Madow-corrected bars beside them."""
    fig = _figure(6.4, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    parts = list(ENTROPY_PARTS)
    labels = {"winner": "winner", "stall_winner": "+ stall", "full": "+ compass (whole s')"}
    rows = [r for r in summary if r.get("entropy_decomposition")]
    width = 0.8 / max(1, 2 * len(rows))
    for k, r in enumerate(rows):
        d = r["entropy_decomposition"]
        for e, est in enumerate(("plugin", "miller_madow")):
            x = np.arange(len(parts)) + (2 * k + e - len(rows)) * width + width / 2
            y = [d[p][est] if d[p][est] is not None else 0.0 for p in parts]
            ax.bar(
                x,
                y,
                width,
                color=CONDITION_COLOURS.get(r["condition"], "#777"),
                alpha=1.0 if est == "plugin" else 0.45,
                label=f"{r['condition']}, {'plug-in' if est == 'plugin' else 'Miller-Madow'}",
            )
    ax.set_xticks(np.arange(len(parts)), [labels[p] for p in parts])
    ax.set_ylabel("mean transition entropy, bits")
    ax.set_title(
        "E6.2: where the transition entropy comes from (s' seen coarser to whole)", fontsize=9
    )
    ax.legend(fontsize=6, ncols=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name
