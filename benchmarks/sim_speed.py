"""Simulator speed on the built-in and real maps, side by side in one run.

    .venv/bin/python benchmarks/sim_speed.py [--steps N] [--no-peer]

For each map and batch size, one ``soda bench sim`` measurement (see ``soda/sim/bench.py``):
the compiled full step with the map's default scan kernel, the same step with the baseline
bucket-walk kernel, the numpy reference and ir-sim over the same walls, all in this
process, so the ratios compare like with like. Prints a Markdown table for
``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from realmaps import REAL_MAPS, shared_maps_folder

from soda.sim.bench import bench_sim
from soda.sim.mapio import load_map
from soda.sim.peers import irsim_available


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--no-peer", action="store_true")
    args = parser.parse_args()
    peer = None if args.no_peer or not irsim_available() else "irsim"
    aces_kwargs = next(m[1] for m in REAL_MAPS if m[0] == "aces.pgm")
    maps = [("tmaze", {}), ("aces4", {})]
    if (shared_maps_folder() / "aces.pgm").exists():
        maps.append((str(shared_maps_folder() / "aces.pgm"), aces_kwargs))
    print(f"python {platform.python_version()}, {platform.machine()}, one core per measurement\n")
    print(
        "| map | segments | batch | kernel | steps/s | us/step | baseline (bucket walk) steps/s "
        "| x baseline | numpy reference steps/s | x reference | ir-sim steps/s | x ir-sim |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for spec, kwargs in maps:
        grid = load_map(spec, **kwargs)
        for batch in (1, 64):
            r = bench_sim(grid, batch=batch, steps=args.steps, peer=peer if batch == 1 else None)
            peer_cells = (
                ("-", "-")
                if r["peer_steps_per_s"] is None
                else (f"{r['peer_steps_per_s']:,.0f}", f"{r['ratio_vs_peer']:.0f}")
            )
            print(
                f"| {grid.name} | {r['wall_segments']} | {batch} | {r['scan_kernel']} "
                f"| {r['steps_per_s']:,.0f} | {r['us_per_step']:.1f} "
                f"| {r['baseline_steps_per_s']:,.0f} | {r['ratio_vs_baseline']:.2f} "
                f"| {r['reference_steps_per_s']:,.0f} | {r['ratio_vs_reference']:.0f} | {peer_cells[0]} | {peer_cells[1]} |"
            )


if __name__ == "__main__":
    main()
