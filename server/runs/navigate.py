"""Run kind ``navigate``: one navigation agent over A1, TF-only or A0 actions (Ch. 6)."""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Generator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from soda_lab.params import NavigateParams
from soda_lab.runs.base import TOP_N, StepDriver, last_100
from soda_lab.runs.base import finite as _finite
from soda_lab.runs.base import read_state_json as _read_state_json
from soda_lab.runs.base import write_state_json as _write_state_json
from soda_lab.runs.options import DSTATE_POINTS
from soda_lab.runs.options import GNGPhaseRun as _GNGPhaseRun
from soda_lab.runs.options import gng_run_problem as _gng_run_problem
from soda_lab.runs.walk import ExploreRun

from soda.learn.navigation import EPISODE_DEFINITIONS, NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import NavTask, resolve_task
from soda.sim.grid import OccupancyGrid
from soda.sim.world import BatchWorld


def navigation_task(grid: OccupancyGrid, params: NavigateParams) -> NavTask:
    """The task a navigate run's params name (``soda.sim.env.resolve_task``; ValueError).

    The time-out: ``params.max_steps``, else the map's ``timeout_steps`` (ACES 30,000, Sec.
    6.3), else the thesis's 10,000 (Sec. 6.1): ``resolve_task`` decides, alone.
    """
    return resolve_task(grid, start=params.start, goal=params.goal, max_steps=params.max_steps)


class NavigateRun(_GNGPhaseRun):
    """``navigate``: one navigation agent (``soda.learn.navigation``, Ch. 6) learning a
    start -> goal task on a frozen GNG: A1 (TF then HC, Sec. 3.1 step 5), A1-oracle (TF then
    the sampling climber), TF alone (Sec. 6.2) or A0 (Sec. 6.1), under one Sarsa(lambda)
    learner (thesis parameters, ``NavParams``), the options learning along. The GNG phase is
    the options kind's (``_GNGPhaseRun``).

    The agent's own episodes (``NavigationAgent.episode_steps``, the stepper ``run_episode``
    drives) are taken a granted number of primitive steps at a time (``StepDriver``), so
    ``step_chunk(n)`` is exactly n primitive steps, also inside an A1 action, and a paused
    run's ``step`` is one primitive step (at an episode boundary the robot is first put back
    at the start). Every condition runs the library's readable Python stepper (the same
    results as ``run_episode``'s compiled kernels, which cannot be interrupted between
    steps, and slower) on plain ``SarsaLambda`` tables.

    Checkpoints hold the state at the end of the last finished episode (a shadow agent that
    is brought up to date at every episode end: the navigation learner, the options touched,
    the clock, the world's noise counter, the transition counts); resuming replays the
    episode in progress bit-identically.
    """

    kind = "navigate"
    params_model = NavigateParams
    learn_phase = "navigate"
    definitions: ClassVar[dict[str, str]] = {
        "episode_steps": EPISODE_DEFINITIONS["steps"],
        "a1_actions": "actions the navigation learner chose in the episode: A1 actions (TF: TF "
        "actions); A0: primitive steps",
        "reward": EPISODE_DEFINITIONS["reward"],
        "success": EPISODE_DEFINITIONS["success"],
        "stalls": EPISODE_DEFINITIONS["stalls"],
        **ExploreRun.definitions,
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        p: NavigateParams = params
        self.n_episodes = int(p.episodes)
        self.task = navigation_task(grid, p)
        self._metrics: list[dict[str, Any]] = []
        self._records: list[dict[str, Any]] = []  # one per finished episode
        self._dstates: list[list[float]] = []  # HC end points [x, y]
        self._current: dict[str, Any] | None = None  # the option in progress
        self._touched: set[tuple[Any, ...]] = set()  # option learners used since the memo
        self.nav_steps = 0
        self.agent: NavigationAgent | None = None
        self._init_gng_phase()

    # -- set-up -----------------------------------------------------------------------------
    @classmethod
    def check_request(cls, params, map_name, load_grid, lookup):
        if params.gng_run is not None:
            problem = _gng_run_problem(params.gng_run, map_name, lookup)
            if problem is not None:
                return problem
        grid = load_grid()
        starts = grid.meta.get("starts") or {}
        targets = grid.meta.get("targets") or {}
        if params.start is not None and params.start not in starts:
            names = ", ".join(sorted(starts)) or "none"
            return [
                "params",
                "start",
            ], f"map {map_name!r} has no start {params.start!r} (its starts: {names})"
        if params.goal is not None and params.goal not in targets and params.goal not in starts:
            names = ", ".join(sorted(set(targets) | set(starts))) or "none"
            return [
                "params",
                "goal",
            ], f"map {map_name!r} has no target {params.goal!r} (its targets: {names})"
        try:
            task = navigation_task(grid, params)
        except ValueError as exc:
            return ["params"], str(exc)
        d = math.hypot(task.start[0] - task.goal[0], task.start[1] - task.goal[1])
        if d <= task.goal_radius:
            return (
                ["params", "goal"],
                f"the goal is within {task.goal_radius} m of the start: every episode would end at once",
            )
        return None

    def _make_agent(self) -> NavigationAgent:
        return NavigationAgent(self.grid, self.task, self.percept, self.params.condition, self.seed)

    def _enter_learning(self) -> None:
        self._load_gng()
        self.percept = Percept(self.gng)  # needs sigma > 0 (edges), eq. 3.1
        self.agent = self._make_agent()
        self._shadow = self._make_agent()  # the state at the last episode end
        self.world = self.agent.world
        # Show the robot at the start until the first step (the noise counter is kept, so the
        # episodes are the library's own).
        counter = self.world.steps.copy()
        self.world.reset(np.array([self.task.start]))
        self.world.steps[:] = counter
        self._driver = StepDriver(self._episodes(), self._on_step)
        self.phase = "navigate"
        self.total = 0
        self.percept(self.world.ranges[0], TOP_N, 0)  # compiles (or loads) the kernel now
        self._memo = self._make_memo()

    def warm_up(self) -> None:
        if not self._gng_warm_up():
            scratch = BatchWorld(self.grid, seed=self.seed)
            scratch.reset(np.array([self.task.start]))
            scratch.step(np.zeros((1, 2)))

    # -- stepping ---------------------------------------------------------------------------
    def _on_step(self, res: Any) -> None:
        """After each primitive step of the agent."""
        self.steps += 1
        self.nav_steps += 1
        if self._current is not None:
            self._current["poses"].append([float(res.poses[0, 0]), float(res.poses[0, 1])])

    def _begin_option(self, key: tuple[Any, ...], at: Any) -> None:
        if key[0] in ("tf", "hc"):  # a learner the shadow must follow
            self._touched.add(key)
        kind = "TF" if key[0] == "tf" else "HC"
        self._current = {"kind": kind, "poses": [[float(at[0]), float(at[1])]]}

    def _episodes(self) -> Generator[Any, None, None]:
        """The agent's episodes, one primitive step per ``next()`` (``StepDriver``)."""
        while self.episodes < self.n_episodes:
            self._current = None
            ep = yield from self._watched(self.agent.episode_steps())
            self._end_episode(ep)

    def _watched(self, steps: Generator[Any, None, Any]) -> Generator[Any, None, Any]:
        """Forward the agent's steps, telling which option each one belongs to (the scene's
        path, the learners to bring to the shadow) and marking where every HC step ended (a
        distinctive state, also when the goal cut it off)."""
        agent, world = self.agent, self.world
        seen: tuple[Any, tuple[Any, ...], str] | None = None  # (action progress, option key, phase)
        try:
            while True:
                before = world.poses[0, :2].copy()
                res = next(steps)
                prog = agent.current
                if prog is not None and (
                    seen is None or seen[0] is not prog or seen[1] != prog.option
                ):
                    if seen is not None and seen[2] == "HC":  # learned, or the sampling climber
                        self._dstates.append([float(v) for v in before])
                    at = prog.tf.end_pose if prog.phase == "HC" else before
                    self._begin_option(prog.option, at)
                    seen = (prog, prog.option, prog.phase)
                yield res
        except StopIteration as stop:
            if seen is not None and seen[2] == "HC":
                self._dstates.append([float(v) for v in world.poses[0, :2]])
            return stop.value
        finally:
            steps.close()

    def _end_episode(self, ep: Any) -> None:
        self.episodes += 1
        rec = {
            "episode": self.episodes,
            "step": self.steps,
            "steps": int(ep.steps),
            "a1_actions": int(ep.decisions),
            "reward": float(ep.reward),
            "success": bool(ep.success),
            "stalls": int(ep.stalls),
        }
        self._records.append(rec)
        keys = ("steps", "a1_actions", "reward", "success", "stalls")
        self._add_metrics({"episode_steps" if k == "steps" else k: float(rec[k]) for k in keys})
        self._sync_shadow()
        self._memo = self._make_memo()

    def _sync_shadow(self) -> None:
        """Bring the shadow agent to the live one's state (an episode boundary)."""
        a, s = self.agent, self._shadow
        s.learner = copy.deepcopy(a.learner)
        s.clock, s.episodes = a.clock, a.episodes
        s.world.seed = int(self.world.seed)
        s.world.steps[:] = self.world.steps
        s._transitions = dict(a._transitions)
        for key in self._touched:
            if key[0] == "tf":
                src, dst = a.tf.option(key[1], key[2]), s.tf.option(key[1], key[2])
            else:
                src, dst = a.hc.option(key[1]), s.hc.option(key[1])
            dst.learner = copy.deepcopy(src.learner)
            dst.episodes = src.episodes
        self._touched.clear()

    def _make_memo(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "nav_steps": self.nav_steps,
            "dstates": len(self._dstates),
        }

    # -- what is seen -------------------------------------------------------------------------
    def progress(self) -> dict[str, Any]:
        out = {
            **super().progress(),
            "phase": self.phase,
            "episodes_total": self.n_episodes,
            "condition": self.params.condition,
            "nav_steps": self.nav_steps,
            "successes": sum(1 for r in self._records if r["success"]),
            **self._gng_progress(),
        }
        if self.phase == "navigate":
            out["states"] = self.agent.n_states()
        return out

    def snapshot(self) -> dict[str, Any]:
        return self._episode_snapshot("reward")

    # -- checkpoints --------------------------------------------------------------------------
    def checkpoint(self, folder: Path) -> None:
        if self._gng_checkpoint(folder):
            return
        m = self._memo
        self._shadow.save(folder / "agent")
        k = m["episodes"]
        (folder / "episodes.json").write_text(json.dumps(self._records[:k]) + "\n")
        (folder / "dstates.json").write_text(json.dumps(self._dstates[: m["dstates"]]) + "\n")
        extra = {"phase": "navigate", "nav_steps": m["nav_steps"], "gng_steps": self.gng_steps}
        _write_state_json(folder, self, extra, steps=m["steps"], episodes=k)

    def restore(self, folder: Path) -> None:
        st = _read_state_json(folder, self.kind)
        if self._gng_restore(folder, st):
            return
        ex = st["extra"]
        self.agent.restore(folder / "agent")
        self._shadow.restore(folder / "agent")
        self._records = json.loads((folder / "episodes.json").read_text())
        self._dstates = json.loads((folder / "dstates.json").read_text())
        self.steps, self.episodes = int(st["steps"]), int(st["episodes"])
        self.nav_steps = int(ex["nav_steps"])
        self._metrics = []
        self._touched.clear()
        self._memo = self._make_memo()

    # -- the end ------------------------------------------------------------------------------
    def finish(self, status: str) -> None:
        self.close()
        p: NavigateParams = self.params
        t = self.task
        summary: dict[str, Any] = {
            "kind": self.kind,
            "map": self.grid.name,
            "seed": self.seed,
            "status": status,
            "condition": p.condition,
            "start": p.start,
            "goal": p.goal,
            "start_pose": list(t.start),
            "goal_xy": list(t.goal),
            "goal_radius_m": t.goal_radius,
            "max_steps": t.max_steps,
            "phase": self.phase,
            "episodes": self.episodes,
            "episodes_requested": self.n_episodes,
            "steps": self.steps,
            "nav_steps": self.nav_steps,
            "gng_steps": self.gng_steps,
            "gng_run": p.gng_run,
            "wall_s": self.wall_s,
            "definitions": {
                k: self.definitions[k]
                for k in ("episode_steps", "a1_actions", "reward", "success", "stalls")
            },
        }
        if self.phase == "navigate":
            a = self.agent
            summary |= {
                "successes": sum(1 for r in self._records if r["success"]),
                "visited_states": a.n_states(),
                "transition_entropy_bits": _finite(a.transition_entropy()),
                "options": 0 if a.tf is None else len(a.tf) + (len(a.hc) if a.hc else 0),
            }
            if self._records:
                summary["last_100"] = last_100(
                    self._records,
                    {"mean_steps": "steps", "mean_reward": "reward", "success_rate": "success"},
                )
            a.save(self.run_dir / "agent")  # the agent as it stands (mid-episode if stopped)
            self._write_episodes_csv()
        (self.run_dir / "navigate.json").write_text(json.dumps(summary, indent=2) + "\n")
        if p.figures and self.phase == "navigate" and self._records:
            self._draw(status)

    def _write_episodes_csv(self) -> None:
        self._write_records_csv(
            ["episode", "step", "steps", "a1_actions", "reward", "success", "stalls"]
        )

    def _draw(self, status: str) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from soda.sim.render import map_image

        p: NavigateParams = self.params
        g, t = self.grid, self.task
        fig = Figure(figsize=(12.0, 4.8))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 2, 1)
        ax.imshow(map_image(g), origin="lower", extent=g.extent, interpolation="nearest")
        if self._dstates:
            ends = np.array(self._dstates[-DSTATE_POINTS:])
            ax.plot(ends[:, 0], ends[:, 1], "+", color="#c828aa", ms=6, label="HC end points")
        ax.plot([t.start[0]], [t.start[1]], "ko", ms=8, label="start")
        ax.plot([t.goal[0]], [t.goal[1]], "*", color="#2a9d3a", ms=14, label="goal")
        xmin, xmax, ymin, ymax = g.extent
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=8, loc="lower left", framealpha=0.9)
        ax.set_title(f"{g.name}: {p.condition} navigation", fontsize=10)
        self._plot_learning_curve(fig.add_subplot(1, 2, 2), status)
        fig.tight_layout()
        fig.savefig(self.run_dir / "navigate.png", dpi=100)


# ------------------------------------------------------------------------------------------
# Experiments: one ``soda experiment`` in a helper thread
# ------------------------------------------------------------------------------------------
