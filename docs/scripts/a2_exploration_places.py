"""Places, paths and gateways from an exploration's trace (docs/a2.md, issue 17).

    python docs/scripts/a2_exploration_places.py RUN EPISODES [EPSILON=1.0|greedy]

``RUN`` is the folder of a finished ``soda experiment a2 --map tmaze`` run (its ``gngs/``,
its phase-1 ``agents/`` and one A2 agent's ``result.json``, which names the parameters).
Every phase-1 A1 agent is restored from its final checkpoint and runs ``EPISODES`` more
learning episodes, recorded, in which the navigation learner picks its A1 action
epsilon-greedily with ``EPSILON`` (1: uniformly at random, an exploration over A1; the TF
and HC options go on learning). With ``greedy``, the episodes are instead the trained
agent's greedy episodes (``policy_traces``, as the lab's a2 runs take them: greedy A1
choices and greedy options, nothing learned). Each GNG's abstraction is then built from
those episodes as the experiment builds it with ``--moving-lengths --nodes state``
(``build_abstraction``), and one line per GNG is printed: episodes, A1 actions, the
long/short split, runs, gateways, path segments and the places' sizes.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from soda.learn.gng import HomeostaticGNG
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import NavigationAgent, NavParams, StateCoding
from soda.learn.options import Percept
from soda.learn.places import build_abstraction, policy_traces
from soda.learn.trajectory_following import TFParams
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map


def main(run: Path, episodes: int, epsilon: float | None) -> None:
    task_doc = json.loads(next((run / "a2/agents").glob("*_A2_*/result.json")).read_text())["task"]
    grid = load_map(task_doc["map"])
    task = resolve_task(
        grid, start=task_doc["start"], goal=task_doc["goal"], max_steps=task_doc["max_steps"]
    )
    params = (
        NavParams(**task_doc["nav"]),
        TFParams(**task_doc["tf"]),
        HCParams(**task_doc["hc"]),
    )
    route = f"{task_doc['start']}-to-{task_doc['goal']}"
    for gng_dir in sorted((run / "gngs").glob("gng-*")):
        g = int(gng_dir.name.split("-")[1])
        percept = Percept(HomeostaticGNG.load(gng_dir / "gng.npz"))
        traces, ok = [], []
        for folder in sorted((run / "agents" / route / "A1").glob(f"g{g}-a*")):
            seed = json.loads((folder / "result.json").read_text())["seed"]
            agent = NavigationAgent(grid, task, percept, "A1", seed, *params)
            agent.restore(folder / "final")
            if epsilon is None:  # greedy: the trained agent's own route, nothing learned
                more, flags = policy_traces(agent, episodes)
                traces += more
                ok += flags
                continue
            agent.params = replace(agent.params, epsilon0=epsilon, epsilon_inf=epsilon)
            for _ in range(episodes):
                ep = agent.run_episode(record=True)
                traces.append(ep.trace)
                ok.append(bool(ep.success))
        ab = build_abstraction(traces, ok, moving_lengths=True, coding=StateCoding.of(task, grid))
        n = len(ab.instances)
        n_long = sum(1 for a in ab.instances if ab.is_long(a))
        run_len = np.mean([len(r.instances) for r in ab.runs]) if ab.runs else 0.0
        sizes = sorted((len(p.states) for p in ab.places), reverse=True)
        print(
            f"GNG {g}: {len(traces)} episodes ({sum(ok)} reached the goal), {n} A1 actions, "
            f"split at {ab.split.threshold:.0f} moving steps, long {n_long} "
            f"({100 * n_long / n:.1f} %), runs {len(ab.runs)} (mean {run_len:.2f} actions), "
            f"gateways {len(ab.gateways)}, path segments {len(ab.paths)}, "
            f"places {len(ab.places)} (states: {sizes[:6]})",
            flush=True,
        )


if __name__ == "__main__":
    eps = sys.argv[3] if len(sys.argv) > 3 else "1.0"
    main(Path(sys.argv[1]), int(sys.argv[2]), None if eps == "greedy" else float(eps))
