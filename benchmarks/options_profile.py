"""Where an options agent's (TF, A1) primitive step goes: cProfile's time by part.

    .venv/bin/python benchmarks/options_profile.py [--kind TF|A1] [--units 91] [--episodes 2]

One learning agent on the T-Maze (the map's first task, time-out 10,000 steps) over the
feature map ``soda bench agent --units N`` builds (N distinct scans of a random A0 walk),
one warm-up episode, then ``--episodes`` episodes under cProfile. Prints a Markdown table
for ``docs/benchmarks.md``: each part's ``tottime`` in microseconds per primitive step.
The profiler inflates every Python call, so the parts' shares are the point, not the sum.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

from soda.experiments.nav_commands import _benchmark_features
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map

PARTS = {
    "simulator kernel (`step_batch`, or `_step_packed` around it)": [
        "world.py:step_batch",
        "world.py:_step_packed",
    ],
    "`BatchWorld.step` shell": ["world.py:step"],
    "goal watch (`GoalWatch.step`)": ["navigation.py:step"],
    "Top-n kernel (`options.observe`)": ["options.py:observe"],
    "percept, Python side (`Percept.__call__`, `winner`)": [
        "options.py:__call__",
        "options.py:buffer",
        "options.py:winner",
    ],
    "option learners' `SarsaLambda.update` (Python side)": [
        "sarsa.py:update",
        "sarsa.py:_grow_traces",
        "~:<built-in method numpy.fromiter>",
    ],
    "the compiled trace backup (`sarsa.backup`)": ["sarsa.py:backup"],
    "`SarsaLambda.select`": ["sarsa.py:select", "sarsa.py:epsilon"],
    "the option loops (TF, HC steppers)": [
        "trajectory_following.py:steps",
        "hill_climbing.py:steps",
        "hill_climbing.py:k_markov_stop",
    ],
    "generators between them (`cut_off`, `_counted`, `act_steps`, ...)": [
        "navigation.py:cut_off",
        "high_level.py:_counted",
        "navigation.py:act_steps",
        "high_level.py:steps",
        "navigation.py:_options_episode_steps",
        "navigation.py:episode_steps",
        "~:<built-in method builtins.next>",
    ],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kind", choices=("TF", "A1"), default="A1")
    ap.add_argument("--units", type=int, default=91)
    ap.add_argument("--episodes", type=int, default=2)
    args = ap.parse_args()
    grid = load_map("tmaze")
    task = resolve_task(grid)
    agent = NavigationAgent(
        grid, task, Percept(_benchmark_features(grid, args.units, 0)), args.kind, 0
    )
    agent.run_episode()  # warm-up: compiles, creates the first options
    c0 = agent.clock
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(args.episodes):
        agent.run_episode()
    prof.disable()
    n = agent.clock - c0
    total = {part: 0.0 for part in PARTS}
    rest = everything = 0.0
    for (path, _, name), (_, _, tottime, _, _) in pstats.Stats(prof).stats.items():  # type: ignore[attr-defined]
        key = f"{path.rsplit('/', 1)[-1]}:{name}"
        everything += tottime
        part = next((p for p, keys in PARTS.items() if key in keys), None)
        if part is None:
            rest += tottime
        else:
            total[part] += tottime
    print(f"{args.kind}, {args.units} units: {n} primitive steps under cProfile (us per step)\n")
    print("| part | us per step |\n|---|---|")
    for part, t in total.items():
        print(f"| {part} | {1e6 * t / n:.1f} |")
    print(
        f"| everything else (per decision: state, option results, statistics, ...) | "
        f"{1e6 * rest / n:.1f} |"
    )
    print(f"| **total** | {1e6 * everything / n:.1f} |")


if __name__ == "__main__":
    main()
