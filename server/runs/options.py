"""Run kind ``options`` (TF, HC or A1 option training), and the learning-phase base it shares
with the ``navigate`` kind (``GNGPhaseRun``: a GNG phase, then a library stepper driven a
granted number of primitive steps at a time)."""

from __future__ import annotations

import copy
import csv
import json
import math
import shutil
import time
import zipfile
from collections.abc import Generator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from soda_lab.params import ExploreParams, OptionsParams
from soda_lab.runs.base import (
    TOP_N,
    LabRun,
    StepDriver,
    last_100,
    on_phase,
)
from soda_lab.runs.base import read_state_json as _read_state_json
from soda_lab.runs.base import write_state_json as _write_state_json
from soda_lab.runs.walk import ExploreRun

from soda.learn.gng import HomeostaticGNG
from soda.learn.high_level import HC_LEARNED, ActionProgress, HighLevelActions
from soda.learn.hill_climbing import HCParams
from soda.learn.options import (
    CAUSE_K_MARKOV,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_NOT_INITIATED,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_WINNER_CHANGED,
    OptionResult,
    Percept,
)
from soda.learn.sarsa import SarsaLambda
from soda.learn.trajectory_following import TFParams
from soda.sim.grid import OccupancyGrid
from soda.sim.poses import default_start, sample_free_poses
from soda.sim.world import BatchWorld

OPTION_CAUSES = (
    CAUSE_WINNER_CHANGED,
    CAUSE_K_MARKOV,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_NOT_INITIATED,
)
"""Codes of the ``cause`` metric: its value is the index here."""
_CAUSE_CODES = ", ".join(f"{k} {c}" for k, c in enumerate(OPTION_CAUSES))
CURVE_POINTS = 1000
"""At most this many points per learning curve in a snapshot (every k-th episode beyond)."""
DSTATE_POINTS = 1000
"""At most this many distinctive-state markers in a snapshot (the newest)."""


def _gng_run_problem(gng_run: str, map_name: str, lookup: Any) -> tuple[list[str], str] | None:
    loc = ["params", "gng_run"]
    found = lookup(gng_run)
    if found is None:
        return loc, f"no run with id {gng_run!r} in this lab (GET /api/runs lists them)"
    row, folder = found
    if row["status"] not in ("finished", "stopped"):
        return loc, f"run {gng_run} is {row['status']}: its GNG is final only once it has finished"
    base = Path(folder) / "gng"
    if not (base.with_name("gng.npz").is_file() and base.with_name("gng.json").is_file()):
        return (
            loc,
            f"run {gng_run} ({row['kind']}) has no gng.npz among its artifacts: use an explore run",
        )
    try:
        prov = json.loads(base.with_name("gng.json").read_text()).get("provenance") or {}
    except (OSError, ValueError):
        return loc, f"run {gng_run}: its gng.json cannot be read"
    trained_on = prov.get("map", row.get("map"))
    if trained_on != map_name:
        return loc, (
            f"run {gng_run} trained its GNG on map {trained_on!r}, this run is on {map_name!r}: "
            "features only mean something on the map they were learned on"
        )
    return None


def start_pose_of(grid: OccupancyGrid, name: str) -> np.ndarray:
    """[x, y, theta_rad] of a start name of the map (``"map"``: its first one)."""
    if name == "map":
        return np.array(default_start(grid), dtype=np.float64)
    starts = grid.meta.get("starts") or {}
    if name not in starts:
        names = ", ".join(sorted(starts)) or "none"
        raise ValueError(f"map {grid.name!r} has no start {name!r} (its starts: {names})")
    x, y, th = starts[name]
    return np.array([float(x), float(y), math.radians(float(th))])


class _GNGPhaseRun(LabRun):
    """Shared by the kinds that learn on a frozen GNG (``options``, ``navigate``).

    Phase ``gng`` (only without ``gng_run``): Sec. 4.2's exploration of ``gng_steps`` steps
    (an ``ExploreRun`` inside this one; its gng.npz, explore.json and trail.npy land in this
    run's folder); then phase ``learn_phase``, entered by ``_enter_learning`` (which must call
    ``_load_gng`` and set ``phase``). With ``gng_run`` the GNG is copied from that run's
    folder and the run starts in ``learn_phase``. Subclasses keep their rows in
    ``_metrics``; the helpers ``_gng_*`` are the GNG phase's share of each hook.
    """

    learn_phase: ClassVar[str] = ""

    def _write_records_csv(self, cols: list[str]) -> None:
        """``episodes.csv``: one row per record of ``self._records``, these columns."""
        with open(self.run_dir / "episodes.csv", "w", newline="") as fh:
            wr = csv.DictWriter(fh, cols, extrasaction="ignore")
            wr.writeheader()
            for r in self._records:
                wr.writerow(r)

    def _add_metrics(self, values: dict[str, Any]) -> None:
        """One metrics row per value, at the current step and episode (the lab's curves)."""
        for key, value in values.items():
            self._metrics.append(
                {"step": self.steps, "episode": self.episodes, "key": key, "value": value}
            )

    def _plot_learning_curve(self, ax: Any, status: str) -> None:
        """Primitive steps per finished episode (``self._records``) on matplotlib's ``ax``."""
        x = [r["episode"] for r in self._records]
        ax.plot(x, [r["steps"] for r in self._records], lw=0.8, color="#1f4e9c")
        ax.set_xlabel("episode")
        ax.set_ylabel("primitive steps per episode", color="#1f4e9c")
        ax.set_title(f"learning curve, {self.episodes} episodes ({status})", fontsize=10)

    _driver: StepDriver | None = None
    """The learning phase's stepper (set by ``_enter_learning``)."""

    def _init_gng_phase(self) -> None:
        p = self.params
        self.gng_steps = 0
        self.gng: HomeostaticGNG | None = None
        self._explore: ExploreRun | None = None
        if p.gng_run is not None:
            self._copy_gng(Path(self.run_dir).parent / p.gng_run)
            self.phase = self.learn_phase
            self._enter_learning()
        else:
            self.phase = "gng"
            self.total = int(p.gng_steps)
            ep = ExploreParams(steps=p.gng_steps, chunk=min(p.chunk, 10_000), figures=False)
            self._explore = ExploreRun(self.run_id, self.grid, self.seed, ep, self.run_dir)

    def _enter_learning(self) -> None:
        raise NotImplementedError

    def _copy_gng(self, source_dir: Path) -> None:
        for ext in (".npz", ".json"):
            dst = self.run_dir / f"gng{ext}"
            if not dst.is_file():  # a resumed run keeps the copy it started with
                src = source_dir / f"gng{ext}"
                if not src.is_file():
                    raise FileNotFoundError(f"{src}: the GNG of run {source_dir.name} is gone")
                shutil.copyfile(src, dst)

    def _load_gng(self) -> None:
        self.gng = HomeostaticGNG.load(self.run_dir / "gng")
        if self.gng_steps == 0:
            self.gng_steps = int(self.gng.steps)

    def _gng_chunk(self, n: int) -> int:
        """In the GNG phase, up to ``n`` exploration steps (entering the learning phase when
        the exploration ends); returns the steps left of ``n``."""
        if self.phase != "gng":
            return n
        ex = self._explore
        before = ex.steps
        if not ex.done():
            ex.step_chunk(n)
        took = ex.steps - before
        self.steps += took
        if ex.done():
            self._finish_gng()
        return n - took

    def _finish_gng(self) -> None:
        ex = self._explore
        ex.finish("finished")  # gng.npz, gng.json, explore.json, trail.npy in this folder
        self._metrics.extend(ex.take_metrics())
        self.gng_steps = ex.steps
        self._enter_learning()

    def _gng_warm_up(self) -> bool:
        if self._explore is not None and self.phase == "gng":
            self._explore.warm_up()
            return True
        return False

    def take_metrics(self) -> list[dict[str, Any]]:
        rows = self._explore.take_metrics() if self.phase == "gng" else []
        rows, self._metrics = self._metrics + rows, []
        return rows

    def _gng_progress(self) -> dict[str, Any]:
        if self.phase == "gng":
            g = self._explore.gng
            return {"gng_steps": self._explore.steps, "units": g.n_units if g else 0}
        return {"gng_steps": self.gng_steps, "units": self.gng.n_units}

    def _gng_snapshot(self) -> dict[str, Any]:
        snap = self._explore.snapshot()
        snap.update(kind=self.kind, steps=self.steps, episodes=self.episodes)
        return snap

    def prototypes(self) -> dict[str, Any] | None:
        if self.phase == "gng":
            return self._explore.prototypes()
        g = self.gng
        return {"weights": g.weights_of_alive.astype(np.float32), "ids": g.unit_ids.tolist()}

    def _gng_checkpoint(self, folder: Path) -> bool:
        """In the GNG phase: write the exploration's checkpoint, True."""
        if self.phase != "gng":
            return False
        sub = folder / "explore"
        sub.mkdir()
        self._explore.checkpoint(sub)
        _write_state_json(folder, self, {"phase": "gng"})
        return True

    def _gng_restore(self, folder: Path, st: dict[str, Any]) -> bool:
        """Restore a GNG-phase checkpoint (True), or enter the learning phase for the
        subclass to restore its own (False)."""
        self.wall_s = st["wall_s"]
        ex = st["extra"]
        if ex["phase"] == "gng":
            self._explore.restore(folder / "explore")
            self.steps = self._explore.steps
            return True
        if self.phase != self.learn_phase:
            self.gng_steps = int(ex["gng_steps"])
            self._enter_learning()
        return False

    def done(self) -> bool:
        return self.phase == self.learn_phase and self.episodes >= self.n_episodes

    def step_chunk(self, n: int) -> None:
        """GNG-phase steps first, the rest taken by the learning phase's stepper."""
        t0 = time.perf_counter()
        left = self._gng_chunk(int(n))
        if self.phase == self.learn_phase and left > 0 and not self.done():
            self._driver.advance(left)
        self.wall_s += time.perf_counter() - t0

    def close(self) -> None:
        if self._driver is not None:
            self._driver.close()

    def _episode_snapshot(self, reward_key: str) -> dict[str, Any]:
        """The scene snapshot of the learning phase: the robot, the current option's path,
        the HC end points so far and the per-episode curve (``reward_key`` of the records)."""
        if self.phase == "gng":
            return self._gng_snapshot()
        w = self.world
        ids, _ = self.percept(np.ascontiguousarray(w.ranges[0]), TOP_N, 0)
        n = len(self._records)
        stride = max(1, math.ceil(n / CURVE_POINTS))
        recs = self._records[stride - 1 :: stride] if n else []
        if recs and recs[-1] is not self._records[-1]:
            recs.append(self._records[-1])
        cur = self._current
        return self.scene_snapshot(
            w,
            winner=int(ids[0]),
            top_n=[int(u) for u in ids],
            gng={"units": self.gng.n_units, "edges": self.gng.n_edges, "error": None},
            curves={
                "x": [r["episode"] for r in recs],
                "episode_length": [r["steps"] for r in recs],
                "reward": [r[reward_key] for r in recs],
            }
            if recs
            else None,
            option=None if cur is None else {"kind": cur["kind"], "poses": list(cur["poses"])},
            dstates=list(self._dstates[-DSTATE_POINTS:]),
        )

    def checkpoint_step(self) -> int:
        # Learning-phase checkpoints hold the state at the last finished episode (``_memo``).
        return self.steps if self.phase == "gng" else int(self._memo["steps"])


class OptionsRun(_GNGPhaseRun):
    """``options``: train TF, HC or A1 options from a start pose (Sec. 3.3-3.5, 5.1-5.2).

    Phase ``gng`` (only without ``gng_run``): Sec. 4.2's exploration of ``gng_steps`` steps
    (an ``ExploreRun`` inside this one; its gng.npz, explore.json and trail.npy land in this
    run's folder). Phase ``options``: ``episodes`` episodes on that frozen GNG; each resets
    the robot to the start (a map start, or a free pose per episode drawn from the seed) and
    runs, learning (Sarsa(lambda), thesis parameters):

    - ``tf``: ``TFOptions.run(world, action)``: TF_ij with j the start scan's winner;
    - ``hc``: ``HCOptions.run(world)``: HC_i with i the start scan's winner;
    - ``a1``: TF_ij, then HC_k with k the winner where TF ended (one A1 action).

    Noise comes from the world's running step counters (no episode replays another's), as in
    E5.1. The episodes are one stepper over the library's own option steppers (``tf``:
    ``TFOptions.steps``, ``hc``: ``HCOptions.steps``, ``a1``: ``HighLevelActions.steps``),
    driven by ``StepDriver``: ``step_chunk(n)`` is exactly n primitive steps, also in the
    middle of an option, and a paused run's ``step`` moves the robot one primitive step
    along the option's policy (at an episode boundary the step first puts the robot back at
    the start, then takes the new episode's first step). In the GNG phase a step is one
    exploration step.
    """

    kind = "options"
    params_model = OptionsParams
    learn_phase = "options"
    definitions: ClassVar[dict[str, str]] = {
        "episode_steps": "primitive steps of the episode (a1: TF's plus HC's)",
        "pseudo_return": "undiscounted sum of the pseudo-rewards over the episode (TF eq. 3.6, "
        "HC eq. 3.15; a1: TF's plus HC's)",
        "final_activation": "f(y_T) of the (last) option's feature at the episode's last scan, "
        "eq. 3.1 (dimensionless, in [0, 1]; a1: the HC climb's)",
        "cause": f"why the (last) option stopped, coded: {_CAUSE_CODES}",
        "feature": "GNG unit id of the episode's first option: j of TF_ij, i of HC_i",
        "tf_steps": "a1 only: primitive steps of the TF part",
        "tf_cause": f"a1 only: why the TF part stopped (codes as cause: {_CAUSE_CODES})",
        **ExploreRun.definitions,
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        p: OptionsParams = params
        self.n_episodes = int(p.episodes)
        self.world = BatchWorld(grid, seed=self.seed)
        if p.start == "random":
            r = self.world.robot.radius + 0.05
            self._random_starts = sample_free_poses(grid, self.n_episodes, r, seed=self.seed)
            self._fixed_start = None
        else:
            self._random_starts = None
            self._fixed_start = start_pose_of(grid, p.start)
        self.world.reset(self._start_for(0)[None])
        self._metrics: list[dict[str, Any]] = []
        self._records: list[dict[str, Any]] = []  # one per finished episode
        self._dstates: list[list[float]] = []  # HC end points [x, y]
        self._current: dict[str, Any] = {"kind": "TF", "poses": []}
        self.option_steps = 0
        self._init_gng_phase()

    # -- set-up -----------------------------------------------------------------------------
    @classmethod
    def check_request(cls, params, map_name, load_grid, lookup):
        if params.gng_run is not None:
            problem = _gng_run_problem(params.gng_run, map_name, lookup)
            if problem is not None:
                return problem
        if params.start not in ("map", "random"):
            try:
                start_pose_of(load_grid(), params.start)
            except ValueError as exc:
                return ["params", "start"], f"{exc}; or 'map', 'random'"
        return None

    def _enter_learning(self) -> None:
        p: OptionsParams = self.params
        self._load_gng()
        self.percept = Percept(self.gng)  # needs sigma > 0 (edges), eq. 3.1
        self.actions = HighLevelActions(
            self.percept,
            HC_LEARNED,
            TFParams(top_n=p.tf_top_n, max_steps=p.max_steps),
            HCParams(top_n=p.hc_top_n, max_steps=p.max_steps),
            tf_seed=self.seed,
            hc_seed=self.seed,
        )
        self.tf, self.hc = self.actions.tf, self.actions.hc
        self._driver = StepDriver(self._episodes(), self._on_step)
        self._memo_learners: dict[str, tuple[SarsaLambda, int]] = {}
        self._memo = self._make_memo()
        self.phase = "options"
        self.total = 0
        self.percept(self.world.ranges[0], TOP_N, 0)  # compiles (or loads) the kernel now

    def _start_for(self, episode: int) -> np.ndarray:
        if self._random_starts is not None:
            return self._random_starts[episode % len(self._random_starts)]
        return self._fixed_start  # type: ignore[return-value]

    def warm_up(self) -> None:
        if not self._gng_warm_up():
            scratch = BatchWorld(self.grid, seed=self.seed)
            scratch.reset(self.world.poses.copy())
            scratch.step(np.zeros((1, 2)))

    # -- stepping ---------------------------------------------------------------------------
    def _on_step(self, res: Any) -> None:
        """After each primitive step of an option."""
        self.steps += 1
        self.option_steps += 1
        self._current["poses"].append([float(res.poses[0, 0]), float(res.poses[0, 1])])

    def _begin_option(self, kind: str, at: np.ndarray | None = None) -> None:
        x, y = (float(v) for v in (self.world.poses[0] if at is None else at)[:2])
        self._current = {"kind": kind, "poses": [[x, y]]}

    def _episodes(self) -> Generator[Any, None, None]:
        """The episodes, one primitive step per ``next()`` (``StepDriver``)."""
        p: OptionsParams = self.params
        while self.episodes < self.n_episodes:
            self.world.reset(self._start_for(self.episodes)[None])
            results: list[tuple[str, OptionResult]] = []
            self._begin_option("HC" if p.option == "hc" else "TF")
            if p.option == "tf":
                r = yield from self.tf.steps(self.world, p.action, learn=True)
                results.append((f"tf_a{p.action}_f{r.feature}", r))
            elif p.option == "hc":
                r = yield from self.hc.steps(self.world, learn=True)
                results.append((f"hc_f{r.feature}", r))
            else:
                prog = ActionProgress()
                steps = self.actions.steps(self.world, p.action, learn=True, progress=prog)
                out = yield from on_phase(
                    steps, prog, lambda pr: self._begin_option("HC", pr.tf.end_pose)
                )
                results.append((f"tf_a{p.action}_f{out.tf.feature}", out.tf))
                results.append((f"hc_f{out.hc.feature}", out.hc))
            if p.option != "tf":
                end = results[-1][1].end_pose
                self._dstates.append([float(end[0]), float(end[1])])
            self._end_episode(results)

    def _end_episode(self, results: list[tuple[str, OptionResult]]) -> None:
        p: OptionsParams = self.params
        first, last = results[0][1], results[-1][1]
        self.episodes += 1
        rec = {
            "episode": self.episodes,
            "step": self.steps,
            "option": p.option,
            "feature": first.feature,
            "steps": sum(r.steps for _, r in results),
            "pseudo_return": sum(r.pseudo_return for _, r in results),
            "final_activation": last.final_activation,
            "cause": last.cause,
            "end_x": float(last.end_pose[0]),
            "end_y": float(last.end_pose[1]),
        }
        if p.option == "a1":
            rec |= {"tf_steps": first.steps, "tf_cause": first.cause, "hc_feature": last.feature}
        self._records.append(rec)
        values: dict[str, float] = {
            "episode_steps": rec["steps"],
            "pseudo_return": rec["pseudo_return"],
            "final_activation": rec["final_activation"],
            "cause": OPTION_CAUSES.index(last.cause),
            "feature": first.feature,
        }
        if p.option == "a1":
            values |= {"tf_steps": first.steps, "tf_cause": OPTION_CAUSES.index(first.cause)}
        self._add_metrics(values)
        for name, r in results:
            opt = (
                self.tf.option(p.action, r.feature)
                if name.startswith("tf")
                else self.hc.option(r.feature)
            )
            self._memo_learners[name] = (copy.deepcopy(opt.learner), opt.episodes)
        self._memo = self._make_memo()

    def _make_memo(self) -> dict[str, Any]:
        """The state at this episode boundary (what a checkpoint writes)."""
        w = self.world
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "option_steps": self.option_steps,
            "learners": dict(self._memo_learners),
            "world": {
                "poses": w.poses.copy(),
                "world_steps": w.steps.copy(),
                "ranges": w.ranges.copy(),
                "stall": w.stall.copy(),
            },
        }

    # -- what is seen -------------------------------------------------------------------------
    def progress(self) -> dict[str, Any]:
        out = {
            **super().progress(),
            "phase": self.phase,
            "episodes_total": self.n_episodes,
            "option_steps": self.option_steps,
            **self._gng_progress(),
        }
        if self.phase == "options":
            out["options"] = len(self.tf) + len(self.hc)
            out["states"] = sum(o.learner.n_states() for _, o in self.tf.items()) + sum(
                o.learner.n_states() for _, o in self.hc.items()
            )
        return out

    def snapshot(self) -> dict[str, Any]:
        return self._episode_snapshot("pseudo_return")

    # -- checkpoints --------------------------------------------------------------------------
    def checkpoint(self, folder: Path) -> None:
        if self._gng_checkpoint(folder):
            return
        m = self._memo
        np.savez(folder / "state.npz", **m["world"])
        (folder / "learners").mkdir()
        learners = {}
        for name, (learner, episodes) in m["learners"].items():
            learner.save(folder / "learners" / name)
            learners[name] = episodes
        k = m["episodes"]
        (folder / "episodes.json").write_text(json.dumps(self._records[:k]) + "\n")
        extra = {
            "phase": "options",
            "option_steps": m["option_steps"],
            "gng_steps": self.gng_steps,
            "learners": learners,
        }
        _write_state_json(folder, self, extra, steps=m["steps"], episodes=k)

    def restore(self, folder: Path) -> None:
        st = _read_state_json(folder, self.kind)
        ex = st["extra"]
        if self._gng_restore(folder, st):
            return
        p: OptionsParams = self.params
        with np.load(folder / "state.npz", allow_pickle=False) as z:
            w = self.world
            w.reset(z["poses"])
            w.steps[:] = z["world_steps"]
            w.ranges[:] = z["ranges"]
            w.stall[:] = z["stall"]
        self._memo_learners = {}
        for name, episodes in ex["learners"].items():
            parts = name.split("_")  # tf_a<i>_f<j> | hc_f<i>
            if parts[0] == "tf":
                opt = self.tf.option(int(parts[1][1:]), int(parts[2][1:]))
            else:
                opt = self.hc.option(int(parts[1][1:]))
            opt.learner = SarsaLambda.load(folder / "learners" / name)
            opt.episodes = int(episodes)
            self._memo_learners[name] = (copy.deepcopy(opt.learner), opt.episodes)
        self._records = json.loads((folder / "episodes.json").read_text())
        if p.option in ("hc", "a1"):
            self._dstates = [[r["end_x"], r["end_y"]] for r in self._records]
        self.steps, self.episodes = int(st["steps"]), int(st["episodes"])
        self.option_steps = int(ex["option_steps"])
        self._metrics = []
        self._memo = self._make_memo()

    # -- the end ------------------------------------------------------------------------------
    def finish(self, status: str) -> None:
        self.close()
        p: OptionsParams = self.params
        summary: dict[str, Any] = {
            "kind": self.kind,
            "map": self.grid.name,
            "seed": self.seed,
            "status": status,
            "option": p.option,
            "start": p.start,
            "action": p.action,
            "phase": self.phase,
            "episodes": self.episodes,
            "episodes_requested": self.n_episodes,
            "steps": self.steps,
            "option_steps": self.option_steps,
            "gng_steps": self.gng_steps,
            "gng_run": p.gng_run,
            "wall_s": self.wall_s,
            "definitions": {
                k: v
                for k, v in self.definitions.items()
                if k in ("episode_steps", "pseudo_return", "final_activation", "cause", "feature")
            },
        }
        if self.phase == "options":
            if self._records:
                summary["last_100"] = last_100(
                    self._records,
                    {
                        "mean_steps": "steps",
                        "mean_pseudo_return": "pseudo_return",
                        "mean_final_activation": "final_activation",
                    },
                )
            summary["options"] = self._save_qtables()
            self._write_episodes_csv()
        (self.run_dir / "options.json").write_text(json.dumps(summary, indent=2) + "\n")
        if p.figures and self.phase == "options" and self._records:
            self._draw(status)

    def _save_qtables(self) -> dict[str, dict[str, Any]]:
        """Every option's Sarsa table as it stands, in qtables/ and qtables.zip."""
        folder = self.run_dir / "qtables"
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        out = {}
        opts = [(f"tf_a{i}_f{j}", o) for (i, j), o in self.tf.items()]
        opts += [(f"hc_f{i}", o) for i, o in self.hc.items()]
        for name, opt in opts:
            opt.learner.save(folder / name, provenance={"run_id": self.run_id, "option": name})
            out[name] = {"episodes": opt.episodes, "states": opt.learner.n_states()}
        with zipfile.ZipFile(self.run_dir / "qtables.zip", "w", zipfile.ZIP_DEFLATED) as zf:
            for f in sorted(folder.iterdir()):
                zf.write(f, f"qtables/{f.name}")
        return out

    def _write_episodes_csv(self) -> None:
        self._write_records_csv(
            [
                "episode",
                "step",
                "option",
                "feature",
                "steps",
                "pseudo_return",
                "final_activation",
                "cause",
                "end_x",
                "end_y",
                "tf_steps",
                "tf_cause",
                "hc_feature",
            ]
        )

    def _draw(self, status: str) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from soda.sim.render import map_image

        p: OptionsParams = self.params
        g = self.grid
        fig = Figure(figsize=(12.0, 4.8))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 2, 1)
        ax.imshow(map_image(g), origin="lower", extent=g.extent, interpolation="nearest")
        ends = np.array([[r["end_x"], r["end_y"]] for r in self._records])
        colour = "#c828aa" if p.option in ("hc", "a1") else "#1e78e6"
        label = (
            "HC end points (distinctive states)" if p.option in ("hc", "a1") else "TF end points"
        )
        ax.plot(ends[:, 0], ends[:, 1], "+", color=colour, ms=6, label=label)
        poses = np.array(self._current["poses"])
        if len(poses) > 1:
            c = "#f08c14" if self._current["kind"] == "HC" else "#1e78e6"
            ax.plot(
                poses[:, 0],
                poses[:, 1],
                color=c,
                lw=1.2,
                label=f"last {self._current['kind']} path",
            )
        if self._fixed_start is not None:
            ax.plot([self._fixed_start[0]], [self._fixed_start[1]], "ko", ms=8, label="start")
        xmin, xmax, ymin, ymax = g.extent
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=8, loc="lower left", framealpha=0.9)
        ax.set_title(f"{g.name}: {p.option.upper()} options from {p.start}", fontsize=10)
        ax2 = fig.add_subplot(1, 2, 2)
        x = [r["episode"] for r in self._records]
        ax2.plot(x, [r["steps"] for r in self._records], lw=0.8, color="#1f4e9c")
        ax2.set_xlabel("episode")
        ax2.set_ylabel("primitive steps per episode", color="#1f4e9c")
        ax3 = ax2.twinx()
        ax3.plot(x, [r["pseudo_return"] for r in self._records], lw=0.8, color="#e08000")
        ax3.set_ylabel("pseudo-return", color="#e08000")
        ax2.set_title(f"learning curves, {self.episodes} episodes ({status})", fontsize=10)
        fig.tight_layout()
        fig.savefig(self.run_dir / "options.png", dpi=100)


# The GNG-phase base, shared with the navigate kind (soda_lab.runs.navigate).
GNGPhaseRun = _GNGPhaseRun
gng_run_problem = _gng_run_problem
