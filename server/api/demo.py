"""The teaching demos' endpoints (issue 7): units, activation maps, options from a click.

``router`` (prefix ``/api``) is included by ``soda_lab.app.create_app``; its routes ask for
the app's ``DemoLab`` (``soda_lab.demo.runs``, ``app.state.demo``). The page is
``web_assets/demo.html``.

Endpoints (poses are ``soda_lab.models.Pose``: ``x`` m, ``y`` m, ``theta_deg`` degrees
counter-clockwise from +x; lists of poses are rows ``[x, y, theta_deg]``)::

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
    GET  /api/runs/{id}/demo/places         A1 navigate runs: A2 places, path segments and
                                            gateways (Sec. 7.2.2) of the learned policy
    POST /api/runs/{id}/demo/policy/reset   navigate runs (A1 or TF agents): a demo session at
                                            the task's start -> {"session", ...}
    POST /api/runs/{id}/demo/policy/step    {session}: ONE greedy high-level action, labelled

Errors (a ``DemoError`` raised anywhere below, answered by the app's ``ApiError`` handler):
unknown run 404; a run without a GNG (or one the demo cannot use) 409; bad fields
422 shaped like the app's validation errors (``detail[].loc`` names the field, ``message``
says the problem): an unknown unit, a pose off the map or in a wall, a method the run
cannot do (learned options only exist in options and navigate runs), an unknown session.

The workings are in ``soda_lab.demo`` (loading, probes, policy stepping, words) and the
maths in the library: ``soda.learn.activation_map`` (activation and winner maps),
``soda.learn.hill_climbing``, ``soda.learn.trajectory_following``, ``soda.learn.navigation``.
Everything numeric runs in ``def`` endpoints (FastAPI's threadpool), so the event loop never
waits on it.
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, Field
from soda_lab.api.deps import DemoDep
from soda_lab.demo import places, policy, probes
from soda_lab.demo.runs import DEMO_KINDS, DEMO_STATUSES, DemoError, gng_base, learned_files
from soda_lab.models import Pose

from soda.learn.activation_map import DEFAULT_HEADINGS
from soda.sim.world import BatchWorld

router = APIRouter(prefix="/api", tags=["demo"])

# -- request bodies ----------------------------------------------------------------------------


class HillClimbBody(Pose):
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


class TFBody(Pose):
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


# -- routes ------------------------------------------------------------------------------------


@router.get("/demo/runs")
def demo_runs(demo: DemoDep) -> dict[str, Any]:
    """Runs the demo can use: a GNG in the folder (or a checkpoint) and not running."""
    out, others = [], 0
    for row in demo.manager.list():
        ok = row["kind"] in DEMO_KINDS and row["status"] in DEMO_STATUSES
        base = gng_base(demo.store.run_dir(row["id"])) if ok else None
        if base is None:
            others += 1
            continue
        hc, tf, agent = learned_files(row["kind"], demo.store.run_dir(row["id"]))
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
                "condition": "A2"
                if row["kind"] == "a2"
                else cfg.get("condition")
                if row["kind"] == "navigate"
                else None,
            }
        )
    hint = (
        None
        if out
        else "No run has a trained feature map (GNG) yet: start an Explore run on the Runs "
        "page and come back when it has finished (a few tens of thousands of steps will do)."
    )
    return {"runs": out, "other_runs": others, "hint": hint}


@router.get("/runs/{run_id}/demo")
def demo_info(run_id: str, demo: DemoDep) -> Any:
    """What this run's demo can show."""
    d = demo.run(run_id)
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
    if d.kind in ("navigate", "a2"):
        cond = d.config.get("condition", "A1") if d.kind == "navigate" else "A2"
        if cond == "A0":
            policy = {
                "available": False,
                "why": "this navigate run learned over primitive actions (A0): it has no high-level actions to step",
            }
        elif d.agent_dir is None:
            policy = {
                "available": False,
                "why": f"this {d.kind} run has not saved its agent yet (it saves at the end)",
            }
        else:
            try:
                task = d.task()
                policy = {
                    "available": True,
                    "condition": cond,
                    "start": Pose.of(task.start),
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


@router.get("/runs/{run_id}/demo/units")
def demo_units(run_id: str, demo: DemoDep) -> Any:
    """Prototypes (metres, beam 0 = the robot's right), edges, neighbours, sigma."""
    d = demo.run(run_id)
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


@router.get("/runs/{run_id}/demo/activation")
def demo_activation(
    run_id: str,
    demo: DemoDep,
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
    d = demo.run(run_id)
    u = probes.unit_of(d, unit, ["query", "unit"])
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
    f = demo.field(d, step, th)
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


@router.post("/runs/{run_id}/demo/scan")
def demo_scan(run_id: str, body: Pose, demo: DemoDep) -> Any:
    """The noise-free scan at a pose and what the GNG makes of it."""
    return probes.scan(demo.run(run_id), body)


@router.post("/runs/{run_id}/demo/hill-climb")
def demo_hill_climb(run_id: str, body: HillClimbBody, demo: DemoDep) -> Any:
    """One climb of f_i from the pose (Sec. 3.4): learned HC_i, sampling or the model."""
    d = demo.run(run_id)
    return probes.hill_climb(d, body, body.unit, body.method, body.noise, body.seed)


@router.post("/runs/{run_id}/demo/tf")
def demo_tf(run_id: str, body: TFBody, demo: DemoDep) -> Any:
    """One run of TF_ij from the pose, j = the winner there (Sec. 3.3)."""
    d = demo.run(run_id)
    return probes.trajectory(d, body, body.action, body.method, body.noise, body.seed)


@router.get("/runs/{run_id}/demo/places")
def demo_places(run_id: str, demo: DemoDep) -> Any:
    """A2 places, path segments and gateways (Sec. 7.2.2) of an A1 navigate run's learned
    policy, for the map (``soda_lab.demo.places``)."""
    return places.cached(demo, run_id)


# -- A1 policy stepping --------------------------------------------------------------------


@router.post("/runs/{run_id}/demo/policy/reset")
def policy_reset(run_id: str, demo: DemoDep, body: PolicyResetBody | None = None) -> Any:
    """A new demo session: the navigate run's saved agent at its task's start."""
    sess = policy.new_session(demo.run(run_id))
    return policy.session_start(demo.keep_session(sess), sess)


@router.post("/runs/{run_id}/demo/policy/step")
def policy_step(run_id: str, body: PolicyStepBody, demo: DemoDep) -> Any:
    """ONE greedy high-level action of the saved agent (no learning), labelled."""
    return policy.step(demo.session(body.session, run_id))
