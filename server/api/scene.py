"""``/api/scene``: which run the live scene shows, and showing another."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter
from soda_lab import models as m
from soda_lab.api.deps import FeederDep, ManagerDep, SceneDep
from soda_lab.api.runs import run_or_404
from soda_lab.errors import error_response

WATCH_WAIT_S = 2.0
"""How long ``POST /api/scene/watch`` waits for the scene to show the run it was told to."""

router = APIRouter(prefix="/api", tags=["scene"])


def scene_answer(feeder: Any, scene: Any) -> dict[str, Any]:
    """What the scene shows: what its writer applied last (``LabScene.shown``); a scene
    without that (a test's) shows what the feeder handed it."""
    shown = getattr(scene, "shown", None) if feeder else None
    if feeder is not None and shown is None:
        shown = feeder.fed
    return {
        "run_id": shown[0] if shown else None,
        "snapshot_step": shown[1] if shown else None,
        "watched": feeder.watched if feeder else None,
        "scene": scene is not None,
        "snapshots_fed": feeder.snapshots_fed if feeder else 0,
    }


@router.get("/scene", response_model=m.SceneWatch)
def scene_state(feeder: FeederDep, scene: SceneDep) -> dict[str, Any]:
    return scene_answer(feeder, scene)


@router.post("/scene/watch", response_model=m.SceneWatch, responses={404: {}, 409: {}})
def scene_watch(
    body: m.WatchRequest, feeder: FeederDep, scene: SceneDep, manager: ManagerDep
) -> Any:
    """Show this run in the scene (until another run starts or is watched)."""
    run_or_404(manager, body.run_id)
    if feeder is None:
        return error_response(409, "this server has no live scene")
    feeder.watch(body.run_id)
    # Answer once the scene shows it (a moment: the feeder polls at 60 Hz, the scene draws
    # at 30), or say truthfully what it still shows (a queued run has nothing yet).
    deadline = time.monotonic() + WATCH_WAIT_S
    answer = scene_answer(feeder, scene)
    while answer["run_id"] != body.run_id and time.monotonic() < deadline:
        time.sleep(0.02)
        answer = scene_answer(feeder, scene)
    return answer


@router.post("/scene/view", response_model=m.SceneView, responses={409: {}})
def scene_view(body: m.SceneView, scene: SceneDep) -> Any:
    """Lock every viewer's camera in the top-down 2-D view, fitted to the map (the lab's
    presentation mode asks for it); ``top_down: false`` is refused: untick the scene's
    "Top-down 2-D view" box for a free orbit."""
    lock = getattr(scene, "lock_top_down", None)
    if lock is None:
        return error_response(409, "this server has no live scene")
    if not body.top_down:
        return error_response(
            422,
            "top_down must be true: a free orbit is the scene's own 'Top-down 2-D view' box",
            ["body", "top_down"],
        )
    lock()
    return {"top_down": True}
