"""``soda experiment tf|hc|coverage``: the Chapter-4/5 experiments from the command line.

    soda experiment tf --scale quick|full --seed S --out DIR [--workers N] [--gng PATH]
    soda experiment hc --scale quick|full --seed S --out DIR [--workers N] [--gng PATH]
    soda experiment coverage --scale quick|full --out DIR [--workers N] [--seeds N]
    soda experiment funnel --scale quick|full --out DIR [--gng PATH]

``coverage`` applies Sec. 4.2's rule for the growth threshold (``coverage``: the largest
threshold whose networks cover every view class, over ``--seeds`` explorations). ``funnel``
measures whether the HC step concentrates where actions end (``funnel``).

``tf`` is E5.1 (``e5_1_trajectory_following``), ``hc`` E5.2 (``e5_2_hill_climbing``).
``--scale full`` is the thesis's size (2000 episodes per start / 2000 starts per feature,
a GNG from 500,000 exploration steps), ``quick`` a few minutes on two cores (what CI runs).
Without ``--gng`` the GNG is trained from the seed and cached as ``DIR/gng.npz``.
``--workers N`` runs independent conditions in N processes; the results do not depend on N.
Writes ``DIR/results.json`` and the figures; prints the summary table.

Plumbing: ``add_experiment_parser`` plugs the command into ``soda``'s parser; ``main(argv)``
runs it alone (``python -m soda.experiments.commands tf --scale quick --out DIR``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from soda.argtypes import add_hc_stop, non_negative_int, positive_int

SCALE_CHOICES = ("quick", "full", "tiny")
"""``tiny`` (hidden from --help) is the smoke tests' size."""


def configure(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The experiment command's arguments on ``p``."""
    p.add_argument(
        "which",
        choices=("tf", "hc", "coverage", "funnel"),
        help="tf: E5.1 trajectory following (Sec. 5.1); hc: E5.2 hill climbing (Sec. 5.2); "
        "coverage: Sec. 4.2's rule for the GNG growth threshold; funnel: does HC concentrate "
        "where A1 actions end",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=None,
        help="coverage: explorations per threshold instead of the scale's",
    )
    p.add_argument(
        "--scale",
        choices=SCALE_CHOICES,
        default="quick",
        metavar="{quick,full}",
        help="full: the thesis's size; quick: a few minutes on two cores (default)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="experiment seed")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="processes for independent conditions (results do not depend on it)",
    )
    p.add_argument(
        "--gng",
        default=None,
        metavar="PATH",
        help="a saved GNG (NAME.npz); default: train one from the seed, cached in --out",
    )
    add_hc_stop(p.add_argument)
    p.set_defaults(func=cmd_experiment)
    return p


def add_experiment_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``experiment`` to ``soda``'s sub-commands; returns its parser."""
    p = subparsers.add_parser(
        "experiment",
        help="thesis Ch. 5 experiments: tf (E5.1 trajectory following), hc (E5.2 hill climbing)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    return configure(p)


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run E5.1 or E5.2 at the requested scale; print the summary."""
    from dataclasses import replace

    from rich.console import Console
    from rich.table import Table

    from soda.experiments import e5_1_trajectory_following as e51
    from soda.experiments import e5_2_hill_climbing as e52
    from soda.progress import ExperimentBar, progress_bar

    if args.which == "coverage":
        return _cmd_coverage(args)
    if args.which == "funnel":
        return _cmd_funnel(args)
    kw = {"seed": args.seed, "workers": args.workers, "gng_path": args.gng, "scale": args.scale}
    with progress_bar() as bar:
        if args.which == "tf":
            res = e51.run_tf_experiment(
                e51.SCALES[args.scale], args.out, progress=ExperimentBar(bar, "E5.1 TF"), **kw
            )
        else:
            cfg = e52.SCALES[args.scale]
            if getattr(args, "hc_stop", None):
                cfg = replace(cfg, hc=replace(cfg.hc, stop=args.hc_stop))
            res = e52.run_hc_experiment(
                cfg,
                args.out,
                progress=ExperimentBar(bar, "E5.2 HC"),
                log=lambda s: bar.console.print(s, highlight=False),
                **kw,
            )
    out = Console()
    table = Table(title=res["experiment"] + f", scale {args.scale}, seed {args.seed}")
    cols = list(res["summary"][0])
    for c in cols:
        table.add_column(c, justify="left" if c in ("start", "method") else "right")
    for row in res["summary"]:
        table.add_row(*(_fmt(row[c]) for c in cols))
    out.print(table)
    ms = res["must_show"]
    if args.which == "tf":
        out.print(
            f"must-show: learned longer (p < 0.01) from {ms['learned_longer_p_lt_0.01']} "
            f"(holds: {ms['holds_longer_from_2_of_3']}); tighter end points from "
            f"{ms['learned_tighter_endpoints']} (all: {ms['holds_tighter']})"
        )
    else:
        out.print(
            f"must-show ({ms['learned']} vs sampling): activation ratio "
            f"{ms['overall_activation_ratio']:.2f}, step ratio {ms['overall_step_ratio']:.1f} "
            f"(holds overall: {ms['holds_overall']}; per feature: {ms['features_holding']})"
        )
    g = res["gng"]
    out.print(
        f"GNG {g['source']}: {g['n_units']} units, sigma {g['sigma_m']:.2f} m; "
        f"{res['wall_s']:.0f} s; wrote {args.out}/results.json and {', '.join(res['figures'])}"
    )
    return 0


def _cmd_coverage(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from soda.experiments import coverage

    cfg = coverage.SCALES[args.scale]
    if args.seeds:
        cfg = replace(cfg, seeds=args.seeds)
    res = coverage.run_coverage(
        cfg, args.out, seed=args.seed, workers=args.workers, scale=args.scale
    )
    for r in res["summary"]:
        print(
            f"threshold {r['threshold']:g}: {r['units_mean']:.1f} units ({r['units_min']}-"
            f"{r['units_max']}), class-complete {r['class_complete_count']}/{r['networks']}"
            f" (missing: {', '.join(r['missing_classes']) or 'none'}), q95 relative error "
            f"{r['q95_relative_error_mean']:.3f}"
        )
    print(
        f"rule threshold: {res['rule_threshold']}; {res['wall_s']:.0f} s; wrote {args.out}/results.json"
    )
    return 0


FUNNEL_SCALES = {"full": (500_000, 300), "quick": (100_000, 60), "tiny": (5000, 3)}
"""``soda experiment funnel``: (GNG exploration steps, random starts) per scale."""


def _cmd_funnel(args: argparse.Namespace) -> int:
    from soda.experiments.e5_common import provide_gng
    from soda.experiments.funnel import run_funnel

    gng_steps, starts = FUNNEL_SCALES[args.scale]
    npz, _ = provide_gng(args.out, steps=gng_steps, seed=args.seed, gng_path=args.gng)
    res = run_funnel(npz, args.out, starts=starts, seed=args.seed)
    print(f"GNG {res['gng_units']} units, {starts} starts x 4 actions")
    for m, r in res["climbers"].items():
        print(
            f"{m:9s} end spread {_fmt(r['end_spread_m'])} m (per TF-end winner "
            f"{_fmt(r['end_spread_by_k_m'])} m); climb moved {r['hc_moved_m']:.3f} m, f gain "
            f"{r['f_gain']:.3f}; {r['mean_steps']:.0f} steps per action"
        )
    print(f"{res['wall_s']:.0f} s; wrote {args.out}/results.json")
    return 0


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e-3 and v != 0 else f"{v:.3f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    """Run the command alone: ``python -m soda.experiments.commands tf --out DIR ...``."""
    parser = configure(
        argparse.ArgumentParser(prog="soda experiment", description=__doc__.split("\n\n")[0])
    )
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, ImportError, OSError) as exc:
        print(f"soda experiment: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
