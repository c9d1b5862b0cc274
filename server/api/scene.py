"""``/api/scene``: which run the live scene shows, showing another, its camera, and the A2
places overlay (Sec. 7.2.2)."""

from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter
from soda_lab import models as m
from soda_lab.api.deps import DemoDep, FeederDep, ManagerDep, SceneDep
from soda_lab.api.runs import run_or_404
from soda_lab.demo import places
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
        "places_run": getattr(scene, "places_run", None),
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
    return watch(feeder, scene, body.run_id)


def watch(feeder: Any, scene: Any, run_id: str) -> dict[str, Any]:
    """Tell the feeder to show ``run_id``; answer once the scene shows it (a moment: the
    feeder polls at 60 Hz, the scene draws at 30), or say truthfully what it still shows
    (a queued run has nothing yet)."""
    feeder.watch(run_id)
    deadline = time.monotonic() + WATCH_WAIT_S
    answer = scene_answer(feeder, scene)
    while answer["run_id"] != run_id and time.monotonic() < deadline:
        time.sleep(0.02)
        answer = scene_answer(feeder, scene)
    return answer


def _until(done: Any) -> None:
    """Wait (at most ``WATCH_WAIT_S``) for the scene's writer to have applied a change."""
    deadline = time.monotonic() + WATCH_WAIT_S
    while not done() and time.monotonic() < deadline:
        time.sleep(0.02)


@router.post("/scene/places", response_model=m.ScenePlaces, responses={404: {}, 409: {}})
def scene_places(
    body: m.ScenePlacesRequest,
    feeder: FeederDep,
    scene: SceneDep,
    manager: ManagerDep,
    demo: DemoDep,
) -> Any:
    """Overlay a run's A2 places, path segments and gateways on the live scene (the same
    abstraction as the teaching demo's ``GET /api/runs/{id}/demo/places``: an A1 navigate
    run's policy, or an a2 run's own) and show that run; ``show: false`` removes it. 409
    for a run without A1 actions to build them from, or a server without a scene."""
    run_or_404(manager, body.run_id)
    if feeder is None or not hasattr(scene, "set_places"):
        return error_response(409, "this server has no live scene")
    if not body.show:
        if getattr(scene, "places_run", None) == body.run_id:
            scene.set_places(None)
            _until(lambda: scene.places_run is None)
        return {"places_run": scene.places_run}
    answer = places.cached(demo, body.run_id)  # a DemoError (409) says why there are none
    watch(feeder, scene, body.run_id)
    scene.set_places(answer)
    _until(lambda: scene.places_run == body.run_id)
    return {
        "places_run": scene.places_run,
        "places": len(answer["places"]),
        "paths": len(answer["paths"]),
        "gateways": len(answer["gateways"]),
        "definition": answer["definition"],
    }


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
