"""The teaching demos' endpoints (issue 7): units, activation maps, options from a click.

``build_router(store, maps, manager)`` returns an ``APIRouter`` (prefix ``/api``) that
``server.app.create_app`` includes.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter


def build_router(store: Any, maps: Any, manager: Any) -> APIRouter:
    """The demos' routes over the lab's store, map store and run manager."""
    return APIRouter(prefix="/api")
