"""The lab's parts as FastAPI dependencies, read from ``app.state`` (``soda_lab.app`` sets them).

A route asks for what it uses: ``store: StoreDep``, ``maps: MapsDep``, ``manager:
ManagerDep``, ``feeder: FeederDep`` (None without a live scene), ``scene: SceneDep``,
``demo: DemoDep`` (the teaching demo's loaded runs and caches).
"""

from __future__ import annotations

import threading
from typing import Annotated, Any

from fastapi import Depends, Request
from soda_lab.demo.runs import DemoLab
from soda_lab.runs.manager import RunManager
from soda_lab.store import MapStore, Store


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_maps(request: Request) -> MapStore:
    return request.app.state.maps


def get_manager(request: Request) -> RunManager:
    return request.app.state.manager


def get_feeder(request: Request) -> Any:
    return request.app.state.feeder


def get_scene(request: Request) -> Any:
    return request.app.state.scene


def get_demo(request: Request) -> DemoLab:
    return request.app.state.demo


def get_closed(request: Request) -> threading.Event:
    """Set once the app is shutting down (long-lived answers end)."""
    return request.app.state.closed


StoreDep = Annotated[Store, Depends(get_store)]
MapsDep = Annotated[MapStore, Depends(get_maps)]
ManagerDep = Annotated[RunManager, Depends(get_manager)]
FeederDep = Annotated[Any, Depends(get_feeder)]
SceneDep = Annotated[Any, Depends(get_scene)]
DemoDep = Annotated[DemoLab, Depends(get_demo)]
ClosedDep = Annotated[threading.Event, Depends(get_closed)]
