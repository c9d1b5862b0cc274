"""What a run offers the teaching demo, loaded once per GNG file, and the demo's caches.

A run can be shown when it trained a GNG (explore, options and navigate runs) and is not
running. Its GNG is the final one in the run folder, else its latest checkpoint's; its
learned options are the files an options run (``qtables/``, checkpoints' ``learners/``) or a
navigate run (``agent/options/``, ``NavigationAgent.save``) wrote.

``DemoLab`` holds, for the routes of ``soda_lab.api.demo``: the newest loaded runs, the
activation fields within a memory budget, and the newest ``MAX_SESSIONS`` policy sessions
(in memory: lost when the server stops).
"""

from __future__ import annotations

import math
import secrets
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from soda_lab.errors import ApiError
from soda_lab.params import NavigateParams
from soda_lab.runs.a2 import a1_task, kept_abstraction
from soda_lab.runs.base import latest_checkpoint
from soda_lab.runs.navigate import navigation_task

from soda.learn.activation_map import ActivationField, activation_field
from soda.learn.features import FeatureMap
from soda.learn.gng import HomeostaticGNG
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import EpisodeTrace, NavigationAgent
from soda.learn.options import Percept
from soda.learn.places import Abstraction
from soda.learn.sarsa import SarsaLambda
from soda.learn.trajectory_following import TFParams
from soda.sim.env import NavTask
from soda.sim.geometry import WallGeometry, wall_geometry
from soda.sim.grid import OccupancyGrid

DEMO_KINDS = ("explore", "options", "navigate", "a2")
DEMO_STATUSES = ("finished", "stopped", "paused", "interrupted", "crashed")
MAX_SCANS = 120_000
"""Most noise-free scans one activation field may cast (free points x headings); about
90 MB of float32 scans. A T-Maze at 0.1 m x 16 headings is about 25,000."""
FIELD_CACHE_BYTES = 256 * 1024 * 1024
MAX_SESSIONS = 16
MAX_RUNS = 8
"""Loaded runs kept (each holds its GNG, map and wall geometry)."""


class DemoError(ApiError):
    """An answer other than 200: ``status``, ``loc`` (for 422: the field) and the message."""


@dataclass
class RunDemo:
    """A run's frozen GNG and where its learned options are (loaded once per GNG file)."""

    run_id: str
    kind: str
    status: str
    grid: OccupancyGrid
    gng_base: Path
    stamp: float
    features: FeatureMap
    percept: Percept
    gng_edges: np.ndarray
    hc_files: dict[int, Path]
    tf_files: dict[tuple[int, int], Path]
    agent_dir: Path | None
    config: dict[str, Any]
    seed: int
    geometry: WallGeometry
    run_dir: Path

    def task(self) -> NavTask:
        """The navigate (or a2) run's task, as the run built it (``soda_lab.runs``)."""
        if self.kind == "a2":
            return a1_task(self.grid, self.run_dir.parent / str(self.config["a1_run"]))[0]
        return navigation_task(self.grid, NavigateParams(**self.config))

    def a2_abstraction(self) -> tuple[Abstraction, list[EpisodeTrace], list[bool]]:
        """An a2 run's places, paths and gateways, its traces and their success flags: what
        the run learned over (``soda_lab.runs.a2.kept_abstraction``, its own split)."""
        return kept_abstraction(self.run_dir, self.config, self.grid, self.task())

    def saved_agent(self, condition: str) -> tuple[NavigationAgent, NavTask]:
        """The navigate run's saved agent (``condition`` A1, TF or A0) and its task; a 409
        when it has saved none yet or its files do not load."""
        if self.agent_dir is None:
            raise DemoError(
                409,
                f"run {self.run_id} has not saved its agent yet "
                "(at the end, or at a checkpoint after an episode)",
            )
        try:
            task = self.task()
            agent = NavigationAgent(self.grid, task, self.percept, condition, self.seed)
            agent.restore(self.agent_dir)
        except (ValueError, OSError, KeyError) as exc:
            raise DemoError(
                409, f"run {self.run_id}: its saved agent cannot be loaded: {exc}"
            ) from None
        return agent, task

    def hc_params(self) -> HCParams:
        """HC_i's parameters as the run built them."""
        if self.kind == "options":  # as OptionsRun built them
            c = self.config
            return HCParams(
                top_n=int(c.get("hc_top_n", 4)), max_steps=int(c.get("max_steps", 2000))
            )
        return HCParams()  # NavigationAgent's default

    def tf_params(self) -> TFParams:
        """TF_ij's parameters as the run built them."""
        if self.kind == "options":
            c = self.config
            return TFParams(
                top_n=int(c.get("tf_top_n", 3)), max_steps=int(c.get("max_steps", 2000))
            )
        return TFParams()


def latest_checkpoint_dir(run_dir: Path) -> Path | None:
    found = latest_checkpoint(run_dir)
    return found[0] if found else None


def gng_base(run_dir: Path) -> Path | None:
    """The run's GNG: the final one in the run folder, else its latest checkpoint's."""
    for folder in (run_dir, latest_checkpoint_dir(run_dir)):
        if (
            folder is not None
            and (folder / "gng.npz").is_file()
            and (folder / "gng.json").is_file()
        ):
            return folder / "gng"
    return None


def learned_files(
    kind: str, run_dir: Path
) -> tuple[dict[int, Path], dict[tuple[int, int], Path], Path | None]:
    """Learned HC_i and TF_ij tables (base paths) and the navigation agent folder, if any.

    options runs save ``qtables/hc_f<i>``, ``qtables/tf_a<i>_f<j>`` at the end and
    ``learners/...`` in checkpoints; navigate runs save ``agent/options/hc_<i>``,
    ``agent/options/tf_<i>_<j>`` (``NavigationAgent.save``)."""
    hc: dict[int, Path] = {}
    tf: dict[tuple[int, int], Path] = {}
    agent: Path | None = None
    ck = latest_checkpoint_dir(run_dir)
    if kind == "options":
        for folder in (run_dir / "qtables", ck / "learners" if ck else None):
            if folder is None or not folder.is_dir():
                continue
            for p in sorted(folder.glob("*.json")):
                parts = p.stem.split("_")
                try:
                    if parts[0] == "hc" and len(parts) == 2:
                        hc.setdefault(int(parts[1][1:]), p.with_suffix(""))
                    elif parts[0] == "tf" and len(parts) == 3:
                        tf.setdefault((int(parts[1][1:]), int(parts[2][1:])), p.with_suffix(""))
                except ValueError:
                    continue
            if hc or tf:
                break
    elif kind == "a2":  # the learned A2 agent, saved at the end (``A2Agent.save``)
        if (run_dir / "agent" / "a2.json").is_file():
            agent = run_dir / "agent"
    elif kind == "navigate":
        for folder in (run_dir / "agent", ck / "agent" if ck else None):
            if folder is not None and (folder / "agent.json").is_file():
                agent = folder
                break
        if agent is not None:
            for p in sorted((agent / "options").glob("*.json")):
                parts = p.stem.split("_")
                try:
                    if parts[0] == "hc" and len(parts) == 2:
                        hc[int(parts[1])] = p.with_suffix("")
                    elif parts[0] == "tf" and len(parts) == 3:
                        tf[(int(parts[1]), int(parts[2]))] = p.with_suffix("")
                except ValueError:
                    continue
    return hc, tf, agent


def learner_from(path: Path, what: str) -> SarsaLambda:
    """A saved option learner; a 409 naming ``what`` when its file cannot be read."""
    try:
        return SarsaLambda.load(path)
    except ValueError as exc:
        raise DemoError(409, f"the learned {what} cannot be read: {exc}") from None


class DemoLab:
    """The demo's view of the lab: runs by id (``run``), fields (``field``), sessions."""

    def __init__(self, store: Any, maps: Any, manager: Any) -> None:
        self.store, self.maps, self.manager = store, maps, manager
        self._runs: OrderedDict[str, RunDemo] = OrderedDict()
        self._fields: OrderedDict[tuple[Any, ...], ActivationField] = OrderedDict()
        self._sessions: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self._answers: OrderedDict[tuple[Any, ...], dict[str, Any]] = OrderedDict()
        self._lock = threading.Lock()
        self._field_lock = threading.Lock()  # one field cast at a time (2 cores: no point in more)

    def run(self, run_id: str) -> RunDemo:
        """The run's demo (404 unknown, 409 without a usable GNG), loaded once per GNG file."""
        row = self.manager.get(run_id)
        if row is None:
            raise DemoError(404, f"no run with id {run_id!r}")
        kind, status = row["kind"], row["status"]
        if kind not in DEMO_KINDS:
            raise DemoError(
                409,
                f"run {run_id} is a {kind} run: it trains no GNG. Start an Explore run on the "
                "Runs page and come back.",
            )
        run_dir = self.store.run_dir(run_id)
        base = gng_base(run_dir)
        if base is None:
            raise DemoError(
                409,
                f"run {run_id} ({kind}, {status}) has no trained GNG yet (no gng.npz in its "
                "folder or checkpoints): let it run longer or pause it, then come back.",
            )
        stamp = (base.with_suffix(".npz")).stat().st_mtime
        with self._lock:
            hit = self._runs.get(run_id)
            if hit is not None and hit.stamp == stamp and hit.gng_base == base:
                hit.status = status
                self._runs.move_to_end(run_id)
                return hit
        try:
            gng = HomeostaticGNG.load(base)
            grid = self.maps.load(row["map"])
        except (KeyError, ValueError, OSError) as exc:
            raise DemoError(409, f"run {run_id}: its GNG or map cannot be read: {exc}") from None
        fm = FeatureMap.from_gng(gng)
        if not (math.isfinite(fm.sigma) and fm.sigma > 0):
            raise DemoError(
                409, f"run {run_id}: its GNG has no edges yet (sigma undefined, eq. 3.2)"
            )
        if fm.dim != 180:
            raise DemoError(409, f"run {run_id}: prototypes of {fm.dim} values, the laser has 180")
        hc, tf, agent = learned_files(kind, run_dir)
        d = RunDemo(
            run_id=run_id,
            kind=kind,
            status=status,
            grid=grid,
            gng_base=base,
            stamp=stamp,
            features=fm,
            percept=Percept(fm),
            gng_edges=gng.edges,
            hc_files=hc,
            tf_files=tf,
            agent_dir=agent,
            config=dict(row.get("config") or {}),
            seed=int(row["seed"]),
            geometry=wall_geometry(grid),
            run_dir=run_dir,
        )
        with self._lock:
            self._runs[run_id] = d
            self._runs.move_to_end(run_id)
            while len(self._runs) > MAX_RUNS:
                self._runs.popitem(last=False)
        return d

    def field(self, d: RunDemo, spacing: float, headings: tuple[float, ...]) -> ActivationField:
        """The run's activation field on a lattice (``soda.learn.activation_map``), cached
        per (run, GNG file, spacing, headings) within ``FIELD_CACHE_BYTES``."""
        key = (d.run_id, d.stamp, round(spacing, 4), headings)
        with self._lock:
            hit = self._fields.get(key)
            if hit is not None:
                self._fields.move_to_end(key)
                return hit
        with self._field_lock:
            with self._lock:
                hit = self._fields.get(key)
            if hit is not None:
                return hit
            try:
                f = activation_field(
                    d.grid, d.features, list(headings), spacing, max_scans=MAX_SCANS
                )
            except ValueError as exc:
                raise DemoError(422, str(exc), ["query", "step"]) from None
        with self._lock:
            self._fields[key] = f
            total = sum(v.nbytes for v in self._fields.values())
            while len(self._fields) > 1 and total > FIELD_CACHE_BYTES:
                _, old = self._fields.popitem(last=False)
                total -= old.nbytes
        return f

    def answer(self, key: tuple[Any, ...], make: Any) -> dict[str, Any]:
        """``make()``, kept under ``key`` (the newest ``MAX_RUNS``): an answer that only
        depends on a run's saved files, e.g. its places (key: run, GNG file stamp, ...)."""
        with self._lock:
            hit = self._answers.get(key)
        if hit is not None:
            return hit
        out = make()
        with self._lock:
            self._answers[key] = out
            while len(self._answers) > MAX_RUNS:
                self._answers.popitem(last=False)
        return out

    def keep_session(self, sess: dict[str, Any]) -> str:
        """Store a new policy session; its id. The oldest beyond ``MAX_SESSIONS`` go."""
        sid = secrets.token_hex(8)
        with self._lock:
            self._sessions[sid] = sess
            while len(self._sessions) > MAX_SESSIONS:
                self._sessions.popitem(last=False)
        return sid

    def session(self, sid: str, run_id: str) -> dict[str, Any]:
        """The session ``sid`` of run ``run_id``; a 422 on ``session`` when there is none."""
        with self._lock:
            sess = self._sessions.get(sid)
        if sess is None or sess["run_id"] != run_id:
            raise DemoError(
                422,
                f"no demo session {sid!r} for run {run_id} (sessions end when the server restarts; press Reset)",
                ["body", "session"],
            )
        return sess
