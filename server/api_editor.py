"""The map editor's endpoints (issue 7): save a drawn map, validate it, preview the laser.

``build_router(store, maps, manager)`` returns an ``APIRouter`` (prefix ``/api``) that
``server.app.create_app`` includes.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter


def build_router(store: Any, maps: Any, manager: Any) -> APIRouter:
    """The editor's routes over the lab's store, map store and run manager."""
    return APIRouter(prefix="/api")
