"""Two source trees' navigation agents side by side in one process, their episodes
interleaved, so that whatever the machine does to its speed hits both alike.

    .venv/bin/python benchmarks/ab_trees.py TREE_A TREE_B [--kind TF] [--rounds 12]

Why: separate benchmark processes do not compare on a VM whose vCPUs run at different
speeds at the same moment. On the 2-core machine of 2026-12-24, two ``soda bench agent``
runs side by side measured the simulator alone at 2.76 and 4.26 us a step, and a process's
speed was mostly where the scheduler put it: an A/B of separate processes backed out a
change that, measured here, is 6-9 % faster (docs/benchmarks.md, "Measured again").

How: each tree's ``soda/`` is copied into a temporary folder as package ``soda_a`` or
``soda_b`` (its imports rewritten), both compile into a temporary numba cache (a few
minutes), and each builds the agents of ``soda bench agent --units N --agents K`` (the
same built feature map, the same seeds). Then every round runs one episode of every agent
of each tree, A first in even rounds and B first in odd ones, and sums each tree's CPU
time (``time.process_time``). Trees whose agents are bit-identical take the same steps,
which it checks and prints. The same tree twice differs by about 2 % (where each copy's
code lies): smaller differences cannot be told apart. Not part of the tests.

The kernels are compiled into the temporary cache by a first process, and this one loads
them from it, as ``soda bench agent`` and every run load theirs from ``soda compile``'s
cache. Compiled in the measuring process itself (``--in-process``, the only way before
2026-12-24 night) the same code can run faster: the tree before the option runs were
inlined ran TF agents at 4.05-4.11 us a step compiled in-process and at 4.60-4.72 loaded
from its cache, so ``--in-process`` saw that inlining as 2 % where the bench saw 15-18 %
(docs/benchmarks.md, "The bench agent's two halves, interleaved").
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

_IMPORT = re.compile(r"\bsoda(?=\.[A-Za-z_]|\s|$|,|\))")
"""``soda`` as a package name (``soda.learn``, ``import soda``), not in ``soda/TMaze-v0``."""


def _copy_as(tree: Path, name: str, into: Path) -> None:
    """``tree/soda`` as package ``into/name``, every reference to ``soda`` renamed."""
    dst = into / name
    shutil.copytree(tree / "soda", dst, ignore=shutil.ignore_patterns("__pycache__"))
    for path in dst.rglob("*.py"):
        path.write_text(_IMPORT.sub(name, path.read_text()))


def _team(name: str, kind: str, units: int, agents: int) -> list:
    """The agents of ``soda bench agent --kind kind --units units --agents agents``, built
    by package ``name``, each after one episode (which compiles the kernels)."""
    nav_commands = importlib.import_module(f"{name}.experiments.nav_commands")
    navigation = importlib.import_module(f"{name}.learn.navigation")
    options = importlib.import_module(f"{name}.learn.options")
    grid = importlib.import_module(f"{name}.sim.mapio").load_map("tmaze")
    task = importlib.import_module(f"{name}.sim.env").resolve_task(grid)
    percept = options.Percept(nav_commands._benchmark_features(grid, units, 0))
    team = [navigation.NavigationAgent(grid, task, percept, kind, i) for i in range(agents)]
    for agent in team:
        agent.run_episode()
    return team


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs=2, type=Path, help="two checkouts (folders holding soda/)")
    ap.add_argument("--kind", default="TF", choices=("TF", "A1", "A0"))
    ap.add_argument("--units", type=int, default=91)
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="time the kernels as compiled in this process (before 2026-12-24 the only way); "
        "by default a first process compiles them into the cache and this one loads them, "
        "as `soda bench agent` and every run do",
    )
    ap.add_argument("--prepared", type=Path, help=argparse.SUPPRESS)  # the compiling process
    args = ap.parse_args()
    tmp = args.prepared or Path(tempfile.mkdtemp(prefix="soda-ab-trees-"))
    os.environ["NUMBA_CACHE_DIR"] = str(tmp / "numba")  # before either package loads numba
    os.environ.setdefault("SODA_MAPS_DIR", str(args.trees[0].resolve() / "maps"))
    names = ("soda_a", "soda_b")
    try:
        if args.prepared is None:
            for tree, name in zip(args.trees, names):
                _copy_as(tree.resolve(), name, tmp)
            if not args.in_process:  # compile into the cache in a process of its own
                subprocess.run([sys.executable, *sys.argv, "--prepared", str(tmp)], check=True)
        sys.path.insert(0, str(tmp))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # each copy registers the same Gymnasium ids
            teams = [_team(name, args.kind, args.units, args.agents) for name in names]
        if args.prepared is not None:
            return
        cpu, steps = [0.0, 0.0], [0, 0]
        for r in range(args.rounds):
            for k in (0, 1) if r % 2 == 0 else (1, 0):
                c0 = sum(agent.clock for agent in teams[k])
                t0 = time.process_time()
                for agent in teams[k]:
                    agent.run_episode()
                cpu[k] += time.process_time() - t0
                steps[k] += sum(agent.clock for agent in teams[k]) - c0
        us = [1e6 * c / s for c, s in zip(cpu, steps)]
        for tree, u, s in zip(args.trees, us, steps):
            print(f"{tree}: {args.kind}, {s:,} steps, {u:.3f} us a step")
        print(f"B / A time a step: {us[1] / us[0]:.4f}; the same steps: {steps[0] == steps[1]}")
    finally:
        if args.prepared is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
