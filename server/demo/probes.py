"""One probe of a run's features from a pose a user clicked: the scan there, one climb of
f_i (Sec. 3.4), one trajectory-following run (Sec. 3.3), and the noise-free check of
whether a climb ended on a local maximum.

Every function takes a loaded ``RunDemo`` and answers the API's JSON, or raises
``DemoError`` naming the field at fault (a unit the GNG lacks, a pose off the map or in a
wall, a learned option the run does not have).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from soda_lab.demo.runs import DemoError, RunDemo, learner_from
from soda_lab.demo.words import ACTION_WORDS, option_out, rounded
from soda_lab.models import Pose

from soda.learn.activation_map import noise_free_scans
from soda.learn.hill_climbing import HillClimbing, model_hc, sampling_hc
from soda.learn.trajectory_following import TrajectoryFollowing, open_loop_tf
from soda.sim.motor import A0, A0_NAMES
from soda.sim.world import BatchWorld

TOP_N = 5
"""The Top-n of a scan the demo shows."""


def unit_of(d: RunDemo, unit: Any, loc: list[Any]) -> int:
    """``unit`` as a unit id of the run's GNG; a 422 at ``loc`` listing its units if not."""
    try:
        d.percept.row(int(unit))
    except (KeyError, TypeError, ValueError):
        ids = d.features.ids.tolist()
        shown = ", ".join(map(str, ids[:30])) + (" ..." if len(ids) > 30 else "")
        raise DemoError(
            422, f"run {d.run_id}'s GNG has no unit {unit!r} (its units: {shown})", loc
        ) from None
    return int(unit)


def pose_of(d: RunDemo, pose: Pose) -> np.ndarray:
    """The library's ``(x, y, theta rad)`` of a pose on the run's map where the robot fits."""
    xmin, xmax, ymin, ymax = d.grid.extent
    for name, v in (("x", pose.x), ("y", pose.y), ("theta_deg", pose.theta_deg)):
        if not math.isfinite(v):
            raise DemoError(422, f"{name} must be a finite number, got {v}", ["body", name])
    if not (xmin <= pose.x <= xmax):
        raise DemoError(
            422, f"x = {pose.x} m is outside the map ({xmin:g} to {xmax:g} m)", ["body", "x"]
        )
    if not (ymin <= pose.y <= ymax):
        raise DemoError(
            422, f"y = {pose.y} m is outside the map ({ymin:g} to {ymax:g} m)", ["body", "y"]
        )
    w = BatchWorld(d.grid, 1, geometry=d.geometry)
    if w.overlaps(np.array([[pose.x, pose.y]]))[0]:
        raise DemoError(
            422,
            f"the robot (radius {w.robot.radius} m) does not fit at ({pose.x:.2f}, "
            f"{pose.y:.2f}): it would overlap a wall. Click in the open floor.",
            ["body", "x"],
        )
    return np.array(pose.radians())


def world_at(d: RunDemo, pose: np.ndarray, noise: bool, seed: int) -> BatchWorld:
    """One robot at ``pose``, with the thesis's noise or none."""
    w = BatchWorld(d.grid, 1, seed=seed, motor_noise=noise, laser_noise=noise, geometry=d.geometry)
    w.reset(pose[None, :])
    return w


def activation_at(d: RunDemo, poses: np.ndarray, unit: int) -> np.ndarray:
    """Noise-free f_unit (eq. 3.1) at each pose (N, 3)."""
    scans = noise_free_scans(d.grid, poses, geometry=d.geometry)
    w = d.features.weights[d.percept.row(unit)]
    return np.exp(-((scans - w) ** 2).sum(axis=1) * d.percept.inv_sigma2)


def local_max_check(d: RunDemo, end: np.ndarray, unit: int) -> dict[str, Any]:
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
            "f": rounded(f[a + 1], 6),
            "delta": float(f[a + 1] - f[0]),
            "stalled": bool(w.stall[a]),
            "pose": Pose.of(neigh[a]),
        }
        for a in range(4)
    ]
    best = float(f[1:].max() - f[0])
    return {
        "f_end": rounded(f[0], 6),
        "f_end_exact": float(f[0]),
        "neighbours": rows,
        "best_gain": best,
        "is_local_max": bool(best <= 1e-9),
        "definition": "noise-free f_i at the end pose vs after each one primitive action "
        "(forward, backward, left, right) from it: a local maximum when none is higher",
    }


def scan(d: RunDemo, pose: Pose) -> dict[str, Any]:
    """The noise-free scan at a pose and what the GNG makes of it."""
    p = pose_of(d, pose)
    y = noise_free_scans(d.grid, p[None, :], geometry=d.geometry)[0]
    f = d.features.activations(y)
    top = d.features.top_n(y, TOP_N)
    return {
        "pose": Pose.of(p),
        "ranges": np.round(y, 4).tolist(),
        "winner": top[0],
        "top_n": list(top),
        "ids": d.features.ids.tolist(),
        "activations": [float(v) for v in f],
        "top_activations": [float(f[d.percept.row(i)]) for i in top],
    }


def hill_climb(
    d: RunDemo, pose: Pose, unit: int | str, method: str, noise: bool, seed: int
) -> dict[str, Any]:
    """One climb of f_i from the pose (Sec. 3.4): ``learned`` HC_i, ``sampling`` (Table
    3.2) or ``model`` (Sec. 5.2.1); ``unit`` 'winner' climbs the winner there."""
    world = world_at(d, pose_of(d, pose), noise, seed)
    start_winner = d.percept.winner(world.ranges[0])
    u = start_winner if unit == "winner" else unit_of(d, unit, ["body", "unit"])
    p = d.hc_params()
    note = None
    if method == "learned":
        if not d.hc_files:
            raise DemoError(
                422,
                f"run {d.run_id} is an {d.kind} run: it has no learned hill-climbing options (an Options run with option 'hc' or 'a1', or an A1 Navigate run, learns them); use method 'sampling' or 'model'",
                ["body", "method"],
            )
        if u not in d.hc_files:
            have = ", ".join(map(str, sorted(d.hc_files)))
            raise DemoError(
                422,
                f"run {d.run_id} has no learned HC option for unit {u} (it learned HC for units {have}); pick one of those or use 'sampling'",
                ["body", "unit"],
            )
        opt = HillClimbing(u, d.percept, p)
        opt.learner = learner_from(d.hc_files[u], f"HC_{u}")
        if start_winner != u:
            note = f"unit {u} is not the winner here (unit {start_winner} is): HC_{u} learned inside unit {u}'s own region, so here it acts on states it may never have seen."
        res = opt.run(world, learn=False, record_poses=True, require_initiation=False)
        cap = p.max_steps
    elif method == "model":
        res = model_hc(world, d.percept, u, p, record_poses=True)
        cap = p.max_steps
    else:
        res = sampling_hc(world, d.percept, u, p, record_poses=True)
        cap = p.max_steps_sampling
    check = local_max_check(d, res.end_pose, u)
    if method == "sampling" and res.stalls.any() and not check["is_local_max"]:
        note = (
            "A try was blocked by a wall during the climb, and undoing it moved the robot "
            "back anyway: the try-and-undo climber can then stop one step away from the top "
            "(its weakness next to walls)."
        )
    return option_out(
        res, cap, {"method": method, "noise": noise, "note": note, "local_max": check}
    )


def trajectory(
    d: RunDemo, pose: Pose, action: int, method: str, noise: bool, seed: int
) -> dict[str, Any]:
    """One run of TF_ij from the pose, j = the winner there (Sec. 3.3): ``learned`` or the
    ``open_loop`` macro (Table 3.1)."""
    world = world_at(d, pose_of(d, pose), noise, seed)
    j = d.percept.winner(world.ranges[0])
    i = action
    p = d.tf_params()
    if method == "learned":
        if (i, j) not in d.tf_files:
            have = ", ".join(f"TF_{a},{b}" for a, b in sorted(d.tf_files)) or "none"
            raise DemoError(
                422,
                f"run {d.run_id} has no learned TF_{i},{j} ({ACTION_WORDS[i]} in unit {j}'s region; it learned: {have}); use method 'open_loop'",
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
    return option_out(res, p.max_steps, {"method": method, "noise": noise})
