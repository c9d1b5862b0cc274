"""Run kind ``a2``: navigation over A2 options (Sec. 7.2.2) on top of a finished A1 run.

The run takes a finished A1 ``navigate`` run of this lab (``params.a1_run``): its GNG (copied
into this run's folder, as ``gng_run`` does), its task (start, goal, time-out, read from the
A1 run's ``navigate.json``) and its learned agent. Entering the learning phase, it builds
the places, path segments and gateways from ``greedy_episodes`` greedy episodes of that
agent (``soda.learn.places.policy_traces``, ``build_abstraction``), keeps those traces in
``a2_traces.json`` (a resumed run rebuilds the same abstraction from them), and an
``A2Agent`` over the A1 agent learns the task for ``episodes`` episodes (with ``bootstrap``,
its options and learner first seeded from those traces: ``A2Agent.bootstrap``), one
primitive step at a time through the ``StepDriver`` (pause, step and speed work as for
navigate runs).

Checkpoints hold the state at the end of the last finished episode: the agent is saved to
``a2_last/`` at every episode end (``A2Agent.save``: the A1 agent, whose options go on
learning, the A2 learners, the clock and the world's noise counter) and a checkpoint copies
it, so resuming replays the episode in progress bit-identically. At the end ``agent/`` holds
the learned A2 agent (the teaching demo steps it) and ``places.json`` the abstraction.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Generator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from soda_lab.models import A2RunParams
from soda_lab.runs.base import StepDriver
from soda_lab.runs.base import read_state_json as _read_state_json
from soda_lab.runs.base import write_state_json as _write_state_json
from soda_lab.runs.options import GNGPhaseRun as _GNGPhaseRun
from soda_lab.runs.options import gng_run_problem as _gng_run_problem

from soda.learn.a2 import A2Agent, A2Params
from soda.learn.navigation import (
    EPISODE_DEFINITIONS,
    EpisodeTrace,
    NavigationAgent,
    StateCoding,
)
from soda.learn.options import Percept
from soda.learn.places import Abstraction, build_abstraction, node_json, policy_traces
from soda.sim.env import NavTask, resolve_task
from soda.sim.grid import OccupancyGrid

RECORD_KEYS = ("steps", "a2_actions", "a1_actions", "reward", "success", "stalls")
TRACES_FILE = "a2_traces.json"
"""The greedy A1 episodes an a2 run built its abstraction from (kept in its folder)."""


def kept_abstraction(
    run_dir: Path, config: Mapping[str, Any], grid: OccupancyGrid, task: NavTask
) -> tuple[Abstraction, list[EpisodeTrace], list[bool]]:
    """The places, paths and gateways an a2 run learned over, with the traces and success
    flags they came from: its kept traces (``TRACES_FILE``) under its ``config``'s split
    ``lengths`` and ``nodes`` (``A2RunParams``; state nodes read with the coding of ``task``
    on ``grid``). The one builder for the run, its resume and the teaching demo's overlay
    and policy, so all of them see the same A2 options."""
    doc = json.loads((run_dir / TRACES_FILE).read_text())
    traces = [EpisodeTrace.from_json(t) for t in doc["traces"]]
    ok = [bool(v) for v in doc["success"]]
    coding = StateCoding.of(task, grid) if config.get("nodes", "winner") == "state" else None
    moving = config.get("lengths", "steps") == "moving"
    return build_abstraction(traces, ok, moving_lengths=moving, coding=coding), traces, ok


def a1_task(grid: OccupancyGrid, a1_dir: Path) -> tuple[NavTask, int]:
    """The A1 run's task and seed, from its ``navigate.json`` (ValueError if unreadable)."""
    try:
        doc = json.loads((a1_dir / "navigate.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"run {a1_dir.name} has no readable navigate.json: {exc}") from None
    task = resolve_task(
        grid, start=doc.get("start"), goal=doc.get("goal"), max_steps=doc.get("max_steps")
    )
    return task, int(doc["seed"])


class A2Run(_GNGPhaseRun):
    """``a2``: an ``A2Agent`` learning the A1 run's task over A2 options (module docstring)."""

    kind = "a2"
    params_model = A2RunParams
    learn_phase = "a2"
    definitions: ClassVar[dict[str, str]] = {
        "episode_steps": EPISODE_DEFINITIONS["steps"],
        "a2_actions": "A2 options the A2 learner chose in the episode (drive to a gateway, "
        "follow a path segment, or one A1 action where neither can start)",
        "a1_actions": "A1 actions (TF then HC) those A2 options ran",
        "reward": EPISODE_DEFINITIONS["reward"],
        "success": EPISODE_DEFINITIONS["success"],
        "stalls": EPISODE_DEFINITIONS["stalls"],
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        p: A2RunParams = params
        self.n_episodes = int(p.episodes)
        self.a1_dir = Path(self.run_dir).parent / str(p.a1_run)
        self.task, self.a1_seed = a1_task(grid, self.a1_dir)
        self._metrics: list[dict[str, Any]] = []
        self._records: list[dict[str, Any]] = []
        self._dstates: list[list[float]] = []  # the scene's markers (none for A2)
        self._current: dict[str, Any] | None = None
        self.a2: A2Agent | None = None
        self._memo = {"steps": 0, "episodes": 0}
        self._init_gng_phase()

    @classmethod
    def check_request(cls, params, map_name, load_grid, lookup):
        loc = ["params", "a1_run"]
        if params.a1_run is None:
            return loc, "an a2 run needs a1_run: the id of a finished A1 navigate run"
        problem = _gng_run_problem(params.a1_run, map_name, lookup)
        if problem is not None:
            return loc, problem[1]
        row, folder = lookup(params.a1_run)
        cond = (row.get("config") or {}).get("condition")
        if row["kind"] != "navigate" or cond != "A1":
            what = f"a {cond} navigate run" if row["kind"] == "navigate" else f"a {row['kind']} run"
            return loc, f"run {params.a1_run} is {what}: A2 options run over A1 actions"
        if not (Path(folder) / "agent" / "agent.json").is_file():
            return loc, f"run {params.a1_run} has no saved agent (agent/agent.json)"
        try:
            a1_task(load_grid(), Path(folder))
        except ValueError as exc:
            return loc, str(exc)
        return None

    # -- the learning phase -----------------------------------------------------------------
    def _enter_learning(self) -> None:
        self._load_gng()
        self.percept = Percept(self.gng)
        nav = NavigationAgent(self.grid, self.task, self.percept, "A1", self.a1_seed)
        nav.restore(self.a1_dir / "agent")
        traces_file = self.run_dir / TRACES_FILE
        if not traces_file.is_file():  # a fresh run (a resumed one reads the kept traces)
            traces, ok = policy_traces(nav, self.params.greedy_episodes)
            doc = {"traces": [t.to_json() for t in traces], "success": ok}
            traces_file.write_text(json.dumps(doc) + "\n")
        self.abstraction, traces, ok = kept_abstraction(
            self.run_dir, self.params.model_dump(), self.grid, self.task
        )
        self.a2 = A2Agent(
            nav, self.abstraction, self.seed, A2Params(bootstrap=self.params.bootstrap)
        )
        if self.params.bootstrap:  # a resumed run's checkpoint then replaces what it seeded
            self.a2.bootstrap(traces, ok)
        self.world = nav.world
        # Show the robot at the start until the first step; the noise counter is kept, so the
        # episodes are the library's own.
        counter = self.world.steps.copy()
        self.world.reset(np.array([self.task.start]))
        self.world.steps[:] = counter
        self._save_last()  # the state a checkpoint before the first episode's end holds
        self._driver = StepDriver(self._episodes(), self._on_step)
        self.phase = self.learn_phase
        self.total = 0

    def _on_step(self, res: Any) -> None:
        self.steps += 1

    def _episodes(self) -> Generator[Any, None, None]:
        while self.episodes < self.n_episodes:
            ep = yield from self.a2.episode_steps()
            self._end_episode(ep)

    def _end_episode(self, ep: Any) -> None:
        self.episodes += 1
        rec = {
            "episode": self.episodes,
            "step": self.steps,
            "steps": int(ep.steps),
            "a2_actions": int(ep.decisions),
            "a1_actions": int(ep.a1_decisions),
            "reward": float(ep.reward),
            "success": bool(ep.success),
            "stalls": int(ep.stalls),
        }
        self._records.append(rec)
        self._add_metrics(
            {"episode_steps" if k == "steps" else k: float(rec[k]) for k in RECORD_KEYS}
        )
        self._save_last()

    def _save_last(self) -> None:
        """The agent as it stands at an episode end (what a checkpoint holds)."""
        self.a2.save(self.run_dir / "a2_last")
        self._memo = {"steps": self.steps, "episodes": self.episodes}

    # -- what is seen -----------------------------------------------------------------------
    def progress(self) -> dict[str, Any]:
        out = {
            **super().progress(),
            "phase": self.phase,
            "episodes_total": self.n_episodes,
            "successes": sum(1 for r in self._records if r["success"]),
            **self._gng_progress(),
        }
        if self.a2 is not None:
            out["gateways"] = len(self.abstraction.gateways)
            out["a2_options"] = len(self.a2.options)
        return out

    def snapshot(self) -> dict[str, Any]:
        return self._episode_snapshot("reward")

    # -- checkpoints --------------------------------------------------------------------------
    def checkpoint(self, folder: Path) -> None:
        m = self._memo
        shutil.copytree(self.run_dir / "a2_last", folder / "a2")
        k = m["episodes"]
        (folder / "episodes.json").write_text(json.dumps(self._records[:k]) + "\n")
        extra = {"phase": self.learn_phase, "gng_steps": self.gng_steps}
        _write_state_json(folder, self, extra, steps=m["steps"], episodes=k)

    def restore(self, folder: Path) -> None:
        st = _read_state_json(folder, self.kind)
        self.wall_s = st["wall_s"]
        self.a2.restore(folder / "a2")
        self._records = json.loads((folder / "episodes.json").read_text())
        self.steps, self.episodes = int(st["steps"]), int(st["episodes"])
        self._metrics = []
        self._save_last()

    # -- the end ------------------------------------------------------------------------------
    def finish(self, status: str) -> None:
        self.close()
        a2 = self.a2
        summary: dict[str, Any] = {
            "kind": self.kind,
            "map": self.grid.name,
            "seed": self.seed,
            "status": status,
            "a1_run": self.params.a1_run,
            "episodes": self.episodes,
            "episodes_requested": self.n_episodes,
            "steps": self.steps,
            "greedy_episodes": self.params.greedy_episodes,
            "nodes": self.abstraction.nodes,
            "gateways": [node_json(g) for g in self.abstraction.gateways],
            "a2_options": [o.name for o in a2.options],
            "wall_s": self.wall_s,
            "definitions": dict(self.definitions),
        }
        if self._records:
            last = self._records[-100:]
            summary["last_100"] = {
                "mean_steps": float(np.mean([r["steps"] for r in last])),
                "mean_a2_actions": float(np.mean([r["a2_actions"] for r in last])),
                "success_rate": float(np.mean([r["success"] for r in last])),
            }
        a2.save(self.run_dir / "agent")
        (self.run_dir / "places.json").write_text(json.dumps(self.abstraction.summary()) + "\n")
        (self.run_dir / "a2.json").write_text(json.dumps(summary, indent=2) + "\n")
        self._write_records_csv(["episode", "step", *RECORD_KEYS])
        if self.params.figures and self._records:
            self._draw(status)

    def _draw(self, status: str) -> None:
        """``a2.png``: the learning curve, titled with the abstraction it learned over."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 4.2))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        self._plot_learning_curve(ax, status)
        ab = self.abstraction
        fig.suptitle(
            f"{self.grid.name}: A2 over {len(ab.gateways)} gateways, {len(ab.paths)} path "
            f"segments, {len(ab.places)} places (A1 run {self.params.a1_run})",
            fontsize=9,
        )
        fig.tight_layout()
        fig.savefig(self.run_dir / "a2.png", dpi=100)

    def warm_up(self) -> None:
        self._gng_warm_up()
