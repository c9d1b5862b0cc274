"""What the recorded A1 routes of a T-Maze A2 run are made of (docs/a2.md, issue 17).

    python docs/scripts/a2_structure.py RUN [RUN ...]

``RUN`` is the folder of a finished ``soda experiment a2 --map tmaze`` run. For each GNG,
its abstraction is built again exactly as the run built it (``a2_places.abstraction_of``
on one of its A2 agents' task, so the same traces and flags), and one line is printed:

- the successful recorded episodes and their A1 actions per episode;
- the long/short split (what was clustered, the threshold, the share of long actions)
  and the mean A1 actions per run of long actions;
- gateways, path segments, places and the largest place's states;
- where the short actions are: the share that began inside the junction (the square of
  ``junction_gateways``, widened by its 0.5 m margin); the rest began in a corridor, and
  each of those is a short-action edge that can join a corridor's states into a place;
- what the GNG's A2 agents did in their last 100 phase-2 episodes, pooled: A2 actions per
  successful episode and the success rate.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from soda.experiments.a2_places import abstraction_of, in_junction
from soda.sim.mapio import load_map


def main(run: Path) -> None:
    tasks, a2_actions, a2_success = {}, {}, {}
    for f in sorted((run / "a2/agents").glob("*_A2_*/result.json")):
        r = json.loads(f.read_text())
        tasks.setdefault(r["gng"], r["task"])
        ok = np.asarray(r["log"]["success"][-100:], bool)
        acts = np.asarray(r["log"]["decisions"][-100:], np.float64)
        a2_actions.setdefault(r["gng"], []).extend(acts[ok].tolist())
        a2_success.setdefault(r["gng"], []).extend(ok.tolist())
    for g, task in sorted(tasks.items()):
        grid = load_map(task["map"])
        ab, traces, ok = abstraction_of(task)
        sp = ab.split
        inst = [a for a in ab.instances if not a.cut]
        short = [a for a in inst if not ab.is_long(a)]
        at_junction = sum(in_junction(grid, a.start_pose, 0.5) for a in short)
        per_run = np.mean([len(r.instances) for r in ab.runs]) if ab.runs else 0.0
        largest = max((len(p.states) for p in ab.places), default=0)
        print(
            f"{run.name} GNG {g}: {sum(ok)} successful episodes, "
            f"{len(ab.instances) / max(1, len(traces)):.1f} A1 actions each; "
            f"long = {ab.lengths} > {sp.threshold:.0f} steps: {100 * (1 - len(short) / len(inst)):.1f} %, "
            f"{per_run:.2f} actions per run; {len(ab.gateways)} gateways, {len(ab.paths)} path "
            f"segments, {len(ab.places)} places (largest {largest} states); short actions begun "
            f"at the junction {100 * at_junction / max(1, len(short)):.1f} % of {len(short)}; "
            f"A2: {np.mean(a2_actions[g]) if a2_actions[g] else float('nan'):.1f} actions per "
            f"success at {100 * np.mean(a2_success[g]):.1f} %"
        )


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        main(Path(arg))
