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

With ``a0_options`` (Sec. 7.2.2's last paragraph), the primitive steps of the last
``a0_trace_episodes`` of those episodes are recorded (which changes nothing the agent learns)
and kept in ``a0_traces/``, one gzipped file per episode; after the ``episodes``, every
gateway and path option is replaced by one over the primitive actions seeded from them
(``A2Agent.relearn_options_over_a0``), and the agent learns ``a0_episodes`` more episodes
with those, its A2 navigation learner and clock going on.

Checkpoints hold the state at the end of the last finished episode: the agent is saved to
``a2_last/`` at every episode end (``A2Agent.save``: the A1 agent, whose options go on
learning, the A2 learners, the clock and the world's noise counter) and a checkpoint copies
it, so resuming replays the episode in progress bit-identically. At the end ``agent/`` holds
the learned A2 agent (the teaching demo steps it) and ``places.json`` the abstraction.
"""

from __future__ import annotations

import gzip
import json
import shutil
from collections.abc import Generator, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from soda_lab.params import A2RunParams
from soda_lab.runs.base import StepDriver, last_100
from soda_lab.runs.base import read_state_json as _read_state_json
from soda_lab.runs.base import write_state_json as _write_state_json
from soda_lab.runs.options import GNGPhaseRun as _GNGPhaseRun
from soda_lab.runs.options import gng_run_problem as _gng_run_problem

from soda.learn.a2 import A2Agent, A2Params, saved_option_level
from soda.learn.navigation import (
    CONDITION_A1,
    CONDITION_A1_ORACLE,
    EPISODE_DEFINITIONS,
    EpisodeTrace,
    NavigationAgent,
    RecordedDecision,
    StateCoding,
    decisions_from_json,
    decisions_to_json,
)
from soda.learn.options import Percept
from soda.learn.places import Abstraction, build_abstraction, node_json, policy_traces
from soda.sim.env import NavTask, resolve_task
from soda.sim.grid import OccupancyGrid

RECORD_KEYS = ("steps", "a2_actions", "a1_actions", "reward", "success", "stalls")
TRACES_FILE = "a2_traces.json"
"""The greedy A1 episodes an a2 run built its abstraction from (kept in its folder)."""
A0_TRACES = "a0_traces"
"""With ``a0_options``: the recorded primitive steps, ``A0_TRACES/EEEEE.json.gz`` for episode E."""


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


A1_LAYERS = (CONDITION_A1, CONDITION_A1_ORACLE)
"""The navigate conditions an a2 run builds on: A1 (TF then the learned HC), or A1-oracle
(TF then the sampling climber, the ``--conditions A1-oracle`` of ``soda experiment a2``)."""


def _navigate_doc(a1_dir: Path) -> dict[str, Any]:
    try:
        return json.loads((a1_dir / "navigate.json").read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"run {a1_dir.name} has no readable navigate.json: {exc}") from None


def _task_of(grid: OccupancyGrid, doc: dict[str, Any]) -> tuple[NavTask, int]:
    task = resolve_task(
        grid, start=doc.get("start"), goal=doc.get("goal"), max_steps=doc.get("max_steps")
    )
    return task, int(doc["seed"])


def a1_task(grid: OccupancyGrid, a1_dir: Path) -> tuple[NavTask, int]:
    """The A1 run's task and seed, from its ``navigate.json`` (ValueError if unreadable)."""
    return _task_of(grid, _navigate_doc(a1_dir))


def a1_layer(
    grid: OccupancyGrid, a1_dir: Path, percept: Percept, *, learned: bool = True
) -> NavigationAgent:
    """The A1 run's agent (its condition, task and seed from ``navigate.json``; with
    ``learned``, its tables from ``agent/``, else fresh, for an ``A2Agent.restore`` that
    brings its own): the A1 layer an a2 run's options act through. The one loader for the
    run and the teaching demo's A2 policy (ValueError, OSError or KeyError when its files
    do not load)."""
    doc = _navigate_doc(a1_dir)
    cond = doc.get("condition", CONDITION_A1)
    if cond not in A1_LAYERS:
        raise ValueError(f"run {a1_dir.name} is a {cond} navigate run: A2 options run over A1")
    task, seed = _task_of(grid, doc)
    nav = NavigationAgent(grid, task, percept, cond, seed)
    if learned:
        nav.restore(a1_dir / "agent")
    return nav


A2_LAST_100 = {"mean_steps": "steps", "mean_a2_actions": "a2_actions", "success_rate": "success"}
"""``last_100``'s fields in ``a2.json`` (``base.last_100``)."""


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
        "options_over_a0": "1 where the episode's gateway and path options acted with "
        "primitive actions (a0_options, after the episodes over A1), 0 where with A1 actions",
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        p: A2RunParams = params
        self.n_episodes = int(p.episodes) + (int(p.a0_episodes) if p.a0_options else 0)
        self._a0_traces: list[list[RecordedDecision]] = []
        self._a0_samples: int | None = None
        self.a1_dir = Path(self.run_dir).parent / str(p.a1_run)
        self.task = a1_task(grid, self.a1_dir)[0]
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
        if row["kind"] != "navigate" or cond not in A1_LAYERS:
            what = f"a {cond} navigate run" if row["kind"] == "navigate" else f"a {row['kind']} run"
            return loc, (
                f"run {params.a1_run} is {what}: A2 options run over A1 actions "
                f"(an {' or '.join(A1_LAYERS)} navigate run)"
            )
        if not (Path(folder) / "agent" / "agent.json").is_file():
            return loc, f"run {params.a1_run} has no saved agent (agent/agent.json)"
        try:
            a1_task(load_grid(), Path(folder))
        except ValueError as exc:
            return loc, str(exc)
        if params.a0_options and params.a0_trace_episodes > params.episodes:
            return (
                ["params", "a0_trace_episodes"],
                f"a0_trace_episodes ({params.a0_trace_episodes}) must be at most episodes "
                f"({params.episodes}): the options over A0 are seeded from the last episodes "
                "over A1",
            )
        return None

    # -- the learning phase -----------------------------------------------------------------
    def _enter_learning(self) -> None:
        self._load_gng()
        self.percept = Percept(self.gng)
        nav = a1_layer(self.grid, self.a1_dir, self.percept)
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
        p = self.params
        while self.episodes < self.n_episodes:
            if p.a0_options and self.episodes == p.episodes and self._level() == "A1":
                self._a0_samples = self.a2.relearn_options_over_a0(self._a0_traces)
            ep = yield from self.a2.episode_steps(primitive=self._records_primitive())
            self._end_episode(ep)

    def _level(self) -> str:
        """What the A2 agent's gateway and path options act with now: "A1" or "A0"."""
        return self.a2.params.option_level

    def _records_primitive(self) -> bool:
        """Whether the next episode's primitive steps seed the options over A0."""
        p = self.params
        return p.a0_options and p.episodes - p.a0_trace_episodes <= self.episodes < p.episodes

    def _a0_trace_file(self, episode: int) -> Path:
        return self.run_dir / A0_TRACES / f"{episode:05d}.json.gz"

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
            "options_over_a0": self._level() == "A0",
        }
        if ep.primitive is not None:
            self._a0_traces.append(ep.primitive)
            path = self._a0_trace_file(self.episodes)
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(gzip.compress(json.dumps(decisions_to_json(ep.primitive)).encode()))
        self._records.append(rec)
        self._add_metrics(
            {"episode_steps" if k == "steps" else k: float(rec[k]) for k in RECORD_KEYS}
            | {"options_over_a0": float(rec["options_over_a0"])}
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
            out["options_over"] = self._level()
        return out

    def snapshot(self) -> dict[str, Any]:
        return self._episode_snapshot("reward")

    # -- checkpoints --------------------------------------------------------------------------
    def checkpoint(self, folder: Path) -> None:
        m = self._memo
        shutil.copytree(self.run_dir / "a2_last", folder / "a2")
        k = m["episodes"]
        (folder / "episodes.json").write_text(json.dumps(self._records[:k]) + "\n")
        extra = {
            "phase": self.learn_phase,
            "gng_steps": self.gng_steps,
            "a0_seed_samples": self._a0_samples,
        }
        _write_state_json(folder, self, extra, steps=m["steps"], episodes=k)

    def restore(self, folder: Path) -> None:
        st = _read_state_json(folder, self.kind)
        self.wall_s = st["wall_s"]
        level = saved_option_level(folder / "a2")
        if level != self._level():  # saved after the switch to options over A0
            a2 = self.a2
            self.a2 = A2Agent(
                a2.nav, self.abstraction, self.seed, replace(a2.params, option_level=level)
            )
        self.a2.restore(folder / "a2")
        self._records = json.loads((folder / "episodes.json").read_text())
        self.steps, self.episodes = int(st["steps"]), int(st["episodes"])
        self._a0_samples = st["extra"].get("a0_seed_samples")
        p = self.params
        if p.a0_options and self._level() == "A1":  # the recorded episodes so far
            first = max(1, p.episodes - p.a0_trace_episodes + 1)
            self._a0_traces = [
                decisions_from_json(
                    json.loads(gzip.decompress(self._a0_trace_file(e).read_bytes()))
                )
                for e in range(first, self.episodes + 1)
            ]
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
            "a1_condition": a2.nav.condition,
            "episodes": self.episodes,
            "episodes_requested": self.n_episodes,
            "steps": self.steps,
            "greedy_episodes": self.params.greedy_episodes,
            "options_over": self._level(),
            "nodes": self.abstraction.nodes,
            "gateways": [node_json(g) for g in self.abstraction.gateways],
            "a2_options": [o.name for o in a2.options],
            "wall_s": self.wall_s,
            "definitions": dict(self.definitions),
        }
        if self._records:
            summary["last_100"] = last_100(self._records, A2_LAST_100)
        if self.params.a0_options:
            over_a1 = [r for r in self._records if not r.get("options_over_a0")]
            summary["a0_options"] = {
                "episodes_over_a1": len(over_a1),
                "episodes_over_a0": len(self._records) - len(over_a1),
                "a0_trace_episodes": self.params.a0_trace_episodes,
                "a0_seed_samples": self._a0_samples,
                "last_100_over_a1": last_100(over_a1, A2_LAST_100),
            }
        a2.save(self.run_dir / "agent")
        (self.run_dir / "places.json").write_text(json.dumps(self.abstraction.summary()) + "\n")
        (self.run_dir / "a2.json").write_text(json.dumps(summary, indent=2) + "\n")
        self._write_records_csv(["episode", "step", *RECORD_KEYS, "options_over_a0"])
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
        switch = next((r["episode"] for r in self._records if r.get("options_over_a0")), None)
        if switch is not None:
            ax.axvline(switch - 0.5, color="#b3402a", lw=1, ls="--")
            ax.text(
                switch, ax.get_ylim()[1], " options over A0", color="#b3402a", fontsize=8, va="top"
            )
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
