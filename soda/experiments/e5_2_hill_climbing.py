"""Experiment E5.2 (Sec. 5.2, Fig. 5.3-5.5): learned HC options vs sampling vs a linear model.

Five GNG features, chosen to cover the views the thesis names (corridor, wall, junction,
dead end); for each, ``starts_per_feature`` (thesis: 2000) random poses inside the feature's
perceptual neighbourhood; from each pose the robot hill-climbs ``f_i`` with

- **learned_top3 / learned_top4 / learned_top5**: the option ``HC_i``
  (``soda.learn.hill_climbing``: Sarsa(lambda) over Top-n and A0, ``alpha 0.1, gamma 0.997,
  lambda 0.9``, no epsilon, Q = 1; terminates by eq. 3.12 with ``c_stop 0.005, c_w 10``,
  shaping eq. 3.15 with ``c_R1 10, c_R2 0.001``), each Top-n its own learner trained over the
  episodes in order (one episode per start);
- **sampling**: try every primitive action and undo it, move by the best, stop when no
  sampled delta is positive (Table 3.2); every sampling and undo step counts;
- **model**: greedy on the deltas the hand-coded linear model predicts (eq. 5.1-5.8),
  stopping by eq. 3.12.

**How the five features are chosen** (automatic, from the GNG alone plus a census of scans;
printed and written to ``results.json["features"]``). Each prototype ``w`` (180 ranges,
metres, beam 0 right, 90 ahead, 179 left) is summarised by ``centre`` = mean of beams
80-99 (+-10 deg ahead), ``side`` = the larger of the means of beams 0-19 and 160-179 (the
two sides), ``far`` = its largest range, and classified by the first rule that matches:

    dead_end  far < 2.5 m                    every beam ends within 2.5 m (a closed end)
    junction  centre >= 2 m and side >= 3 m  open ahead *and* to a side (corridors meet)
    corridor  centre >= 4 m and side < 1.5 m looking down a corridor
    wall      centre < 1 m                   a wall right ahead
    other     none of these

A census of ``census_poses`` uniformly random free poses, scanned with noise, gives each
unit's neighbourhood share (the fraction of poses it wins). In each class, in the order
above, the unit with the largest share is picked; the fifth feature is the unpicked unit of
those four classes with the largest share. A class with no member falls back to the unpicked
unit with the best class score (dead end: smallest ``far``; junction: largest fraction of its
census poses within 1.3 m of the map's ``junction`` target; corridor: largest
``centre - side``; wall: smallest ``centre``), flagged ``"fallback": true``. Units winning
fewer than ``min_share`` of the census are never picked (no room for random starts).

**Start poses**: uniformly random free poses (``sample_free_poses``), scanned with noise in
a batch world, kept when the winner is the feature, in the order drawn, until every feature
has its ``starts_per_feature`` (at most ``max_candidates`` poses are drawn; the census is the
first of them). Every method of a feature climbs from the same poses in the same order.
Reset at a start, the robot's scan gets fresh noise, so its winner may differ from the one
the pose was selected with: every method climbs ``f_i`` anyway (``require_initiation=False``)
and ``start_winner_rate`` reports how often the reset scan's winner was i.

Reported (formulas in ``results.json["definitions"]``): per episode the primitive steps, the
final activation ``f_i(y_T)`` and the maximum ``max_t f_i(y_t)``; means over the last
``eval_last`` (100) episodes for the learned options and over all episodes for the two
baselines (they do not learn), with Welch tests of learned against sampling and model.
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
    provide_gng,
    welch,
    write_json,
)
from soda.experiments.runner import run_agents
from soda.learn.hill_climbing import HCParams

RESULTS_FORMAT = "soda-e5.2-hc"
_EXPERIMENT_KEY = 52
_SAMPLING, _MODEL = "sampling", "model"
CLASSES = ("dead_end", "junction", "corridor", "wall")
"""View classes of the feature choice, in picking order."""


@dataclass(frozen=True)
class HCExperimentConfig:
    """E5.2 set-up; defaults are the thesis's (Sec. 5.2.2)."""

    starts_per_feature: int = 2000
    """Random starts (= training episodes) per feature (Sec. 5.2.2: 2000)."""
    eval_last: int = 100
    """Last learned episodes compared with the baselines (Fig. 5.5: the last 100)."""
    n_features: int = 5
    """Features tested (Sec. 5.2.2, Fig. 5.3: five)."""
    top_ns: tuple[int, ...] = (3, 4, 5)
    """Learned state representations (Fig. 5.4: Top-3, 4, 5)."""
    bars_top_n: int = 4
    """The learned option shown in the bars (Fig. 5.5: Top-4)."""
    census_poses: int = 50_000
    """Random free poses whose winners give each unit's neighbourhood share."""
    max_candidates: int = 4_000_000
    """Cap on the poses drawn to find the starts (rejection sampling)."""
    min_share: float = 0.002
    """Smallest neighbourhood share (of the census) a chosen feature may have."""
    gng_steps: int = 500_000
    """Exploration steps of the GNG trained when none is given (Sec. 4.2: 500,000)."""
    smooth: int = 50
    """Window of the learning curves' trailing moving average, episodes (display only)."""
    hc: HCParams = field(default_factory=HCParams)
    """Option and climber parameters (thesis defaults; ``top_n`` replaced per condition)."""
    map_name: str = "tmaze"

    def __post_init__(self) -> None:
        if not 2 <= self.eval_last <= self.starts_per_feature:
            raise ValueError(f"eval_last must be in 2..starts_per_feature, got {self.eval_last}")
        if self.bars_top_n not in self.top_ns:
            raise ValueError(f"bars_top_n {self.bars_top_n} must be one of top_ns {self.top_ns}")
        if self.n_features < 1 or self.census_poses < 100:
            raise ValueError("n_features must be >= 1 and census_poses >= 100")


SCALES: dict[str, HCExperimentConfig] = {
    "full": HCExperimentConfig(),
    "quick": HCExperimentConfig(starts_per_feature=200, gng_steps=100_000, smooth=20),
    "tiny": HCExperimentConfig(
        starts_per_feature=20,
        eval_last=10,
        gng_steps=20_000,
        smooth=5,
        census_poses=5000,
        hc=HCParams(max_steps=300, max_steps_sampling=2100),
    ),
}
"""``full`` is the thesis's size; ``quick`` runs in a few minutes on two cores (CI);
``tiny`` is the smoke test's (its safety caps are cut to 300 / 2100 steps to bound its time)."""

DEFINITIONS = {
    "steps": "primitive steps of one climb (sampling: every try and undo step included)",
    "final_activation": "f_i(y_T) = exp(-||w_i - y_T||^2 / sigma^2) of the last scan (eq. 3.1)",
    "max_activation": "largest f_i(y_t) over the climb, t = 0..T (Fig. 5.5's bottom panel in "
    "the thesis plots this 'maximum feature value')",
    "start_activation": "f_i(y_0) of the reset scan",
    "median_steps": "median of steps over the sample",
    "steps_to_max": "first step t at which f_i(y_t) reached its maximum over the climb",
    "timeout_rate": "fraction of the sample's climbs cut by the safety cap (cause timeout: "
    "HCParams.max_steps, or max_steps_sampling for sampling)",
    "mean_final_activation": "mean of final_activation over the sample: the last eval_last "
    "episodes for learned_topN, all episodes (one per start) for sampling and model",
    "mean_steps": "mean of steps over the same sample",
    "sem": "sd / sqrt(n) over that sample",
    "p_final_vs_sampling": "Welch two-sided p of final_activation, this method vs sampling",
    "p_steps_vs_sampling": "Welch two-sided p of steps, this method vs sampling",
    "p_final_vs_model": "Welch two-sided p of final_activation, this method vs model",
    "p_steps_vs_model": "Welch two-sided p of steps, this method vs model",
    "learning_curve": "trailing moving average (window smooth) of final_activation per episode",
    "start_winner_rate": "fraction of episodes whose reset scan's winner was the feature",
    "neighbourhood_share": "fraction of the census poses (uniform free poses, noisy scans) "
    "whose winner is the unit",
    "activation_ratio": "mean_final_activation(learned) / mean_final_activation(sampling)",
    "step_ratio": "mean_steps(sampling) / mean_steps(learned)",
    **STAT_DEFINITIONS,
}

THESIS = {
    "fig_5_5": "all three methods reach comparable final (maximum) activations; the learned "
    "options (Top-4, last 100 episodes) and the model use far fewer steps than sampling "
    "(steps differ at p < 2e-6); activations of learned differ from the others at p < 0.03 "
    "for all features but one",
    "fig_5_4": "learned HC reaches activations near (or above) sampling's within a few hundred "
    "episodes; for two end-of-corridor features (18, 62) slightly below it",
}


# --------------------------------------------------------------------------------------------
# Choosing the features (pure given the census)
# --------------------------------------------------------------------------------------------


def profile(w: np.ndarray) -> dict[str, float]:
    """``centre``, ``side`` and ``far`` of a prototype (metres; see the module docstring)."""
    w = np.asarray(w, dtype=np.float64)
    return {
        "centre": float(w[80:100].mean()),
        "side": float(max(w[:20].mean(), w[-20:].mean())),
        "far": float(w.max()),
    }


def classify(w: np.ndarray) -> str:
    """The view class of a prototype by the rules of the module docstring."""
    p = profile(w)
    if p["far"] < 2.5:
        return "dead_end"
    if p["centre"] >= 2.0 and p["side"] >= 3.0:
        return "junction"
    if p["centre"] >= 4.0 and p["side"] < 1.5:
        return "corridor"
    if p["centre"] < 1.0:
        return "wall"
    return "other"


def choose_features(
    ids: np.ndarray,
    weights: np.ndarray,
    census_winners: np.ndarray,
    census_xy: np.ndarray,
    n: int = 5,
    min_share: float = 0.002,
    junction_xy: tuple[float, float] | None = None,
) -> list[dict[str, Any]]:
    """Pick ``n`` unit ids by the rule of the module docstring; one dict per pick."""
    ids = np.asarray(ids, dtype=np.int64)
    share = {int(u): float(np.mean(census_winners == u)) for u in ids}
    prof = {int(u): profile(w) for u, w in zip(ids, weights)}
    cls = {int(u): classify(w) for u, w in zip(ids, weights)}
    near_j: dict[int, float] = {}
    for u in ids:
        xy = census_xy[census_winners == u]
        if junction_xy is None or xy.shape[0] == 0:
            near_j[int(u)] = 0.0
        else:
            near_j[int(u)] = float(np.mean(np.hypot(*(xy - np.asarray(junction_xy)).T) < 1.3))
    eligible = [int(u) for u in ids if share[int(u)] >= min_share]
    scores = {
        "dead_end": lambda u: -prof[u]["far"],
        "junction": (lambda u: near_j[u])
        if junction_xy is not None
        else (lambda u: min(prof[u]["centre"], prof[u]["side"])),
        "corridor": lambda u: prof[u]["centre"] - prof[u]["side"],
        "wall": lambda u: -prof[u]["centre"],
    }
    picked: list[dict[str, Any]] = []

    def pick(u: int, role: str, fallback: bool) -> None:
        picked.append(
            {
                "unit": u,
                "class": cls[u],
                "role": role,
                "fallback": fallback,
                "neighbourhood_share": share[u],
                "junction_fraction": near_j[u],
                **prof[u],
            }
        )

    taken: set[int] = set()
    for c in CLASSES:
        if len(picked) >= n:
            break
        members = [u for u in eligible if cls[u] == c and u not in taken]
        if members:
            u = max(members, key=lambda v: (share[v], -v))
            pick(u, c, False)
        else:
            rest = [u for u in eligible if u not in taken]
            if not rest:
                break
            u = max(rest, key=lambda v: (scores[c](v), share[v], -v))
            pick(u, c, True)
        taken.add(u)
    while len(picked) < n:
        rest = [u for u in eligible if u not in taken]
        if not rest:
            break
        classed = [u for u in rest if cls[u] in CLASSES]
        u = max(classed or rest, key=lambda v: (share[v], -v))
        pick(u, f"{cls[u]} (largest remaining)", False)
        taken.add(u)
    return picked


def draw_starts(
    config: HCExperimentConfig, seed: int, gng_npz: Path
) -> tuple[list[dict[str, Any]], dict[int, np.ndarray], dict[str, Any]]:
    """(chosen features, start poses per unit id (n, 3), census facts), deterministic."""
    from soda.learn.features import FeatureMap
    from soda.learn.gng import HomeostaticGNG
    from soda.sim.mapio import load_map
    from soda.sim.poses import sample_free_poses
    from soda.sim.world import BatchWorld

    grid = load_map(config.map_name)
    fm = FeatureMap.from_gng(HomeostaticGNG.load(gng_npz))
    batch = min(20_000, config.census_poses)  # poses scanned per batch world call
    world = BatchWorld(grid, n_robots=batch, seed=condition_seed(seed, _EXPERIMENT_KEY, 0))
    radius = world.robot.radius + 0.05  # the margin explore uses; sample_free_poses' own is tight

    def draw(b: int) -> tuple[np.ndarray, np.ndarray]:
        p = sample_free_poses(grid, batch, radius, seed=condition_seed(seed, _EXPERIMENT_KEY, 1, b))
        ok = ~world.overlaps(p[:, :2])
        p[~ok] = p[np.flatnonzero(ok)[0]]  # never happens with the margin; keeps shapes
        world.reset(p)
        win = fm.perceptual_neighbourhood(world.ranges)
        return p[ok], win[ok]

    census_p, census_w, b = [], [], 0
    while sum(len(x) for x in census_p) < config.census_poses:
        p, w = draw(b)
        census_p.append(p)
        census_w.append(w)
        b += 1
    cp, cw = np.concatenate(census_p), np.concatenate(census_w)
    cp, cw = cp[: config.census_poses], cw[: config.census_poses]
    junction = (grid.meta.get("targets") or {}).get("junction")
    chosen = choose_features(
        fm.ids,
        fm.weights,
        cw,
        cp[:, :2],
        config.n_features,
        config.min_share,
        None if junction is None else tuple(junction),
    )
    want = config.starts_per_feature
    found: dict[int, list[np.ndarray]] = {c["unit"]: [] for c in chosen}
    for u in found:
        found[u].append(cp[cw == u])
    drawn = len(cp)
    while drawn < config.max_candidates and any(
        sum(len(x) for x in v) < want for v in found.values()
    ):
        p, w = draw(b)
        b += 1
        drawn += len(p)
        for u, v in found.items():
            v.append(p[w == u])
    starts = {u: np.concatenate(v)[:want] for u, v in found.items()}
    for c in chosen:
        c["starts_found"] = int(len(starts[c["unit"]]))
    facts = {
        "census_poses": int(len(cp)),
        "candidates_drawn": int(drawn),
        "units": [int(u) for u in fm.ids],
        "unit_class": {str(int(u)): classify(w) for u, w in zip(fm.ids, fm.weights)},
        "unit_share": {str(int(u)): float(np.mean(cw == u)) for u in fm.ids},
    }
    return chosen, starts, facts


# --------------------------------------------------------------------------------------------
# One condition (runs in a worker process)
# --------------------------------------------------------------------------------------------


def run_condition(task: dict[str, Any], report: Any) -> dict[str, Any]:
    """One feature x method: one climb from every start, in order."""
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.hill_climbing import HillClimbing, LinearActionModel, model_hc, sampling_hc
    from soda.learn.options import Percept
    from soda.sim.mapio import load_map
    from soda.sim.world import BatchWorld

    grid = load_map(task["map"])
    percept = Percept(HomeostaticGNG.load(task["gng"]))
    world = BatchWorld(grid, seed=task["world_seed"])
    params = HCParams(**task["hc"])
    i, method = task["feature"], task["method"]
    starts = np.asarray(task["starts"], dtype=np.float64)
    option = model = None
    if method == _MODEL:
        model = LinearActionModel.for_world(world)
    elif method != _SAMPLING:
        option = HillClimbing(i, percept, params, seed=task["learner_seed"])
    out: dict[str, list[Any]] = {
        k: []
        for k in (
            "steps",
            "sampling_steps",
            "final_activation",
            "max_activation",
            "start_activation",
            "start_winner_ok",
            "cause",
            "end_xy",
            "steps_to_max",
        )
    }
    t0 = time.perf_counter()
    n = len(starts)
    for e in range(n):
        world.reset(starts[e][None])
        ok = percept.winner(world.ranges[0]) == i
        if option is not None:
            r = option.run(world, learn=True, require_initiation=False)
        elif model is not None:
            r = model_hc(world, percept, i, params, model=model)
        else:
            r = sampling_hc(world, percept, i, params)
        out["steps"].append(r.steps)
        out["sampling_steps"].append(r.sampling_steps)
        out["final_activation"].append(r.final_activation)
        out["max_activation"].append(r.max_activation)
        out["start_activation"].append(float(r.trace[0]))
        out["start_winner_ok"].append(bool(ok))
        out["cause"].append(r.cause)
        out["end_xy"].append(r.end_pose[:2].tolist())
        out["steps_to_max"].append(int(np.argmax(r.trace)))
        if (e + 1) % 10 == 0 or e == n - 1:
            report(10 if (e + 1) % 10 == 0 else (e + 1) % 10)
    res: dict[str, Any] = {**out, "wall_s": time.perf_counter() - t0}
    if option is not None:
        res["states"] = option.learner.n_states()
    return res


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


def methods(config: HCExperimentConfig) -> list[tuple[str, int]]:
    """(method name, code) in a fixed order: sampling, model, learned_topN..."""
    return [(_SAMPLING, 0), (_MODEL, 1), *((f"learned_top{n}", 10 + n) for n in config.top_ns)]


def run_hc_experiment(
    config: HCExperimentConfig,
    out_dir: str | Path,
    *,
    seed: int = 0,
    workers: int = 1,
    gng_path: str | Path | None = None,
    scale: str | None = None,
    progress: Any = None,
    figures: bool = True,
    log: Any = None,
) -> dict[str, Any]:
    """Run E5.2 into ``out_dir`` (``results.json`` and the figures); returns the results.

    ``progress`` as in ``run_tf_experiment``; ``log(text)`` (optional) gets the feature choice.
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
    chosen, starts, census = draw_starts(config, seed, gng_npz)
    if log is not None:
        for c in chosen:
            log(
                f"feature {c['unit']:>4}: {c['role']:<28} class {c['class']:<9} "
                f"share {100 * c['neighbourhood_share']:5.1f} %  centre {c['centre']:.2f} m "
                f"side {c['side']:.2f} m far {c['far']:.2f} m"
                f"{'  (fallback)' if c['fallback'] else ''}  starts {c['starts_found']}"
            )
    tasks = []
    for f, c in enumerate(chosen):
        u = c["unit"]
        for name, code in methods(config):
            top_n = code - 10 if code >= 10 else config.hc.top_n
            tasks.append(
                {
                    "map": config.map_name,
                    "gng": str(gng_npz),
                    "feature": u,
                    "method": name,
                    "hc": asdict(replace(config.hc, top_n=top_n)),
                    "starts": _cycled(starts[u], config.starts_per_feature).tolist(),
                    "world_seed": condition_seed(seed, _EXPERIMENT_KEY, 10 + f, code, 0),
                    "learner_seed": condition_seed(seed, _EXPERIMENT_KEY, 10 + f, code, 1),
                }
            )
    if progress is not None:
        progress.start(sum(len(t["starts"]) for t in tasks))
    cb: ProgressFn | None = None if progress is None else (lambda k, n: progress.advance(n))
    raw = run_agents(run_condition, tasks, workers=workers, progress=cb)
    results = analyse(config, chosen, tasks, raw)
    results.update(
        {
            "format": RESULTS_FORMAT,
            "format_version": 1,
            "experiment": "E5.2 hill climbing (thesis Sec. 5.2, Fig. 5.3-5.5)",
            "scale": scale,
            "seed": seed,
            "workers": workers,
            "config": _config_dict(config),
            "gng": gng_prov,
            "census": census,
            "thesis": THESIS,
            "definitions": DEFINITIONS,
            "feature_rule": _feature_rule(),
            "wall_s": time.perf_counter() - t0,
        }
    )
    if figures:
        results["figures"] = plot_all(results, out, config.map_name, gng_npz, starts)
    write_json(out / "results.json", results)
    return results


def _feature_rule() -> str:
    """The feature-choice paragraph of this module's docstring (plumbing)."""
    doc = __doc__ or ""
    _, sep, tail = doc.partition("**How the five features are chosen**")
    return tail.split("**Start poses**")[0].strip() if sep else "see soda.experiments.e5_2"


def _cycled(p: np.ndarray, n: int) -> np.ndarray:
    """The first ``n`` rows of ``p`` repeated as often as needed (if too few were found)."""
    if len(p) == 0:
        raise ValueError("no start pose was found in a chosen feature's neighbourhood")
    return p[np.arange(n) % len(p)]


def analyse(
    config: HCExperimentConfig,
    chosen: list[dict[str, Any]],
    tasks: list[dict[str, Any]],
    raw: list[dict[str, Any]],
) -> dict[str, Any]:
    """Statistics of the raw climbs (pure): summary rows, per-feature details, must-show."""
    by = {(t["feature"], t["method"]): r for t, r in zip(tasks, raw)}
    n_eval = config.eval_last
    summary, per_feature = [], {}
    for c in chosen:
        u = c["unit"]
        entry: dict[str, Any] = {"choice": c, "methods": {}}
        samples = {}
        for name, _ in methods(config):
            r = by[(u, name)]
            sl = slice(-n_eval, None) if name.startswith("learned") else slice(None)
            samples[name] = {
                k: np.asarray(r[k][sl], dtype=np.float64)
                for k in (
                    "steps",
                    "final_activation",
                    "max_activation",
                    "sampling_steps",
                    "start_activation",
                    "steps_to_max",
                )
            }
        for name, _ in methods(config):
            r, s = by[(u, name)], samples[name]
            fm, fsd, fse = mean_sd_sem(s["final_activation"])
            sm, ssd, sse = mean_sd_sem(s["steps"])
            mm, _, mse = mean_sd_sem(s["max_activation"])
            row = {"feature": u, "method": name, "mean_final_activation": fm, "mean_steps": sm}
            summary.append(row)
            detail = {
                **row,
                "sample": f"last {n_eval} episodes"
                if name.startswith("learned")
                else "all episodes",
                "n": int(s["steps"].size),
                "sd_final_activation": fsd,
                "sem_final_activation": fse,
                "sd_steps": ssd,
                "sem_steps": sse,
                "mean_max_activation": mm,
                "sem_max_activation": mse,
                "mean_start_activation": float(s["start_activation"].mean()),
                "mean_sampling_steps": float(s["sampling_steps"].mean()),
                "median_steps": float(np.median(s["steps"])),
                "mean_steps_to_max": float(s["steps_to_max"].mean()),
                "timeout_rate": float(np.mean(np.array(r["cause"])[sl] == "timeout")),
                "start_winner_rate": float(np.mean(r["start_winner_ok"])),
                "causes": counts(
                    r["cause"][-n_eval:] if name.startswith("learned") else r["cause"]
                ),
                "wall_s": r["wall_s"],
            }
            for base in (_SAMPLING, _MODEL):
                if name != base:
                    detail[f"p_final_vs_{base}"] = welch(
                        s["final_activation"], samples[base]["final_activation"]
                    )[1]
                    detail[f"p_steps_vs_{base}"] = welch(s["steps"], samples[base]["steps"])[1]
            if name.startswith("learned"):
                fa = np.asarray(r["final_activation"], dtype=np.float64)
                detail["learning_curve"] = moving_average(fa, config.smooth).tolist()
                detail["learning_curve_steps"] = moving_average(
                    np.asarray(r["steps"], dtype=np.float64), config.smooth
                ).tolist()
                detail["final_activation_per_episode"] = fa.tolist()
                detail["states"] = r.get("states")
            entry["methods"][name] = detail
        per_feature[str(u)] = entry
    return {
        "summary": summary,
        "features": per_feature,
        "must_show": must_show(summary, f"learned_top{config.bars_top_n}"),
    }


def must_show(summary: list[dict[str, Any]], learned: str = "learned_top4") -> dict[str, Any]:
    """Issue 4's E5.2 claim: learned final activation >= 90 % of sampling's with >= 3x fewer
    steps, per feature and for the mean over features."""
    rows = {(r["feature"], r["method"]): r for r in summary}
    feats = list(dict.fromkeys(r["feature"] for r in summary))
    per = {}
    for u in feats:
        lr, sr = rows[(u, learned)], rows[(u, _SAMPLING)]
        a = lr["mean_final_activation"] / sr["mean_final_activation"]
        st = sr["mean_steps"] / lr["mean_steps"]
        per[str(u)] = {
            "activation_ratio": a,
            "step_ratio": st,
            "holds": bool(a >= 0.9 and st >= 3.0),
        }
    la = np.mean([rows[(u, learned)]["mean_final_activation"] for u in feats])
    sa = np.mean([rows[(u, _SAMPLING)]["mean_final_activation"] for u in feats])
    ls = np.mean([rows[(u, learned)]["mean_steps"] for u in feats])
    ss = np.mean([rows[(u, _SAMPLING)]["mean_steps"] for u in feats])
    cheaper = [u for u, v in per.items() if v["step_ratio"] > 1.0]
    return {
        "learned": learned,
        "per_feature": per,
        "features_holding": [u for u, v in per.items() if v["holds"]],
        "features_cheaper": cheaper,
        "cheaper_on_most_features": len(cheaper) > len(per) / 2,
        "overall_activation_ratio": float(la / sa),
        "overall_step_ratio": float(ss / ls),
        "holds_overall": bool(la / sa >= 0.9 and ss / ls >= 3.0),
        "rule": "activation_ratio = learned / sampling mean final activation >= 0.9 (within "
        "10 % or above) and step_ratio = sampling / learned mean steps >= 3; overall: the "
        "same on the means over the features; cheaper_on_most_features: step_ratio > 1 on more "
        "than half of the features",
    }


def _config_dict(config: HCExperimentConfig) -> dict[str, Any]:
    d = asdict(config)
    d["top_ns"] = list(config.top_ns)
    return d


# --------------------------------------------------------------------------------------------
# Figures (matplotlib imported lazily, Agg canvas)
# --------------------------------------------------------------------------------------------

_COLOURS = {
    _SAMPLING: "#9e9e9e",
    _MODEL: "#e08000",
    "learned_top3": "#6baed6",
    "learned_top4": "#1f4e9c",
    "learned_top5": "#7b3294",
}


def _figure(w: float, h: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    return fig


def _label(c: dict[str, Any]) -> str:
    return f"unit {c['unit']}: {c['role'].split(' ')[0].replace('_', ' ')}"


def plot_all(
    results: dict[str, Any], out: Path, map_name: str, gng_npz: Path, starts: dict[int, np.ndarray]
) -> list[str]:
    """Every figure of E5.2 into ``out``; returns the file names."""
    from soda.learn.gng import HomeostaticGNG
    from soda.sim.mapio import load_map

    grid = load_map(map_name)
    gng = HomeostaticGNG.load(gng_npz)
    paths = [
        plot_features(results, grid, gng, starts, out / "fig5_3_features.png"),
        plot_learning(results, out / "fig5_4_learning.png"),
        plot_bars(results, out / "fig5_5_bars.png"),
    ]
    return [p.name for p in paths]


def plot_features(
    results: dict[str, Any], grid: Any, gng: Any, starts: dict[int, np.ndarray], path: Path
) -> Path:
    """Fig. 5.3: the chosen prototypes (egocentric, sensor-centric) and where they win."""
    from soda.sim.render import map_image

    feats = [e["choice"] for e in results["features"].values()]
    n = len(feats)
    fig = _figure(3.3 * n, 8.6)
    phi = np.arange(180) * math.pi / 179.0
    for k, c in enumerate(feats):
        w = gng.weight(c["unit"])
        ax = fig.add_subplot(3, n, k + 1)
        ex, ey = w * np.cos(phi), w * np.sin(phi)
        ax.fill(np.r_[0, ex, 0], np.r_[0, ey, 0], color="#c6dbef", ec="#08519c", lw=1.0)
        ax.plot([0], [0], "k^", ms=6)
        ax.set_xlim(-8.2, 8.2)
        ax.set_ylim(-0.3, 8.2)
        ax.set_aspect("equal")
        ax.set_title(f"{_label(c)}{' (fallback)' if c['fallback'] else ''}", fontsize=10)
        ax.tick_params(labelsize=7)
        if k == 0:
            ax.set_ylabel("egocentric (m), heading up", fontsize=8)
        ax = fig.add_subplot(3, n, n + k + 1)
        ax.plot(np.arange(180), w, color="#a50f15", lw=1.2)
        ax.axvspan(80, 99, color="#ddd", lw=0)
        ax.set_ylim(0, 8.2)
        ax.set_xlim(0, 179)
        ax.set_xticks([0, 45, 90, 135, 179])
        ax.tick_params(labelsize=7)
        ax.set_title(
            f"centre {c['centre']:.1f} m, side {c['side']:.1f} m, far {c['far']:.1f} m", fontsize=8
        )
        if k == 0:
            ax.set_ylabel("range (m)", fontsize=8)
        ax.set_xlabel("beam (0 right, 90 ahead, 179 left)", fontsize=7)
        ax = fig.add_subplot(3, n, 2 * n + k + 1)
        ax.imshow(map_image(grid), origin="lower", extent=grid.extent, interpolation="nearest")
        p = starts[c["unit"]][:200]
        ax.quiver(
            p[:, 0],
            p[:, 1],
            np.cos(p[:, 2]),
            np.sin(p[:, 2]),
            color="#d62728",
            scale=30,
            width=0.006,
            headwidth=3,
        )
        ax.set_title(
            f"share {100 * c['neighbourhood_share']:.1f} %; {len(p)} of the starts", fontsize=8
        )
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "E5.2 (Fig. 5.3): the five hill-climbing features, chosen by view class (rule in "
        "results.json: feature_rule)\nrows: prototype seen from above (robot at the triangle, "
        "heading up); range vs beam (grey: centre beams); start poses in its neighbourhood"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def plot_learning(results: dict[str, Any], path: Path) -> Path:
    """Fig. 5.4: final activation per episode (moving average) for learned Top-n; sampling's
    mean (thick) +- sd (thin) and the model's mean (dashed) as references."""
    feats = list(results["features"].values())
    n = len(feats)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig = _figure(5.0 * cols, 3.8 * rows)
    for k, e in enumerate(feats):
        ax = fig.add_subplot(rows, cols, k + 1)
        m = e["methods"]
        for name, d in m.items():
            if name.startswith("learned"):
                ax.plot(
                    np.arange(1, len(d["learning_curve"]) + 1),
                    d["learning_curve"],
                    color=_COLOURS.get(name, "k"),
                    lw=1.2,
                    label=f"learned Top-{name[-1]}",
                )
        s = m[_SAMPLING]
        ax.axhline(s["mean_final_activation"], color="k", lw=2.2, label="sampling mean")
        for sign in (-1, 1):
            ax.axhline(
                s["mean_final_activation"] + sign * s["sd_final_activation"],
                color="k",
                lw=0.7,
                label="sampling +- sd" if sign < 0 else None,
            )
        ax.axhline(
            m[_MODEL]["mean_final_activation"],
            color=_COLOURS[_MODEL],
            lw=1.4,
            ls="--",
            label="linear model mean",
        )
        ax.axhline(
            s["mean_start_activation"],
            color="#888",
            lw=1.0,
            ls=":",
            label="start f_i (mean; no climb)",
        )
        ax.set_title(_label(e["choice"]))
        ax.set_xlabel("episode (random start in the neighbourhood)")
        ax.set_ylabel(f"final f_i (moving average, {results['config']['smooth']})")
        ax.set_ylim(0, 1.0)
        if k == 0:
            handles, labels = ax.get_legend_handles_labels()
    if n < rows * cols:  # the legend gets the spare panel
        ax = fig.add_subplot(rows, cols, n + 1)
        ax.axis("off")
        ax.legend(handles, labels, loc="center", fontsize=10)
    else:
        fig.axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle("E5.2 (Fig. 5.4): hill-climbing learning curves, final feature activation")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def plot_bars(results: dict[str, Any], path: Path) -> Path:
    """Fig. 5.5: mean episode length (top, log scale) and mean final activation (bottom),
    +- 1 sem, for sampling, the model and the learned option (Top-4)."""
    learned = results["must_show"]["learned"]
    shown = [_SAMPLING, _MODEL, learned]
    feats = list(results["features"].values())
    x = np.arange(len(feats))
    wdt = 0.27
    fig = _figure(max(8.0, 1.9 * len(feats) + 2), 8.0)
    for row, (key, se_key, label) in enumerate(
        (
            ("mean_steps", "sem_steps", "mean primitive steps per episode (log)"),
            ("mean_final_activation", "sem_final_activation", "mean final activation f_i"),
        )
    ):
        ax = fig.add_subplot(2, 1, row + 1)
        for k, name in enumerate(shown):
            vals = [e["methods"][name][key] for e in feats]
            errs = [e["methods"][name][se_key] or 0.0 for e in feats]
            lab = {"sampling": "sampling (all episodes)", "model": "linear model (all episodes)"}
            bars = ax.bar(
                x + (k - 1) * wdt,
                vals,
                wdt,
                yerr=errs,
                capsize=3,
                color=_COLOURS[name],
                label=lab.get(
                    name, f"learned Top-{name[-1]} (last {results['config']['eval_last']})"
                ),
            )
            for b, v, er in zip(bars, vals, errs):
                ax.annotate(
                    f"{v:.0f}" if row == 0 else f"{v:.2f}",
                    (b.get_x() + b.get_width() / 2, v + er),
                    xytext=(0, 2),
                    textcoords="offset points",
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
        p_key = "p_steps_vs_sampling" if row == 0 else "p_final_vs_sampling"
        for xi, e in zip(x, feats):
            p = e["methods"][learned][p_key]
            ax.annotate(
                f"p = {p:.1e}" if p is not None else "p n/a",
                (xi, 0),
                xytext=(0, -24),
                xycoords=("data", "axes fraction"),
                textcoords="offset points",
                ha="center",
                fontsize=7,
                color="#444",
            )
        med_key = "median_steps" if row == 0 else "mean_max_activation"
        for k, name in enumerate(shown):
            vals = [e["methods"][name].get(med_key) for e in feats]
            ax.plot(
                x + (k - 1) * wdt,
                vals,
                "D" if row == 0 else "o",
                mfc="white",
                mec="k",
                ms=5,
                ls="none",
                label=(
                    "median"
                    if row == 0
                    else "mean maximum f_i over the climb (the thesis's measure)"
                )
                if k == 0
                else None,
            )
        if row == 0:
            from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

            ax.set_yscale("log")
            ax.yaxis.set_major_locator(FixedLocator([5, 10, 20, 50, 100, 200, 500, 1000, 2000]))
            ax.yaxis.set_major_formatter(ScalarFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
        else:
            ax.set_ylim(0, 1.1)
        ax.set_xticks(x)
        ax.set_xticklabels([_label(e["choice"]) for e in feats], fontsize=8)
        ax.set_ylabel(label)
        ax.legend(fontsize=7, loc="upper left", ncol=4)
        ax.margins(y=0.25)
    fig.suptitle(
        "E5.2 (Fig. 5.5): hill-climbing cost and result, +- 1 standard error\n"
        f"(Welch p of learned Top-{learned[-1]} vs sampling under each group)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path
