"""The teaching demos' endpoints (issue 7): units, activation maps, options from a click.

``build_router(store, maps, manager)`` returns an ``APIRouter`` (prefix ``/api``) that
``soda_lab.app.create_app`` includes. The page is ``web_assets/demo.html``.

Endpoints (poses are ``x`` m, ``y`` m, ``theta_deg`` degrees counter-clockwise from +x)::

    GET  /api/demo/runs                     runs with a trained GNG (explore, options, navigate
                                            runs finished, stopped, paused or interrupted)
    GET  /api/runs/{id}/demo                what the run can show: map, laser, robot, units,
                                            learned HC_i / TF_ij options, A1 policy, task
    GET  /api/runs/{id}/demo/units          prototypes w_i (metres), GNG edges, neighbours, sigma
    GET  /api/runs/{id}/demo/activation     ?unit=U&heading=DEG|max&step=0.1&headings=16: unit U's
                                            activation over the floor (eq. 3.1, noise-free scans)
                                            and the winner map (perceptual neighbourhoods)
    POST /api/runs/{id}/demo/scan           {x, y, theta_deg}: noise-free scan, winner, Top-5,
                                            every unit's activation
    POST /api/runs/{id}/demo/hill-climb     {x, y, theta_deg, unit, method: learned|sampling|
                                            model, noise, seed}: one climb, its trace, why it
                                            stopped, and a noise-free local-maximum check
    POST /api/runs/{id}/demo/tf             {x, y, theta_deg, action, method: learned|open_loop,
                                            noise, seed}: one TF_ij run (j = the winner there)
    POST /api/runs/{id}/demo/policy/reset   navigate runs (A1 or TF agents): a demo session at
                                            the task's start -> {"session", ...}
    POST /api/runs/{id}/demo/policy/step    {session}: ONE greedy high-level action, labelled

Errors: unknown run 404; a run without a GNG (or one the demo cannot use) 409; bad fields
422 shaped like the app's validation errors (``detail[].loc`` names the field, ``message``
says the problem): an unknown unit, a pose off the map or in a wall, a method the run
cannot do (learned options only exist in options and navigate runs), an unknown session.

The maths lives in the library: ``soda.learn.activation_map`` (activation and winner maps),
``soda.learn.hill_climbing`` (``HillClimbing``, ``sampling_hc``, ``model_hc``),
``soda.learn.trajectory_following`` (``TrajectoryFollowing``, ``open_loop_tf``),
``soda.learn.navigation`` (``NavigationAgent``). Everything numeric runs in ``def`` endpoints
(FastAPI's threadpool), so the event loop never waits on it. Activation fields are cached
per (run, GNG file, spacing, headings) within a memory budget; demo sessions live in memory
(the newest ``MAX_SESSIONS``) and are lost when the server stops.
"""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, Field
from soda_lab.errors import ApiError

from soda.learn.activation_map import (
    DEFAULT_HEADINGS,
    ActivationField,
    activation_field,
    noise_free_scans,
)
from soda.learn.features import FeatureMap
from soda.learn.gng import HomeostaticGNG
from soda.learn.hill_climbing import HCParams, HillClimbing, model_hc, sampling_hc
from soda.learn.options import (
    CAUSE_K_MARKOV,
    CAUSE_LEFT_NEIGHBOURHOOD,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_NOT_INITIATED,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_WINNER_CHANGED,
    OptionResult,
    Percept,
)
from soda.learn.sarsa import SarsaLambda
from soda.learn.trajectory_following import TFParams, TrajectoryFollowing, open_loop_tf
from soda.sim.geometry import WallGeometry, wall_geometry
from soda.sim.grid import OccupancyGrid
from soda.sim.motor import A0, A0_NAMES
from soda.sim.world import BatchWorld

DEMO_KINDS = ("explore", "options", "navigate")
DEMO_STATUSES = ("finished", "stopped", "paused", "interrupted", "crashed")
MAX_SCANS = 120_000
"""Most noise-free scans one activation field may cast (free points x headings); about
90 MB of float32 scans. A T-Maze at 0.1 m x 16 headings is about 25,000."""
FIELD_CACHE_BYTES = 256 * 1024 * 1024
MAX_SESSIONS = 16
MAX_TRACE_POINTS = 4000
"""Longer traces are thinned (every k-th point, the last always kept) before sending."""
TOP_N = 5
ACTION_WORDS = ("forward", "backward", "turn left", "turn right")
"""A0 in words for a class (``A0_NAMES`` order)."""

# -- request bodies ----------------------------------------------------------------------------


class PoseBody(BaseModel):
    x: float = Field(description="Robot centre x, metres (map frame).")
    y: float = Field(description="Robot centre y, metres (map frame).")
    theta_deg: float = Field(0.0, description="Heading, degrees counter-clockwise from +x.")


class HillClimbBody(PoseBody):
    unit: int | Literal["winner"] = Field(
        "winner", description="GNG unit id i of HC_i, or 'winner': the winner at the pose."
    )
    method: Literal["learned", "sampling", "model"] = Field(
        "sampling",
        description="'learned': the run's learned HC_i (options and navigate runs); "
        "'sampling': try every action and undo it (Table 3.2, eq. 3.8-3.9); 'model': the "
        "hand-coded linear predictive model (Sec. 5.2.1).",
    )
    noise: bool = Field(
        False, description="Motor and laser noise on (the thesis's robot, Sec. 4.1)."
    )
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seeds the noise (when on).")


class TFBody(PoseBody):
    action: int = Field(
        0, ge=0, le=3, description="i of TF_ij: A0 index 0 forward, 1 backward, 2 left, 3 right."
    )
    method: Literal["learned", "open_loop"] = Field(
        "open_loop",
        description="'learned': the run's learned TF_ij (j = the winner at the pose); "
        "'open_loop': repeat a_i until the winner changes (Table 3.1).",
    )
    noise: bool = Field(False, description="Motor and laser noise on (Sec. 4.1).")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="Seeds the noise (when on).")


class PolicyStepBody(BaseModel):
    session: str = Field(description="The id policy/reset answered.")


class PolicyResetBody(BaseModel):
    pass


# -- what a run offers (plumbing: files of the run folder) -------------------------------------


class DemoError(ApiError):
    """An answer other than 200: ``status``, ``loc`` (for 422: the field) and the message."""


@dataclass
class _RunDemo:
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


def _latest_checkpoint_dir(run_dir: Path) -> Path | None:
    from soda_lab.runs.base import latest_checkpoint

    found = latest_checkpoint(run_dir)
    return found[0] if found else None


def _gng_base(run_dir: Path) -> Path | None:
    """The run's GNG: the final one in the run folder, else its latest checkpoint's."""
    for folder in (run_dir, _latest_checkpoint_dir(run_dir)):
        if (
            folder is not None
            and (folder / "gng.npz").is_file()
            and (folder / "gng.json").is_file()
        ):
            return folder / "gng"
    return None


def _learned_files(
    kind: str, run_dir: Path
) -> tuple[dict[int, Path], dict[tuple[int, int], Path], Path | None]:
    """Learned HC_i and TF_ij tables (base paths) and the navigation agent folder, if any.

    options runs save ``qtables/hc_f<i>``, ``qtables/tf_a<i>_f<j>`` at the end and
    ``learners/...`` in checkpoints; navigate runs save ``agent/options/hc_<i>``,
    ``agent/options/tf_<i>_<j>`` (``NavigationAgent.save``)."""
    hc: dict[int, Path] = {}
    tf: dict[tuple[int, int], Path] = {}
    agent: Path | None = None
    ck = _latest_checkpoint_dir(run_dir)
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


# -- the pieces of every answer --------------------------------------------------------------


def _r(x: float, nd: int = 4) -> float | None:
    """A finite float rounded for JSON, else None."""
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def _pose_out(p: np.ndarray) -> dict[str, float]:
    return {
        "x": round(float(p[0]), 4),
        "y": round(float(p[1]), 4),
        "theta_deg": round(math.degrees(float(p[2])), 3),
    }


def _thin(n: int) -> np.ndarray:
    """Indices 0..n-1 thinned to at most MAX_TRACE_POINTS, the last kept."""
    if n <= MAX_TRACE_POINTS:
        return np.arange(n)
    k = math.ceil(n / MAX_TRACE_POINTS)
    idx = np.arange(0, n, k)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


CAUSE_WORDS = {
    CAUSE_NO_IMPROVEMENT: "no_improvement",
    CAUSE_K_MARKOV: "k_markov",
    CAUSE_WINNER_CHANGED: "winner_changed",
    CAUSE_TIMEOUT: "timeout",
    CAUSE_STALL_LIMIT: "stall_limit",
    CAUSE_NOT_INITIATED: "not_initiated",
    CAUSE_LEFT_NEIGHBOURHOOD: "left_neighbourhood",
}


HC_STOP_WORDS = {
    CAUSE_K_MARKOV: "it levelled off",
    CAUSE_LEFT_NEIGHBOURHOOD: "it left its unit's region",
    CAUSE_NO_IMPROVEMENT: "no move helped",
    CAUSE_TIMEOUT: "safety cap",
}
"""Short words for why an HC step of an A1 action stopped (the policy table's labels)."""
TF_STOP_WORDS = {
    CAUSE_STALL_LIMIT: "stalled against a wall",
    CAUSE_TIMEOUT: "safety cap",
    CAUSE_NOT_INITIATED: "could not start",
}


def _explain(res: OptionResult, params_cap: int) -> str:
    """Why an option stopped, in words for a class."""
    c = res.cause
    u = res.feature
    if res.kind.startswith("TF"):
        a = ACTION_WORDS[res.action or 0]
        name = f"TF_{res.action},{u}"
        if c == CAUSE_WINNER_CHANGED:
            return (
                f"the winner changed from unit {u} to unit {res.final_winner}: {name} "
                f"(drive {a} inside unit {u}'s region) reached the edge of that region and "
                "ended there (eq. 3.5)."
            )
        if c == CAUSE_STALL_LIMIT:
            return (
                f"stalled against a wall: {name} pushed {a} for 10 steps in a row without "
                f"moving, still inside unit {u}'s region, so it gave up."
            )
        if c == CAUSE_NOT_INITIATED:
            return f"{name} could not start: unit {u} is not the winner here."
        return (
            f"timeout: {name} drove {a} for {res.steps} steps (the safety cap) without leaving "
            f"unit {u}'s region."
        )
    if c == CAUSE_NO_IMPROVEMENT:
        return (
            f"no improvement: every one of the 4 primitive actions (tried and undone) lowered "
            f"unit {u}'s activation, so the robot is on a local maximum of it: a distinctive "
            "state (Table 3.2)."
        )
    if c == CAUSE_K_MARKOV:
        return (
            f"the activation of unit {u} barely changed any more: over the last 10 steps it "
            "moved by less than 0.005 per step on average (the k-Markov test, eq. 3.12), so "
            "the option ended; the check below says whether this is really the top."
        )
    if c == CAUSE_NOT_INITIATED:
        return f"HC_{u} could not start: unit {u} is not the winner here."
    return f"timeout: the climb used its {params_cap} primitive steps (the safety cap) and stopped."


# -- the router ------------------------------------------------------------------------------


def build_router(store: Any, maps: Any, manager: Any) -> APIRouter:
    """The demos' routes over the lab's store, map store and run manager."""
    api = APIRouter(prefix="/api", tags=["demo"])
    runs_cache: OrderedDict[str, _RunDemo] = OrderedDict()
    fields: OrderedDict[tuple[Any, ...], ActivationField] = OrderedDict()
    sessions: OrderedDict[str, dict[str, Any]] = OrderedDict()
    lock = threading.Lock()
    field_lock = threading.Lock()  # one field cast at a time (2 cores: no point in more)

    def fail(exc: DemoError) -> Any:
        return exc.response()

    # -- loading -------------------------------------------------------------------------
    def demo_of(run_id: str) -> _RunDemo:
        row = manager.get(run_id)
        if row is None:
            raise DemoError(404, f"no run with id {run_id!r}")
        kind, status = row["kind"], row["status"]
        if kind not in DEMO_KINDS:
            raise DemoError(
                409,
                f"run {run_id} is a {kind} run: it trains no GNG. Start an Explore run on the "
                "Runs page and come back.",
            )
        run_dir = store.run_dir(run_id)
        base = _gng_base(run_dir)
        if base is None:
            raise DemoError(
                409,
                f"run {run_id} ({kind}, {status}) has no trained GNG yet (no gng.npz in its "
                "folder or checkpoints): let it run longer or pause it, then come back.",
            )
        stamp = (base.with_suffix(".npz")).stat().st_mtime
        with lock:
            hit = runs_cache.get(run_id)
            if hit is not None and hit.stamp == stamp and hit.gng_base == base:
                hit.status = status
                runs_cache.move_to_end(run_id)
                return hit
        try:
            gng = HomeostaticGNG.load(base)
            grid = maps.load(row["map"])
        except (KeyError, ValueError, OSError) as exc:
            raise DemoError(409, f"run {run_id}: its GNG or map cannot be read: {exc}") from None
        fm = FeatureMap.from_gng(gng)
        if not (math.isfinite(fm.sigma) and fm.sigma > 0):
            raise DemoError(
                409, f"run {run_id}: its GNG has no edges yet (sigma undefined, eq. 3.2)"
            )
        if fm.dim != 180:
            raise DemoError(409, f"run {run_id}: prototypes of {fm.dim} values, the laser has 180")
        hc, tf, agent = _learned_files(kind, run_dir)
        d = _RunDemo(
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
        )
        with lock:
            runs_cache[run_id] = d
            runs_cache.move_to_end(run_id)
            while len(runs_cache) > 8:
                runs_cache.popitem(last=False)
        return d

    def unit_of(d: _RunDemo, unit: Any, loc: list[Any]) -> int:
        try:
            d.percept.row(int(unit))
        except (KeyError, TypeError, ValueError):
            ids = d.features.ids.tolist()
            shown = ", ".join(map(str, ids[:30])) + (" ..." if len(ids) > 30 else "")
            raise DemoError(
                422, f"run {d.run_id}'s GNG has no unit {unit!r} (its units: {shown})", loc
            ) from None
        return int(unit)

    def pose_of(d: _RunDemo, body: PoseBody) -> np.ndarray:
        g = d.grid
        xmin, xmax, ymin, ymax = g.extent
        for name, v in (("x", body.x), ("y", body.y), ("theta_deg", body.theta_deg)):
            if not math.isfinite(v):
                raise DemoError(422, f"{name} must be a finite number, got {v}", ["body", name])
        if not (xmin <= body.x <= xmax):
            raise DemoError(
                422, f"x = {body.x} m is outside the map ({xmin:g} to {xmax:g} m)", ["body", "x"]
            )
        if not (ymin <= body.y <= ymax):
            raise DemoError(
                422, f"y = {body.y} m is outside the map ({ymin:g} to {ymax:g} m)", ["body", "y"]
            )
        w = BatchWorld(g, 1, geometry=d.geometry)
        if w.overlaps(np.array([[body.x, body.y]]))[0]:
            raise DemoError(
                422,
                f"the robot (radius {w.robot.radius} m) does not fit at ({body.x:.2f}, "
                f"{body.y:.2f}): it would overlap a wall. Click in the open floor.",
                ["body", "x"],
            )
        th = math.atan2(
            math.sin(math.radians(body.theta_deg)), math.cos(math.radians(body.theta_deg))
        )
        return np.array([body.x, body.y, th])

    def world_at(d: _RunDemo, pose: np.ndarray, noise: bool, seed: int) -> BatchWorld:
        w = BatchWorld(
            d.grid, 1, seed=seed, motor_noise=noise, laser_noise=noise, geometry=d.geometry
        )
        w.reset(pose[None, :])
        return w

    def field_for(d: _RunDemo, spacing: float, headings: tuple[float, ...]) -> ActivationField:
        key = (d.run_id, d.stamp, round(spacing, 4), headings)
        with lock:
            hit = fields.get(key)
            if hit is not None:
                fields.move_to_end(key)
                return hit
        with field_lock:
            with lock:
                hit = fields.get(key)
            if hit is not None:
                return hit
            try:
                f = activation_field(
                    d.grid, d.features, list(headings), spacing, max_scans=MAX_SCANS
                )
            except ValueError as exc:
                raise DemoError(422, str(exc), ["query", "step"]) from None
        with lock:
            fields[key] = f
            total = sum(v.nbytes for v in fields.values())
            while len(fields) > 1 and total > FIELD_CACHE_BYTES:
                _, old = fields.popitem(last=False)
                total -= old.nbytes
        return f

    def activation_at(d: _RunDemo, poses: np.ndarray, unit: int) -> np.ndarray:
        """Noise-free f_unit (eq. 3.1) at each pose (N, 3)."""
        scans = noise_free_scans(d.grid, poses, geometry=d.geometry)
        w = d.features.weights[d.percept.row(unit)]
        return np.exp(-((scans - w) ** 2).sum(axis=1) * d.percept.inv_sigma2)

    def local_max_check(d: _RunDemo, end: np.ndarray, unit: int) -> dict[str, Any]:
        """Noise-free f_unit at the end pose and after each one primitive action from it
        (a move into a wall is reverted, Sec. 4.1: the neighbour is the pose itself)."""
        w = BatchWorld(d.grid, 4, motor_noise=False, laser_noise=False, geometry=d.geometry)
        w.reset(np.repeat(end[None, :], 4, axis=0))
        w.step(w.motor.velocities(A0))
        neigh = w.poses.copy()
        f = activation_at(d, np.vstack([end[None, :], neigh]), unit)
        rows = [
            {
                "action": A0_NAMES[a],
                "f": _r(f[a + 1], 6),
                "delta": float(f[a + 1] - f[0]),
                "stalled": bool(w.stall[a]),
                "pose": _pose_out(neigh[a]),
            }
            for a in range(4)
        ]
        best = float(f[1:].max() - f[0])
        return {
            "f_end": _r(f[0], 6),
            "f_end_exact": float(f[0]),
            "neighbours": rows,
            "best_gain": best,
            "is_local_max": bool(best <= 1e-9),
            "definition": "noise-free f_i at the end pose vs after each one primitive action "
            "(forward, backward, left, right) from it: a local maximum when none is higher",
        }

    def option_out(
        d: _RunDemo, res: OptionResult, cap: int, extra: dict[str, Any]
    ) -> dict[str, Any]:
        assert res.poses is not None
        idx = _thin(len(res.trace))
        return {
            "kind": res.kind,
            "feature": res.feature,
            "action": res.action,
            "action_name": None if res.action is None else A0_NAMES[res.action],
            "steps": res.steps,
            "sampling_steps": res.sampling_steps,
            "cause": CAUSE_WORDS.get(res.cause, res.cause),
            "cause_text": _explain(res, cap),
            "start_pose": _pose_out(res.start_pose),
            "end_pose": _pose_out(res.end_pose),
            "end_pose_exact": [float(v) for v in res.end_pose],
            "start_winner": int(res.winners[0]),
            "end_winner": res.final_winner,
            "final_activation": _r(res.final_activation, 6),
            "max_activation": _r(res.max_activation, 6),
            "stalls": int(res.stalls.sum()),
            "index": idx.tolist(),
            "poses": [
                [round(float(p[0]), 4), round(float(p[1]), 4), round(float(p[2]), 4)]
                for p in res.poses[idx]
            ],
            "trace": [_r(v, 5) for v in res.trace[idx]],
            "winners": res.winners[idx].tolist(),
            **extra,
        }

    def learner_from(path: Path, what: str) -> SarsaLambda:
        try:
            return SarsaLambda.load(path)
        except ValueError as exc:
            raise DemoError(409, f"the learned {what} cannot be read: {exc}") from None

    def hc_params(d: _RunDemo) -> HCParams:
        if d.kind == "options":  # as OptionsRun built them
            c = d.config
            return HCParams(
                top_n=int(c.get("hc_top_n", 4)), max_steps=int(c.get("max_steps", 2000))
            )
        return HCParams()  # NavigationAgent's default

    def tf_params(d: _RunDemo) -> TFParams:
        if d.kind == "options":
            c = d.config
            return TFParams(
                top_n=int(c.get("tf_top_n", 3)), max_steps=int(c.get("max_steps", 2000))
            )
        return TFParams()

    # -- routes --------------------------------------------------------------------------
    @api.get("/demo/runs")
    def demo_runs() -> dict[str, Any]:
        """Runs the demo can use: a GNG in the folder (or a checkpoint) and not running."""
        out, others = [], 0
        for row in manager.list():
            ok = row["kind"] in DEMO_KINDS and row["status"] in DEMO_STATUSES
            base = _gng_base(store.run_dir(row["id"])) if ok else None
            if base is None:
                others += 1
                continue
            hc, tf, agent = _learned_files(row["kind"], store.run_dir(row["id"]))
            cfg = row.get("config") or {}
            out.append(
                {
                    "id": row["id"],
                    "kind": row["kind"],
                    "map": row["map"],
                    "status": row["status"],
                    "seed": row["seed"],
                    "created": row["created"],
                    "units": (row.get("progress") or {}).get("units"),
                    "learned_hc": len(hc),
                    "learned_tf": len(tf),
                    "policy": agent is not None and cfg.get("condition", "A1") in ("A1", "TF"),
                    "condition": cfg.get("condition") if row["kind"] == "navigate" else None,
                }
            )
        hint = (
            None
            if out
            else "No run has a trained feature map (GNG) yet: start an Explore run on the Runs "
            "page and come back when it has finished (a few tens of thousands of steps will do)."
        )
        return {"runs": out, "other_runs": others, "hint": hint}

    @api.get("/runs/{run_id}/demo")
    def demo_info(run_id: str) -> Any:
        """What this run's demo can show."""
        try:
            d = demo_of(run_id)
        except DemoError as exc:
            return fail(exc)
        g = d.grid
        w = BatchWorld(g, 1, geometry=d.geometry)
        lp = w.laser
        free_area = float((g.cells == 0).sum()) * g.resolution**2
        # About 4,000 lattice points at most: 0.1 m on a T-Maze, coarser on big maps.
        step = max(0.1, round(math.sqrt(free_area / 4000.0) / 0.05) * 0.05)
        policy: dict[str, Any] = {
            "available": False,
            "why": "only a navigate run has a learned policy",
        }
        if d.kind == "navigate":
            cond = d.config.get("condition", "A1")
            if cond == "A0":
                policy = {
                    "available": False,
                    "why": "this navigate run learned over primitive actions (A0): it has no high-level actions to step",
                }
            elif d.agent_dir is None:
                policy = {
                    "available": False,
                    "why": "this navigate run has not saved its agent yet (it saves at the end and at checkpoints after the first episode)",
                }
            else:
                try:
                    task = _task_of(d)
                    policy = {
                        "available": True,
                        "condition": cond,
                        "start": _pose_out(np.array(task.start)),
                        "goal": [task.goal[0], task.goal[1]],
                        "goal_radius": task.goal_radius,
                        "max_steps": task.max_steps,
                    }
                except ValueError as exc:
                    policy = {"available": False, "why": str(exc)}
        hc_why = (
            None
            if d.hc_files
            else (
                f"this {d.kind} run has no learned hill-climbing options: they come from an Options "
                "run (option 'hc' or 'a1') or a Navigate run with A1"
            )
        )
        tf_why = (
            None
            if d.tf_files
            else (
                f"this {d.kind} run has no learned trajectory-following options (Options or "
                "Navigate runs learn them): the open-loop macro is used"
            )
        )
        return {
            "run_id": d.run_id,
            "kind": d.kind,
            "status": d.status,
            "map": {
                "name": g.name,
                "extent": list(g.extent),
                "resolution": g.resolution,
                "starts": g.meta.get("starts") or {},
                "targets": g.meta.get("targets") or {},
            },
            "robot": {
                "radius": w.robot.radius,
                "dt": w.robot.dt,
                "drive_mps": w.motor.drive_mps,
                "turn_dps": w.motor.turn_dps,
            },
            "laser": {
                "n_beams": lp.n_beams,
                "fov_deg": math.degrees(lp.fov),
                "max_range": lp.max_range,
                "beam_angles_deg": [round(math.degrees(a), 4) for a in lp.beam_angles()],
            },
            "units": d.features.n_units,
            "sigma": d.features.sigma,
            "learned_hc": sorted(d.hc_files),
            "learned_tf": sorted([list(k) for k in d.tf_files]),
            "hc_learned_why_not": hc_why,
            "tf_learned_why_not": tf_why,
            "policy": policy,
            "default_step": step,
            "headings": DEFAULT_HEADINGS,
        }

    @api.get("/runs/{run_id}/demo/units")
    def demo_units(run_id: str) -> Any:
        """Prototypes (metres, beam 0 = the robot's right), edges, neighbours, sigma."""
        try:
            d = demo_of(run_id)
        except DemoError as exc:
            return fail(exc)
        ids = d.features.ids.tolist()
        nb: dict[str, list[int]] = {str(i): [] for i in ids}
        for a, b in d.gng_edges.tolist():
            nb[str(a)].append(int(b))
            nb[str(b)].append(int(a))
        return {
            "run_id": run_id,
            "ids": ids,
            "prototypes": np.round(d.features.weights, 3).tolist(),
            "edges": d.gng_edges.tolist(),
            "neighbours": {k: sorted(v) for k, v in nb.items()},
            "sigma": d.features.sigma,
            "definition": "prototype w_i: unit i's typical scan (metres per beam, beam 0 on the "
            "robot's right, 179 on its left); f_i(y) = exp(-||w_i - y||^2 / sigma^2) (eq. 3.1), "
            "sigma = mean GNG edge length (eq. 3.2)",
        }

    @api.get("/runs/{run_id}/demo/activation")
    def demo_activation(
        run_id: str,
        unit: Annotated[int, Query(description="GNG unit id.")],
        heading: Annotated[
            str, Query(description="Degrees, or 'max' for the maximum over headings.")
        ] = "max",
        step: Annotated[float, Query(description="Lattice spacing, metres (0.05 to 2).")] = 0.1,
        headings: Annotated[
            int, Query(ge=1, le=72, description="Headings of 'max'.")
        ] = DEFAULT_HEADINGS,
    ) -> Any:
        """Unit's activation A_u and the winner map W_u over the floor
        (``soda.learn.activation_map``): flat row-major arrays from the bottom row, null /
        -1 where the robot does not fit."""
        t0 = time.monotonic()
        try:
            d = demo_of(run_id)
            u = unit_of(d, unit, ["query", "unit"])
            if not (math.isfinite(step) and 0.05 <= step <= 2.0):
                raise DemoError(
                    422, f"step must be between 0.05 and 2 metres, got {step}", ["query", "step"]
                )
            if heading == "max":
                th = tuple(float(v) for v in 2 * np.pi * np.arange(headings) / headings)
            else:
                try:
                    deg = float(heading)
                except ValueError:
                    deg = math.nan
                if not math.isfinite(deg):
                    raise DemoError(
                        422,
                        f"heading must be a number of degrees or 'max', got {heading!r}",
                        ["query", "heading"],
                    )
                th = (round(math.radians(deg % 360.0), 4),)  # ~0.006 degrees: a cache key
            f = field_for(d, step, th)
        except DemoError as exc:
            return fail(exc)
        m = f.for_unit(u)
        la = m.lattice
        act = m.activation.ravel()
        px, py, pth, pf = m.peak
        wins = m.winners.ravel()
        present = sorted(set(wins[wins >= 0].tolist()))
        return {
            "run_id": run_id,
            "unit": u,
            "heading": "max" if heading == "max" else round(math.degrees(th[0]), 3),
            "headings": len(th),
            "step": la.spacing,
            "x0": la.x0,
            "y0": la.y0,
            "nx": la.shape[1],
            "ny": la.shape[0],
            "free": la.n_free,
            "activation": [None if not math.isfinite(v) else round(float(v), 5) for v in act],
            "winners": wins.tolist(),
            "best_heading_deg": [
                None if not math.isfinite(v) else round(math.degrees(v), 1)
                for v in m.best_heading.ravel()
            ],
            "peak": {
                "x": px,
                "y": py,
                "theta_deg": round(math.degrees(pth), 2),
                "activation": round(pf, 6),
            },
            "max": round(float(np.nanmax(m.activation)), 6),
            "min": round(float(np.nanmin(m.activation)), 6),
            "win_fraction": round(float((wins == u).sum()) / max(1, la.n_free), 4),
            "units_present": present,
            "elapsed_s": round(time.monotonic() - t0, 3),
            "definition": "A_u(x, y) = max over the headings of f_u(scan at (x, y, heading)), "
            "eq. 3.1 on noise-free scans; winners: argmax_k f_k at the best heading for u",
        }

    @api.post("/runs/{run_id}/demo/scan")
    def demo_scan(run_id: str, body: PoseBody) -> Any:
        """The noise-free scan at a pose and what the GNG makes of it."""
        try:
            d = demo_of(run_id)
            pose = pose_of(d, body)
        except DemoError as exc:
            return fail(exc)
        y = noise_free_scans(d.grid, pose[None, :], geometry=d.geometry)[0]
        f = d.features.activations(y)
        top = d.features.top_n(y, TOP_N)
        return {
            "pose": _pose_out(pose),
            "ranges": np.round(y, 4).tolist(),
            "winner": top[0],
            "top_n": list(top),
            "ids": d.features.ids.tolist(),
            "activations": [float(v) for v in f],
            "top_activations": [float(f[d.percept.row(i)]) for i in top],
        }

    @api.post("/runs/{run_id}/demo/hill-climb")
    def demo_hill_climb(run_id: str, body: HillClimbBody) -> Any:
        """One climb of f_i from the pose (Sec. 3.4): learned HC_i, sampling or the model."""
        try:
            d = demo_of(run_id)
            pose = pose_of(d, body)
            world = world_at(d, pose, body.noise, body.seed)
            start_winner = d.percept.winner(world.ranges[0])
            u = start_winner if body.unit == "winner" else unit_of(d, body.unit, ["body", "unit"])
            p = hc_params(d)
            note = None
            if body.method == "learned":
                if not d.hc_files:
                    raise DemoError(
                        422,
                        f"run {run_id} is an {d.kind} run: it has no learned hill-climbing options (an Options run with option 'hc' or 'a1', or an A1 Navigate run, learns them); use method 'sampling' or 'model'",
                        ["body", "method"],
                    )
                if u not in d.hc_files:
                    have = ", ".join(map(str, sorted(d.hc_files)))
                    raise DemoError(
                        422,
                        f"run {run_id} has no learned HC option for unit {u} (it learned HC for units {have}); pick one of those or use 'sampling'",
                        ["body", "unit"],
                    )
                opt = HillClimbing(u, d.percept, p)
                opt.learner = learner_from(d.hc_files[u], f"HC_{u}")
                if start_winner != u:
                    note = f"unit {u} is not the winner here (unit {start_winner} is): HC_{u} learned inside unit {u}'s own region, so here it acts on states it may never have seen."
                res = opt.run(world, learn=False, record_poses=True, require_initiation=False)
                cap = p.max_steps
            elif body.method == "model":
                res = model_hc(world, d.percept, u, p, record_poses=True)
                cap = p.max_steps
            else:
                res = sampling_hc(world, d.percept, u, p, record_poses=True)
                cap = p.max_steps_sampling
        except DemoError as exc:
            return fail(exc)
        check = local_max_check(d, res.end_pose, u)
        if body.method == "sampling" and res.stalls.any() and not check["is_local_max"]:
            note = (
                "A try was blocked by a wall during the climb, and undoing it moved the robot "
                "back anyway: the try-and-undo climber can then stop one step away from the top "
                "(its weakness next to walls)."
            )
        return option_out(
            d,
            res,
            cap,
            {"method": body.method, "noise": body.noise, "note": note, "local_max": check},
        )

    @api.post("/runs/{run_id}/demo/tf")
    def demo_tf(run_id: str, body: TFBody) -> Any:
        """One run of TF_ij from the pose, j = the winner there (Sec. 3.3)."""
        try:
            d = demo_of(run_id)
            pose = pose_of(d, body)
            world = world_at(d, pose, body.noise, body.seed)
            j = d.percept.winner(world.ranges[0])
            i = body.action
            p = tf_params(d)
            if body.method == "learned":
                if (i, j) not in d.tf_files:
                    have = ", ".join(f"TF_{a},{b}" for a, b in sorted(d.tf_files)) or "none"
                    raise DemoError(
                        422,
                        f"run {run_id} has no learned TF_{i},{j} ({ACTION_WORDS[i]} in unit {j}'s region; it learned: {have}); use method 'open_loop'",
                        ["body", "method"],
                    )
                opt = TrajectoryFollowing(i, j, d.percept, p)
                opt.learner = learner_from(d.tf_files[(i, j)], f"TF_{i},{j}")
                res = opt.run(world, learn=False, record_poses=True)
            else:
                res = open_loop_tf(
                    world,
                    d.percept,
                    i,
                    max_steps=p.max_steps,
                    stall_limit=p.stall_limit,
                    record_poses=True,
                )
        except DemoError as exc:
            return fail(exc)
        return option_out(d, res, p.max_steps, {"method": body.method, "noise": body.noise})

    # -- A1 policy stepping --------------------------------------------------------------
    @api.post("/runs/{run_id}/demo/policy/reset")
    def policy_reset(run_id: str, body: PolicyResetBody | None = None) -> Any:
        """A new demo session: the navigate run's saved agent at its task's start."""
        try:
            d = demo_of(run_id)
            sess = _new_session(d)
        except DemoError as exc:
            return fail(exc)
        sid = secrets.token_hex(8)
        with lock:
            sessions[sid] = sess
            while len(sessions) > MAX_SESSIONS:
                sessions.popitem(last=False)
        agent = sess["agent"]
        return {
            "session": sid,
            "run_id": run_id,
            "condition": agent.condition,
            "pose": _pose_out(agent.world.poses[0]),
            "state": list(agent.state()),
            "winner": int(agent.state()[-1]),
            "goal": list(sess["task"].goal),
            "goal_radius": sess["task"].goal_radius,
            "max_steps": sess["task"].max_steps,
            "episodes_learned": agent.episodes,
        }

    @api.post("/runs/{run_id}/demo/policy/step")
    def policy_step(run_id: str, body: PolicyStepBody) -> Any:
        """ONE greedy high-level action of the saved agent (no learning), labelled."""
        with lock:
            sess = sessions.get(body.session)
        try:
            if sess is None or sess["run_id"] != run_id:
                raise DemoError(
                    422,
                    f"no demo session {body.session!r} for run {run_id} (sessions end when the server restarts; press Reset)",
                    ["body", "session"],
                )
            with sess["lock"]:
                if sess["done"]:
                    raise DemoError(
                        409,
                        "this episode is over (goal reached or time-out): press Reset to start again",
                    )
                return _a1_step(sess)
        except DemoError as exc:
            return fail(exc)

    def _new_session(d: _RunDemo) -> dict[str, Any]:
        from soda.learn.navigation import NavigationAgent

        if d.kind != "navigate":
            raise DemoError(
                409,
                f"run {d.run_id} is an {d.kind} run: only a Navigate run has a learned policy to step",
            )
        cond = d.config.get("condition", "A1")
        if cond == "A0":
            raise DemoError(
                409,
                f"run {d.run_id} learned over primitive actions (A0): there are no high-level actions to step",
            )
        if d.agent_dir is None:
            raise DemoError(
                409,
                f"run {d.run_id} has not saved its agent yet (at the end, or at a checkpoint after an episode)",
            )
        try:
            task = _task_of(d)
            agent = NavigationAgent(d.grid, task, d.percept, cond, d.seed)
            agent.restore(d.agent_dir)
        except (ValueError, OSError, KeyError) as exc:
            raise DemoError(
                409, f"run {d.run_id}: its saved agent cannot be loaded: {exc}"
            ) from None
        agent.world.reset(np.array([task.start]))
        return {
            "run_id": d.run_id,
            "agent": agent,
            "task": task,
            "steps": 0,
            "reward": 0.0,
            "decisions": 0,
            "done": False,
            "lock": threading.Lock(),
            "learned_tf": set(agent.tf) if agent.tf is not None else set(),
            "learned_hc": set(agent.hc) if agent.hc is not None else set(),
        }

    return api


def _task_of(d: _RunDemo) -> Any:
    """The navigate run's task, as the run built it (``soda_lab.runs.navigate``)."""
    from soda_lab.models import NavigateParams
    from soda_lab.runs.navigate import navigation_task

    return navigation_task(d.grid, NavigateParams(**d.config))


def _steps(n: int) -> str:
    return f"{n} step" if n == 1 else f"{n} steps"


def _a1_step(sess: dict[str, Any]) -> dict[str, Any]:
    """One greedy decision of the navigation learner (``NavigationAgent.decide`` / ``act``:
    TF_ij, then, for A1, HC on the new winner), no learning, labelled."""
    agent = sess["agent"]
    task = sess["task"]
    s = agent.state()
    j = int(s[-1])
    q = agent.learner.q(s)
    a = agent.decide(s, greedy=True)
    d, watch = agent.act(a, budget=task.max_steps - sess["steps"], record=True)
    prog = d.progress
    tf_res = prog.tf if prog is not None else None
    hc_res = d.outcome.hc if d.outcome is not None else None
    tf_learned = (a, j) in sess["learned_tf"]
    hc_unit: int | None = None
    hc_learned = False
    tf_steps = d.steps if tf_res is None else tf_res.steps
    if agent.hc is not None and prog is not None and prog.hc_start >= 0:
        hc_unit = int(prog.option[1])
        hc_learned = hc_unit in sess["learned_hc"]
    steps = d.steps
    reward = float(sum(d.rewards))
    sess["steps"] += steps
    sess["reward"] += reward
    sess["decisions"] += 1
    timeout = sess["steps"] >= task.max_steps
    sess["done"] = watch.reached or timeout
    end_winner = int(agent.percept.winner(agent.world.ranges[0]))
    label = f"TF_{a},{j} ({ACTION_WORDS[a]} in unit {j}'s region{'' if tf_learned else ', never trained'})"
    if tf_res is not None:
        label += f": {_steps(tf_steps)}, " + (
            f"winner changed to {tf_res.final_winner}"
            if tf_res.cause == CAUSE_WINNER_CHANGED
            else TF_STOP_WORDS.get(tf_res.cause, tf_res.cause)
        )
    else:
        label += (
            f": cut after {_steps(tf_steps)} ({'goal reached' if watch.reached else 'time-out'})"
        )
    if hc_unit is not None:
        label += f"; then HC_{hc_unit}{'' if hc_learned else ' (never trained)'}: {_steps(steps - tf_steps)}"
        if hc_res is not None:
            label += f" ({HC_STOP_WORDS.get(hc_res.cause, hc_res.cause)})"
        if hc_res is None:
            label += " (cut: " + ("goal reached)" if watch.reached else "time-out)")
    poses = np.array(watch.trail)
    idx = _thin(len(poses))
    return {
        "decision": sess["decisions"],
        "state": list(s),
        "q": [_r(v, 3) for v in q],
        "action": a,
        "action_name": A0_NAMES[a],
        "tf": {
            "i": a,
            "j": j,
            "learned": tf_learned,
            "steps": tf_steps,
            "cause": None if tf_res is None else CAUSE_WORDS.get(tf_res.cause, tf_res.cause),
        },
        "hc": None
        if hc_unit is None
        else {
            "unit": hc_unit,
            "learned": hc_learned,
            "steps": steps - tf_steps,
            "cause": None if hc_res is None else CAUSE_WORDS.get(hc_res.cause, hc_res.cause),
        },
        "steps": steps,
        "stalls": watch.n_stalls,
        "reward": reward,
        "end_winner": end_winner,
        "end_pose": _pose_out(agent.world.poses[0]),
        "label": label,
        "poses": [
            [round(float(p[0]), 4), round(float(p[1]), 4), round(float(p[2]), 4)]
            for p in poses[idx]
        ],
        "hc_from": None if hc_unit is None else int(np.searchsorted(idx, tf_steps)),
        "reached": watch.reached,
        "timeout": timeout and not watch.reached,
        "done": sess["done"],
        "total_steps": sess["steps"],
        "total_reward": sess["reward"],
        "decisions": sess["decisions"],
    }
