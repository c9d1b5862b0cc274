"""What the Chapter-5 experiments (E5.1 trajectory following, E5.2 hill climbing) share.

- **The feature set** they run on: a Homeostatic-GNG from the thesis's exploration (Sec. 4.2:
  a uniformly random A0 walk in the T-Maze, every scan trained on), either given
  (``--gng PATH``) or trained here from the experiment's seed and cached in the output folder
  (``DIR/gng.npz`` + ``DIR/gng.json``), so an experiment is reproducible from nothing. The
  options learn on a *frozen* feature set (Sec. 5.1-5.2).
- **Conditions in parallel**: independent conditions (a start x a method, a feature x a
  method) run through the one runner (``runner.run_agents``), in this process or in
  spawn-context worker processes. Every
  condition seeds its world and learner from ``condition_seed(seed, *key)`` alone and results
  are gathered in condition order, so the numbers do not depend on the number of workers.
- **Statistics**, one formula each (the experiments copy them into ``results.json``):

      mean        = (1/n) sum x_k
      sd          = sqrt(sum (x_k - mean)^2 / (n - 1))                   (sample, ddof = 1)
      sem         = sd / sqrt(n)
      welch p     = two-sided p of Welch's unequal-variance t-test (scipy ``ttest_ind``,
                    ``equal_var=False``); 1.0 when both samples are constant and equal, 0.0
                    when both are constant and differ (scipy returns NaN there)
      spread      = mean over the n(n-1)/2 pairs k < l of ||p_k - p_l|| (end points, m)
      spread sem  = jackknife standard error of ``spread``:
                    sqrt((n-1)/n sum_k (spread_(-k) - mean_k spread_(-k))^2)
      moving avg  = trailing mean over episodes max(0, e - w + 1) .. e (window w)
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

STAT_DEFINITIONS = {
    "mean": "arithmetic mean (1/n) sum x_k",
    "sd": "sample standard deviation sqrt(sum (x_k - mean)^2 / (n - 1))",
    "sem": "standard error of the mean, sd / sqrt(n)",
    "p_value": "two-sided p of Welch's t-test (scipy.stats.ttest_ind, equal_var=False); 1.0 "
    "if both samples are constant and equal, 0.0 if both are constant and differ",
    "moving_average": "trailing mean over the last w episodes (fewer at the start)",
}

ProgressFn = Callable[[int, int], None]
"""``progress(condition index, units of work just finished)``."""


# --------------------------------------------------------------------------------------------
# Statistics (pure)
# --------------------------------------------------------------------------------------------


def condition_seed(seed: int, *key: int) -> int:
    """A non-negative 32-bit seed that depends only on the experiment seed and the key."""
    return int(np.random.SeedSequence([int(seed), *map(int, key)]).generate_state(1)[0])


def mean_sd_sem(x: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """(mean, sd (ddof = 1; 0 for one value), sem)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return math.nan, math.nan, math.nan
    sd = float(a.std(ddof=1)) if a.size > 1 else 0.0
    return float(a.mean()), sd, sd / math.sqrt(a.size)


def welch(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """(t, two-sided p) of Welch's t-test of ``a`` against ``b``; see the module docstring."""
    from scipy import stats

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        same = a[0] == b[0]
        return (0.0, 1.0) if same else (math.copysign(math.inf, a[0] - b[0]), 0.0)
    res = stats.ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def mean_pairwise_distance(points: np.ndarray) -> float:
    """Mean Euclidean distance over all unordered pairs of the rows of ``points`` (n, d)."""
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    if n < 2:
        return math.nan
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    return float(d[np.triu_indices(n, 1)].mean())


def pairwise_spread(points: np.ndarray) -> tuple[float, float]:
    """(mean pairwise distance, its jackknife standard error) of the rows of ``points``."""
    p = np.asarray(points, dtype=np.float64)
    n = p.shape[0]
    if n < 3:
        return mean_pairwise_distance(p), math.nan
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))
    total = d.sum() / 2.0
    row = d.sum(axis=1)
    # Leaving point k out removes its n - 1 distances; (n-1)(n-2)/2 pairs remain.
    loo = (total - row) / ((n - 1) * (n - 2) / 2.0)
    se = math.sqrt((n - 1) / n * float(((loo - loo.mean()) ** 2).sum()))
    return float(total / (n * (n - 1) / 2.0)), se


def moving_average(x: Sequence[float] | np.ndarray, w: int) -> np.ndarray:
    """Trailing mean over the last ``w`` values (fewer at the start); same length as ``x``."""
    a = np.asarray(x, dtype=np.float64)
    if a.size == 0:
        return a
    w = max(1, int(w))
    c = np.concatenate([[0.0], np.cumsum(a)])
    idx = np.arange(1, a.size + 1)
    lo = np.maximum(0, idx - w)
    return (c[idx] - c[lo]) / (idx - lo)


def counts(values: Iterable[Any]) -> dict[str, int]:
    """How often each value occurs, keyed by its ``str``, most frequent first (ties in order
    of first occurrence): the termination causes and start features of E5's rows."""
    return dict(Counter(str(v) for v in values).most_common())


def rounded(x: Any, digits: int = 6) -> Any:
    """JSON-ready copy of ``x``, floats to ``digits`` significant digits (a p-value of 1e-35
    stays 1e-35), arrays as lists, NaN and inf as None."""
    if isinstance(x, dict):
        return {str(k): rounded(v, digits) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [rounded(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return rounded(x.tolist(), digits)
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        v = float(x)
        return float(f"{v:.{digits}g}") if math.isfinite(v) else None
    return x


# --------------------------------------------------------------------------------------------
# The feature set (files: plumbing)
# --------------------------------------------------------------------------------------------


def _sha1(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()[:16]


def provide_gng(
    out_dir: Path,
    *,
    steps: int,
    seed: int,
    map_name: str = "tmaze",
    gng_path: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    params: Any = None,
    walk: str = "a0",
) -> tuple[Path, dict[str, Any]]:
    """The GNG an experiment runs on: (path of its ``.npz``, provenance for ``results.json``).

    ``gng_path`` given: that network, as is. Otherwise ``out_dir/gng`` if it was trained
    here before with the same map, steps, seed and thesis parameters (``"source": "cached"``),
    else a fresh exploration (``soda.learn.explore``, thesis defaults, ``steps`` steps, this
    seed) saved there (``"source": "trained"``). ``progress(step, total)`` follows training.
    ``params`` (a ``GNGParams``) replaces the thesis's GNG parameters (e.g. another growth
    threshold); ``walk`` is ``ExploreConfig.walk`` ("tf": the ACES walk over TF macros,
    Sec. 4.3); the cache key includes both.
    """
    from soda.learn.explore import ExploreConfig, explore
    from soda.learn.features import check_fits_laser
    from soda.learn.gng import GNGParams, HomeostaticGNG
    from soda.learn.saved import pair_paths
    from soda.sim.laser import LaserParams
    from soda.sim.mapio import load_map

    if gng_path is not None:
        gng = HomeostaticGNG.load(gng_path)
        check_fits_laser(gng.dim, LaserParams().n_beams)  # the experiments' robot
        json_path, npz = pair_paths(gng_path)
        meta = json.loads(json_path.read_text())
        prov = {
            "source": "given",
            "path": str(npz.resolve()),
            "saved_provenance": meta.get("provenance"),
        }
        return npz, {**prov, **_gng_facts(gng, npz)}

    out_dir.mkdir(parents=True, exist_ok=True)
    base = out_dir / "gng"
    npz, js = base.with_name("gng.npz"), base.with_name("gng.json")
    params = params if params is not None else GNGParams()
    want = {
        "map": map_name,
        "steps": int(steps),
        "seed": int(seed),
        "params": asdict(params),
        "walk": walk,
    }
    if npz.is_file() and js.is_file():
        try:
            saved = json.loads(js.read_text()).get("provenance", {})
            # A network saved before walks had a name came from the A0 walk.
            if {k: saved.get(k, "a0" if k == "walk" else None) for k in want} == want:
                gng = HomeostaticGNG.load(base)
                prov = {"source": "cached", "path": str(npz.resolve()), **saved}
                return npz, {**prov, **_gng_facts(gng, npz)}
        except (OSError, ValueError):
            pass  # unreadable cache: train again
    grid = load_map(map_name)
    config = ExploreConfig(steps=int(steps), seed=int(seed), gng=params, walk=walk)

    def report(p: Any) -> None:
        if progress is not None:
            progress(p.step, p.total)

    t0 = time.perf_counter()
    res = explore(grid, config, report)
    summary = res.summary()
    saved = {
        **want,
        "exploration": (
            "random walk over open-loop TF macros (Sec. 4.3)"
            if walk == "tf"
            else "uniformly random A0 walk (Sec. 4.2)"
        )
        + " from the map's first start pose, GNG trained on every scan (soda.learn.explore)",
        "explore_summary": {
            k: summary[k]
            for k in (
                "units",
                "edges",
                "units_added",
                "units_deleted",
                "quantisation_error",
                "coverage_error",
                "visited_fraction",
            )
        },
        "explore_wall_s": time.perf_counter() - t0,
    }
    res.gng.save(base, provenance=rounded(saved))
    return npz, {
        "source": "trained",
        "path": str(npz.resolve()),
        **rounded(saved),
        **_gng_facts(res.gng, npz),
    }


def _gng_facts(gng: Any, npz: Path) -> dict[str, Any]:
    return {
        "n_units": gng.n_units,
        "n_edges": gng.n_edges,
        "gng_steps": gng.steps,
        "sigma_m": float(gng.mean_edge_length),
        "sha1": _sha1(npz),
    }


def write_json(path: Path, doc: dict[str, Any]) -> Path:
    """``doc`` as indented JSON (NaN/inf as null, floats to 6 significant digits)."""
    path.write_text(json.dumps(rounded(doc), indent=1) + "\n")
    return path
