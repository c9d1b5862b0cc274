"""``/api/health`` and ``/api/kinds``: the lab itself."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from soda_lab import models as m
from soda_lab.api.deps import ManagerDep, StoreDep
from soda_lab.runs.kinds import KINDS

router = APIRouter(prefix="/api")


@router.get("/health", response_model=m.Health, tags=["lab"])
def health(store: StoreDep, manager: ManagerDep) -> dict[str, Any]:
    return {"status": "ok", "version": store.code_version, "runs_active": manager.active_count()}


@router.get("/kinds", response_model=m.KindList, tags=["runs"])
def kinds() -> dict[str, Any]:
    """The kinds of run (``soda_lab.runs.kinds``), each with its params' JSON schema, defaults
    (thesis values) and capabilities."""
    return {"kinds": [spec.info() for spec in KINDS.values()]}
