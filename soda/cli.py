"""The ``soda`` command line: headless work with plain or JSON output.

    soda maps list [--json]
    soda maps render MAP --out FILE.png
    soda maps scan MAP --pose X,Y,THETA_DEG [--noise on|off] [--seed S] [--resolution R] --json
    soda bench sim [--map MAP] [--batch K] [--steps N] [--peer irsim] --json
    soda demo [--map MAP] [--steps N] [--out FILE.png]
    soda explore --map MAP --steps N --seed S --out DIR [--walk a0|tf] [--stop-after N] [--runs R] [--workers W]

MAP is a built-in map name (``soda maps list``) or a path: a ROS YAML, a bare PGM/PNG
(with ``--resolution``; its origin is the lower-left corner as in ROS), a Stage ``.world``
or a ``.vectormap.txt``. SLAM maps usually want ``--unknown-as-wall --close-gaps 0.1``.
Errors are printed as one line naming the problem, with exit status 2.

Other installed packages may add subcommands through the ``soda.commands`` entry-point
group: each entry is a callable taking the subparsers object (``server`` adds ``serve``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from soda.argtypes import non_negative_int, positive_int
from soda.sim.grid import MapError, OccupancyGrid


def _add_map_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--resolution",
        type=float,
        default=None,
        help="metres per pixel for a bare image (or a vector map)",
    )
    p.add_argument(
        "--unknown-as-wall", action="store_true", help="treat unknown cells as walls (SLAM maps)"
    )
    p.add_argument(
        "--thicken", type=float, default=0.0, metavar="M", help="thicken walls by M metres"
    )
    p.add_argument(
        "--close-gaps",
        type=float,
        default=0.0,
        metavar="M",
        help="close gaps in walls up to about 2M metres",
    )


def _load(spec: str, args: argparse.Namespace) -> OccupancyGrid:
    from soda.sim.mapio import load_map

    return load_map(
        spec,
        resolution=args.resolution,
        unknown_as_wall=args.unknown_as_wall,
        thicken_m=args.thicken,
        close_gaps_m=args.close_gaps,
    )


def _parse_pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"pose must be X,Y,THETA_DEG (three numbers), got '{text}'"
        ) from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise argparse.ArgumentTypeError(f"pose values must be finite, got '{text}'")
    return x, y, theta


# -- maps --------------------------------------------------------------------------------


def cmd_maps_list(args: argparse.Namespace) -> int:
    from soda.sim.grid import MapError
    from soda.sim.mapio import builtin_map_names, load_map, user_map_names

    rows = []
    builtin = builtin_map_names()
    for name in builtin + user_map_names():
        try:
            g = load_map(name)
        except MapError as exc:  # a broken user map is named, the others still listed
            print(f"soda maps list: skipped {exc}", file=sys.stderr)
            continue
        rows.append(
            {
                "name": name,
                "builtin": name in builtin,
                "width_m": round(g.width_m, 3),
                "height_m": round(g.height_m, 3),
                "resolution_m": g.resolution,
                "cells": [g.cols, g.rows],
                "targets": sorted((g.meta.get("targets") or {}).keys()),
                "description": str(g.meta.get("description", "")).split(":")[0],
            }
        )
    if args.json:
        print(json.dumps({"maps": rows}, indent=2))
    else:
        print(f"{'name':<10} {'size (m)':<14} {'resolution':<11} {'cells':<12} description")
        for r in rows:
            size = f"{r['width_m']:g} x {r['height_m']:g}"
            cells = f"{r['cells'][0]} x {r['cells'][1]}"
            print(
                f"{r['name']:<10} {size:<14} {r['resolution_m']:<11g} {cells:<12} {r['description']}"
            )
    return 0


def cmd_maps_render(args: argparse.Namespace) -> int:
    from soda.sim.render import render_map

    grid = _load(args.map, args)
    out = render_map(grid, args.out)
    print(f"wrote {out} ({grid.name}, {grid.width_m:g} m x {grid.height_m:g} m)")
    return 0


def cmd_maps_scan(args: argparse.Namespace) -> int:
    from soda.sim.world import BatchWorld

    grid = _load(args.map, args)
    x, y, theta_deg = args.pose
    world = BatchWorld(grid, seed=args.seed)
    free = not bool(world.overlaps(np.array([[x, y]]))[0])
    ranges = world.scan_at((x, y, math.radians(theta_deg)), noise=args.noise == "on")
    doc = {"ranges": [round(float(r), 6) for r in ranges], "pose": [x, y, theta_deg], "free": free}
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"pose ({x:g}, {y:g}, {theta_deg:g} deg) on {grid.name}: {'free' if free else 'NOT free (disc overlaps a wall)'}"
        )
        print(
            f"ranges (m), beam 0 = right ... 179 = left: min {ranges.min():.3f}, max {ranges.max():.3f}"
        )
        print(" ".join(f"{r:.3f}" for r in ranges))
    return 0


# -- bench ---------------------------------------------------------------------------------


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from soda.sim.bench import bench_sim

    grid = _load(args.map, args)
    result = bench_sim(
        grid, batch=args.batch, steps=args.steps, peer=args.peer, repeats=args.repeats
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"{result['map']}: {result['steps_per_s']:,.0f} steps/s (batch {result['batch']}, "
            f"{result['scan_kernel']} scan), baseline bucket walk "
            f"{result['baseline_steps_per_s']:,.0f} steps/s (x{result['ratio_vs_baseline']:.2f}), "
            f"numpy reference {result['reference_steps_per_s']:,.0f} steps/s (x{result['ratio_vs_reference']:.0f})"
        )
        if result["peer_steps_per_s"] is not None:
            print(
                f"ir-sim {result['peer_steps_per_s']:,.0f} steps/s (x{result['ratio_vs_peer']:.0f})"
            )
    return 0


# -- explore -------------------------------------------------------------------------------


def cmd_explore(args: argparse.Namespace) -> int:
    """Feature learning (E4): random A0 walk(s) training Homeostatic-GNG(s), with figures."""
    from rich.progress import TextColumn

    from soda.experiments.e4_features import run_explore, run_many
    from soda.learn.explore import ExploreConfig, map_walk
    from soda.learn.gng import GNGCapacityError, GNGParams
    from soda.progress import progress_bar

    grid = _load(args.map, args)  # fails early, with one line, on a bad map
    config = ExploreConfig(
        steps=args.steps,
        seed=args.seed,
        gng=GNGParams(error_threshold=args.error_threshold),
        stop_after=args.stop_after,
        start=args.start,
        walk=args.walk if args.walk is not None else map_walk(grid),
    )
    load_options = {
        "resolution": args.resolution,
        "unknown_as_wall": args.unknown_as_wall,
        "thicken_m": args.thicken,
        "close_gaps_m": args.close_gaps,
    }
    network = TextColumn(
        "units {task.fields[units]:>4}  edges {task.fields[edges]:>4}  "
        "mean error {task.fields[err]}"
    )
    try:
        with progress_bar(network) as bar:

            def show(task, p):
                err = f"{p.quantisation_error:.3f}"
                bar.update(task, completed=p.step, units=p.units, edges=p.edges, err=err)

            if args.runs == 1:
                task = bar.add_task(
                    f"explore {grid.name}", total=args.steps, units=2, edges=0, err="-"
                )

                def one(p):
                    show(task, p)

                s = run_explore(args.map, load_options, config, args.out, one, not args.no_figure)
                runs = [s]
            else:
                tasks = [
                    bar.add_task(
                        f"run {k:02d} seed {args.seed + k}",
                        total=args.steps,
                        units=2,
                        edges=0,
                        err="-",
                    )
                    for k in range(args.runs)
                ]

                def many(k, p):
                    show(tasks[k], p)

                doc = run_many(
                    args.map,
                    load_options,
                    config,
                    args.out,
                    args.runs,
                    args.workers,
                    many,
                    not args.no_figure,
                )
    except GNGCapacityError as exc:
        raise ValueError(str(exc)) from None
    if args.runs == 1:
        (s,) = runs
        how = (
            f"stopped early: no unit added for {args.stop_after} steps"
            if s["stopped_early"]
            else "done"
        )
        print(
            f"{s['map']}: {s['steps']:,} steps ({how}), {s['units']} units, {s['edges']} edges, "
            f"mean error {s['quantisation_error']:.3f} (whole walk {s['coverage_error']:.3f}), "
            f"{s['wall_s']:.1f} s; wrote {args.out}/gng.npz, explore.json"
            + ("" if args.no_figure else ", prototypes.png, walk.png")
        )
    else:
        u = doc["units"]
        print(
            f"{doc['map']}: {args.runs} runs, units mean {u['mean']:.1f} std {u['std']:.1f} "
            f"min {u['min']:g} max {u['max']:g} (per run {u['per_run']}); "
            f"wrote {args.out}/run-XX/ and {args.out}/summary.json"
        )
    return 0


# -- demo ----------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    """A headless random walk: the robot wanders with primitive actions; its trail is drawn."""
    from rich.progress import Progress

    from soda.sim.motor import A0
    from soda.sim.poses import default_start
    from soda.sim.render import render_map
    from soda.sim.world import BatchWorld

    grid = _load(args.map, args)
    world = BatchWorld(grid, seed=args.seed)
    world.reset([default_start(grid)])
    rng = np.random.default_rng(args.seed)
    chunk = 1000
    trail, stalls = [], 0
    t0 = time.perf_counter()
    with Progress(transient=True) as progress:
        task = progress.add_task(f"random walk on {grid.name}", total=args.steps)
        for start in range(0, args.steps, chunk):
            n = min(chunk, args.steps - start)
            for a in rng.integers(0, 4, n):
                r = world.step_motor(A0[[a]])
                stalls += int(r.stall[0])
                trail.append(r.poses[0].copy())
            progress.update(task, advance=n)
    elapsed = time.perf_counter() - t0
    out = render_map(
        grid,
        args.out,
        poses=[world.poses[0]],
        trail=np.array(trail),
        scan={"pose": world.poses[0].tolist(), "ranges": world.ranges[0]},
        title=f"{grid.name}: random walk of {args.steps} primitive steps",
    )
    print(
        f"{args.steps} steps in {elapsed:.1f} s, {stalls} stalls; final pose "
        f"({world.poses[0, 0]:.2f}, {world.poses[0, 1]:.2f}, {math.degrees(world.poses[0, 2]):.0f} deg); wrote {out}"
    )
    return 0


def cmd_compile(args: argparse.Namespace) -> int:
    from soda.precompile import cache_dir, precompile

    t0 = time.perf_counter()
    parts = precompile(args.workers)
    took = ", ".join(f"{name} {s:.0f} s" for name, s in parts.items())
    print(f"compiled into {cache_dir()} in {time.perf_counter() - t0:.0f} s ({took})")
    return 0


# -- parser ----------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="soda", description="SODA Lab: simulator, learners and experiments"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    maps = sub.add_parser("maps", help="built-in and user maps").add_subparsers(
        dest="maps_command", required=True
    )
    p = maps.add_parser("list", help="built-in maps with size and resolution")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_maps_list)
    p = maps.add_parser("render", help="a picture of a map with its targets and start poses")
    p.add_argument("map")
    p.add_argument("--out", required=True, type=Path)
    _add_map_options(p)
    p.set_defaults(func=cmd_maps_render)
    p = maps.add_parser("scan", help="the laser scan at a pose")
    p.add_argument("map")
    p.add_argument(
        "--pose",
        required=True,
        type=_parse_pose,
        help="X,Y,THETA_DEG (metres, degrees CCW from +x)",
    )
    p.add_argument("--noise", choices=("on", "off"), default="on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    _add_map_options(p)
    p.set_defaults(func=cmd_maps_scan)

    bench = sub.add_parser("bench", help="speed benchmarks").add_subparsers(
        dest="bench_command", required=True
    )
    p = bench.add_parser("sim", help="simulator steps per second vs a numpy reference and ir-sim")
    p.add_argument("--map", default="tmaze")
    p.add_argument("--batch", type=positive_int, default=1)
    p.add_argument(
        "--steps", type=positive_int, default=100_000, help="robot-steps to time (compiled kernel)"
    )
    p.add_argument("--repeats", type=positive_int, default=3)
    p.add_argument("--peer", choices=("irsim",), default=None)
    p.add_argument("--json", action="store_true")
    _add_map_options(p)
    p.set_defaults(func=cmd_bench_sim)

    p = sub.add_parser(
        "compile",
        help="compile the kernels into numba's cache now, so that first runs and tests do not",
    )
    p.add_argument("--workers", type=positive_int, default=2, help="processes (default: 2)")
    p.set_defaults(func=cmd_compile)

    p = sub.add_parser("demo", help="headless demo: a random walk with primitive actions, drawn")
    p.add_argument("--map", default="tmaze")
    p.add_argument("--steps", type=positive_int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("soda-demo.png"))
    _add_map_options(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "explore",
        help="feature learning: a random walk (A0 or TF macros) training a Homeostatic-GNG "
        "(thesis Sec. 4.2-4.3)",
    )
    p.add_argument("--map", default="tmaze")
    p.add_argument(
        "--steps",
        type=positive_int,
        default=500_000,
        help="primitive steps to walk (thesis: 500,000 in the T-Maze)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the (first) run")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument(
        "--stop-after",
        type=positive_int,
        default=None,
        metavar="N",
        help="stop once no unit was added for N steps (thesis Sec. 7.4)",
    )
    p.add_argument("--runs", type=positive_int, default=1, help="independent runs, seeds S..S+R-1")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="processes for --runs (default: all cores)",
    )
    p.add_argument(
        "--start",
        choices=("map", "random"),
        default="map",
        help="start at the map's first start pose, or at a free pose drawn from the seed",
    )
    p.add_argument(
        "--walk",
        choices=("a0", "tf"),
        default=None,
        help="a0: a random primitive action every step (Sec. 4.2); tf: a random walk over "
        "open-loop TF macros (Sec. 4.3); default: the map's (aces4: tf, else a0)",
    )
    p.add_argument(
        "--error-threshold",
        type=float,
        default=0.005,  # GNGParams' default; not imported here (keeps numba out of --help)
        metavar="E",
        help="Homeostatic-GNG growth threshold on mean(beta E) (thesis: 0.005, the '0.5 %%')",
    )
    p.add_argument("--no-figure", action="store_true", help="skip prototypes.png and walk.png")
    _add_map_options(p)
    p.set_defaults(func=cmd_explore)

    from soda.experiments.commands import add_experiment_parser
    from soda.experiments.nav_commands import add_bench_agent_parser, add_navigation_parser

    add_experiment_parser(sub)  # soda experiment tf|hc (Ch. 5)
    add_navigation_parser(sub)  # soda experiment tmaze|ablation|aces (Ch. 6)
    add_bench_agent_parser(bench)  # soda bench agent

    # Commands other packages add (the web lab's `serve`), so the library never imports them.
    for entry in entry_points(group="soda.commands"):
        entry.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (MapError, ValueError, ImportError) as exc:
        print(f"soda: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
