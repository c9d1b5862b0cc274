"""A navigate run's A2 places, path segments and gateways (Sec. 7.2.2), for the demo's map.

The abstraction is ``soda.learn.places.build_abstraction`` over ``GREEDY_EPISODES`` greedy
episodes of the run's saved A1 agent (``NavigationAgent.greedy_episode``: nothing learned,
only the world's noise moves on, so the episodes differ as the robot's noise makes them):
its A1 actions split into long and short by k-means on their length, the gateways where a
run of long actions with one progress vector begins or ends, the path segments between
them, the places joined by short actions. **Decision (which traces):** the run's own
learning episodes are not kept with the run, so the overlay shows what its policy does now;
the ``soda experiment a2`` command builds its abstraction from the agents' recorded
learning episodes instead (``docs/a2.md``).

Poses in the answer are the API's (``Pose`` objects for gateways, ``[x, y, theta_deg]``
rows for the states of a segment or place): the mean pose of the decisions begun in that
state (``Abstraction.mean_pose``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from soda_lab.demo.runs import DemoError, DemoLab, RunDemo
from soda_lab.models import Pose
from soda_lab.runs.a2 import A1_LAYERS

from soda.learn.navigation import EpisodeTrace
from soda.learn.places import END, Abstraction, build_abstraction, node_json, policy_traces

GREEDY_EPISODES = 5
"""Greedy episodes of the learned policy the abstraction is built from."""


def cached(demo: DemoLab, run_id: str) -> dict[str, Any]:
    """``places_of`` run ``run_id``, kept until the run's GNG or saved agent changes: the one
    answer the demo's map and the live scene's overlay both draw."""
    d = demo.run(run_id)
    stamp = d.agent_dir.stat().st_mtime if d.agent_dir else None  # saves replace the folder
    return demo.answer(("places", run_id, d.stamp, stamp), lambda: places_of(d))


def places_of(d: RunDemo, episodes: int = GREEDY_EPISODES) -> dict[str, Any]:
    """The abstraction of run ``d``'s learned A1 policy; 409 for a run without one."""
    if d.kind == "a2":  # the abstraction the a2 run learned over (its kept traces, its split)
        ab, traces, ok = d.a2_abstraction()
        return _answer(d, traces, ok, ab)
    cond = d.config.get("condition", "A1")
    if d.kind != "navigate" or cond not in A1_LAYERS:
        what = f"a {cond} navigate run" if d.kind == "navigate" else f"an {d.kind} run"
        raise DemoError(
            409,
            f"run {d.run_id} is {what}: places, paths and gateways are built from A1 "
            f"actions (TF then HC), so only an {' or '.join(A1_LAYERS)} Navigate run (or an "
            "A2 run on one) has them",
        )
    agent, _ = d.saved_agent(cond)
    traces, ok = policy_traces(agent, episodes)
    try:
        ab = build_abstraction(traces, ok)
    except ValueError as exc:  # too few A1 actions to split
        raise DemoError(409, f"run {d.run_id}: no places from its policy yet: {exc}") from None
    return _answer(d, traces, ok, ab)


def _answer(
    d: RunDemo, traces: list[EpisodeTrace], ok: list[bool], ab: Abstraction
) -> dict[str, Any]:
    episodes = len(traces)
    summary = ab.summary()

    def rows(states: Any) -> list[list[float]]:
        poses = (ab.mean_pose(w) for w in states)
        return [Pose.row(p) for p in poses if p is not None]

    gateways = []
    for g in summary["gateways"]:
        p = g["mean_pose"]
        gateways.append(
            {
                "winner": g["winner"],
                "node": g["node"],
                "name": g["name"],
                "pose": None if p is None else Pose.of(p),
                "begins": g["begins"],
                "ends": g["ends"],
            }
        )
    # poses from the abstraction's own nodes (the summary's are JSON: lists, not tuples)
    path_poses = [rows([*p.states] + ([] if p.end == END else [p.end])) for p in ab.paths]
    return {
        "run_id": d.run_id,
        "episodes": episodes,
        "successes": int(sum(ok)),
        "mean_decisions": float(np.mean([len(t.decision_steps) for t in traces])),
        "split": summary["split"],
        "gateways": gateways,
        "paths": [
            {
                "id": p["id"],
                "start": p["start"],
                "end": "goal" if p["end"] == END else p["end"],
                "action": p["action"],
                "poses": path_poses[k],
                "traversals": p["traversals"],
            }
            for k, p in enumerate(summary["paths"])
        ],
        "places": [
            {
                "id": q.id,
                "states": [node_json(v) for v in q.states],
                "poses": rows(q.states),
                "exits": [node_json(v) for v in q.exits],
            }
            for q in ab.places
        ],
        "nodes": ab.nodes,
        "definition": f"built from {episodes} greedy episodes of the A1 policy "
        "(soda.learn.places, Sec. 7.2.2): A1 actions split long/short by k-means on their "
        f"{'moving steps (stall bit off)' if ab.lengths == 'moving' else 'primitive-step length'}; a gateway begins or ends a run of long actions with one "
        "progress vector; a path segment joins two gateways; a place is the states joined by "
        "short actions. Poses: the mean pose of the decisions begun in each state.",
    }
