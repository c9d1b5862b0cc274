"""Runs as records (issue 16): names and tags, deletion, comparison, a greedy episode.

``router`` (prefix ``/api``) is included by ``soda_lab.app.create_app``; its routes find the
store, maps and run manager on ``app.state`` (``soda_lab.api.deps``). The filters of ``GET
/api/runs`` and the create body's name and tags are ``soda_lab.api.runs``'s.

Endpoints::

    PATCH  /api/runs/{id}              {"name"?, "tags"?}: the fields sent change -> the run
    DELETE /api/runs/{id}              an ended run (finished, failed, stopped, interrupted):
                                       its rows and its folder -> 204; queued, running or
                                       paused: 409 (stop it first); a finished explore run
                                       whose GNG a live run still reads: 409
    GET    /api/compare                ?runs=ID,ID,...&by=episode|step&key=K,K&smooth=W
                                       &format=json|csv: the runs' metric series aligned
    GET    /api/runs/{id}/greedy       navigate runs: one greedy episode of the learned policy

Comparison (``compare``). For each key every run logged (or each key asked for) and each
run, the series is its values by episode (rows with episode >= 1) or by step, the last value
at an x winning. ``smooth`` = W > 1 replaces each value by the mean of the run's last W
values up to it (a trailing moving average; W = 20 over ``success`` is the success rate of
the last 20 episodes). The series are aligned on the union of the runs' x values (null
where a run has none). Runs that share kind, map and params, the seed and the GNG's source
run (``gng_run``) aside, form a group; at each x a group's ``mean`` is the mean over its
runs with a value there and ``se`` the standard error, ``std(ddof=1) / sqrt(n)`` (null for
n < 2).

The greedy episode (``greedy_episode``): the navigate run's saved agent (``agent/``, written
when the run ends) is loaded on the run's own GNG and task and runs one recorded episode of
its learned policy with nothing learned (``NavigationAgent.greedy_episode``: greedy
decisions, frozen options). The result is kept in the run folder as
``greedy_episode.json``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import threading
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Body, Query
from fastapi.responses import Response
from soda_lab import models as m
from soda_lab import params as prm
from soda_lab.api.deps import ManagerDep, MapsDep, StoreDep
from soda_lab.api.runs import END_STATUSES, run_or_404, run_out, unique
from soda_lab.errors import ApiError, unprocessable
from soda_lab.runs.kinds import KINDS

PLUMBING_PARAMS = frozenset({"gng_run", "chunk", "figures", "history_every", "pose_every"})
"""Params that do not make two runs' configurations differ (``compare``'s groups)."""

MAX_COMPARED = 20
GREEDY_FILE = "greedy_episode.json"

router = APIRouter(prefix="/api", tags=["runs"])


# -- comparison (pure) ---------------------------------------------------------------------


def condition_of(row: dict[str, Any]) -> str | None:
    cfg = row.get("config") or {}
    if row["kind"] == "navigate":
        return cfg.get("condition")
    if row["kind"] == "options":
        return cfg.get("option")
    if row["kind"] == "experiment":
        return cfg.get("which")
    return None


def group_key(row: dict[str, Any]) -> str:
    cfg = {k: v for k, v in (row.get("config") or {}).items() if k not in PLUMBING_PARAMS}
    return json.dumps([row["kind"], row["map"], cfg], sort_keys=True)


def series_of(rows: list[dict[str, Any]], by: str) -> dict[str, dict[int, float | None]]:
    """key -> {x: value} of one run's metric rows (by episode >= 1, or by step)."""
    out: dict[str, dict[int, float | None]] = {}
    for r in rows:
        if by == "episode":
            if r["episode"] < 1:
                continue
            x = int(r["episode"])
        else:
            x = int(r["step"])
        out.setdefault(r["key"], {})[x] = r["value"]
    return out


def smoothed(values: list[float | None], window: int) -> list[float | None]:
    """Trailing moving average over the last ``window`` non-null values (nulls stay null)."""
    if window <= 1:
        return list(values)
    out: list[float | None] = []
    recent: list[float] = []
    total = 0.0
    for v in values:
        if v is None:
            out.append(None)
            continue
        recent.append(v)
        total += v
        if len(recent) > window:
            total -= recent.pop(0)
        out.append(total / len(recent))
    return out


def mean_se(columns: list[list[float | None]]) -> dict[str, list[float | None]]:
    """Per position: mean over the non-null entries, s.e. = std(ddof=1)/sqrt(n), n."""
    mean: list[float | None] = []
    se: list[float | None] = []
    count: list[float | None] = []
    for vals in zip(*columns, strict=True):
        xs = np.array([v for v in vals if v is not None], dtype=np.float64)
        n = int(xs.size)
        count.append(float(n))
        mean.append(float(xs.mean()) if n else None)
        se.append(float(xs.std(ddof=1) / math.sqrt(n)) if n >= 2 else None)
    return {"mean": mean, "se": se, "n": count}


def compare(
    rows: list[dict[str, Any]],
    metrics: dict[str, list[dict[str, Any]]],
    definitions: dict[str, str],
    by: str,
    keys: list[str] | None,
    smooth: int,
) -> dict[str, Any]:
    """The ``GET /api/compare`` document of these run rows and their metric rows."""
    per_run = {r["id"]: series_of(metrics[r["id"]], by) for r in rows}
    shared = set.intersection(*(set(s) for s in per_run.values())) if per_run else set()
    chosen = [k for k in keys if k in shared] if keys else sorted(shared)
    labels: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    for r in rows:
        gk = group_key(r)
        groups.setdefault(gk, []).append(r["id"])
        if gk not in labels:
            cond = condition_of(r)
            base = f"{r['kind']}{' ' + cond if cond else ''} · {r['map']}"
            taken = sum(1 for v in labels.values() if v == base or v.startswith(base + " ("))
            labels[gk] = base if not taken else f"{base} (config {taken + 1})"
    out_runs = [
        {
            "id": r["id"],
            "kind": r["kind"],
            "map": r["map"],
            "seed": r["seed"],
            "status": r["status"],
            "name": r.get("name"),
            "tags": r.get("tags") or [],
            "condition": condition_of(r),
            "group": labels[group_key(r)],
        }
        for r in rows
    ]
    series: dict[str, Any] = {}
    for key in chosen:
        xs = sorted(set().union(*(per_run[rid][key] for rid in per_run)))
        values = {}
        for rid, s in per_run.items():
            values[rid] = smoothed([s[key].get(x) for x in xs], smooth)
        series[key] = {"x": xs, "values": values}
    out_groups = []
    for gk, ids in groups.items():
        stats = {key: mean_se([series[key]["values"][i] for i in ids]) for key in chosen}
        out_groups.append({"group": labels[gk], "runs": ids, "series": stats})
    return {
        "by": by,
        "smooth": smooth,
        "runs": out_runs,
        "keys": chosen,
        "definitions": {k: definitions[k] for k in chosen if k in definitions},
        "series": series,
        "groups": out_groups,
    }


def compare_csv(doc: dict[str, Any]) -> str:
    """Wide CSV: ``key, <by>``, a column per run, then ``<group> mean`` and ``<group> se``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    ids = [r["id"] for r in doc["runs"]]
    groups = [g for g in doc["groups"] if len(g["runs"]) >= 2]
    w.writerow(
        ["key", doc["by"], *ids, *(f"{g['group']} {s}" for g in groups for s in ("mean", "se"))]
    )
    cell = lambda v: "" if v is None else repr(float(v))  # noqa: E731
    for key in doc["keys"]:
        s = doc["series"][key]
        for i, x in enumerate(s["x"]):
            row = [key, x, *(cell(s["values"][rid][i]) for rid in ids)]
            for g in groups:
                st = g["series"][key]
                row += [cell(st["mean"][i]), cell(st["se"][i])]
            w.writerow(row)
    return buf.getvalue()


# -- the greedy episode --------------------------------------------------------------------


def greedy_episode(row: dict[str, Any], run_dir: Any, grid: Any) -> dict[str, Any]:
    """One greedy episode of a navigate run's saved agent (see the module docstring)."""
    from soda_lab.runs.navigate import navigation_task

    from soda.learn.gng import HomeostaticGNG
    from soda.learn.navigation import NavigationAgent
    from soda.learn.options import Percept

    params = prm.NavigateParams(**row["config"])
    task = navigation_task(grid, params)
    percept = Percept(HomeostaticGNG.load(run_dir / "gng"))
    agent = NavigationAgent(grid, task, percept, params.condition, int(row["seed"]))
    agent.restore(run_dir / "agent")
    ep = agent.greedy_episode(record=True)
    assert ep.trace is not None
    t = ep.trace
    return {
        "run_id": row["id"],
        "condition": params.condition,
        "steps": int(ep.steps),
        "decisions": int(ep.decisions),
        "success": bool(ep.success),
        "reward": float(ep.reward),
        "poses": [m.Pose.row(p) for p in t.poses],
        "decision_steps": t.decision_steps.tolist(),
        "hc_steps": t.hc_steps.tolist(),
        "start": m.Pose.of(task.start),
        "goal": [float(v) for v in task.goal],
        "goal_radius": float(task.goal_radius),
    }


# -- the router ----------------------------------------------------------------------------

_greedy_locks: dict[str, threading.Lock] = {}
_locks_lock = threading.Lock()


@router.patch("/runs/{run_id}", response_model=m.Run, responses={404: {}, 422: {}})
def edit_run(
    run_id: str, body: Annotated[m.RunEdit, Body()], store: StoreDep, manager: ManagerDep
) -> Any:
    """Rename or retag a run (any status): the fields sent change, the others stay."""
    run_or_404(manager, run_id)
    sent = body.model_fields_set
    if not sent & {"name", "tags"}:
        return unprocessable(["body"], "send 'name', 'tags' or both")
    store.set_labels(
        run_id,
        name=(body.name or "").strip() or None,
        tags=unique(body.tags or []) if "tags" in sent else None,
        set_name="name" in sent,
    )
    return run_out(run_or_404(manager, run_id))


@router.delete("/runs/{run_id}", status_code=204, responses={404: {}, 409: {}})
def delete_run(run_id: str, manager: ManagerDep) -> Response:
    """Delete an ended run, its metrics and its folder (artifacts, checkpoints) for good.

    A queued, running or paused run answers 409 until it is stopped; so does a run
    whose GNG a live options or navigate run was started from (``gng_run``)."""
    row = run_or_404(manager, run_id)
    if row["status"] in END_STATUSES:
        users = [
            r["id"]
            for r in manager.list()
            if r["status"] not in END_STATUSES and (r.get("config") or {}).get("gng_run") == run_id
        ]
        if users:
            raise ApiError(
                409,
                f"run {run_id}'s GNG is in use by live run(s) {', '.join(users)}: stop them first",
            )
    manager.delete(run_id)
    return Response(status_code=204)


@router.get(
    "/compare",
    response_model=m.Compare,
    responses={200: {"content": {"text/csv": {}}}, 404: {}, 422: {}},
)
def compare_runs(
    store: StoreDep,
    manager: ManagerDep,
    runs: Annotated[
        str,
        Query(
            max_length=20 * 13, description="Run ids, comma-separated (2-20 of them; 1 works too)."
        ),
    ],
    by: Annotated[
        str | None,
        Query(
            pattern="^(episode|step)$",
            description="Align by episode or by step; default: episode when every run has episodes (options, navigate), else step.",
        ),
    ] = None,
    key: Annotated[
        str | None,
        Query(
            max_length=1000,
            description="Metric keys, comma-separated; default: every key all the runs logged.",
        ),
    ] = None,
    smooth: Annotated[
        int,
        Query(ge=1, le=10_000, description="Trailing moving-average window, in points (1: raw)."),
    ] = 1,
    format: Annotated[str, Query(pattern="^(json|csv)$")] = "json",
) -> Any:
    """The runs' metric series side by side, aligned, smoothed, with mean +- s.e. per group."""
    ids = unique([p.strip() for p in runs.split(",") if p.strip()])
    if not ids:
        return unprocessable(["query", "runs"], "give at least one run id")
    if len(ids) > MAX_COMPARED:
        return unprocessable(["query", "runs"], f"at most {MAX_COMPARED} runs, got {len(ids)}")
    bad = [i for i in ids if not _is_run_id(i)]
    if bad:
        return unprocessable(["query", "runs"], f"{bad[0]!r} {m.PATTERN_WORDS[m.RUN_ID_PATTERN]}")
    rows = [run_or_404(manager, i) for i in ids]
    if by is None:
        by = "episode" if all(r["kind"] in ("options", "navigate") for r in rows) else "step"
    definitions: dict[str, str] = {}
    for r in rows:
        spec = KINDS.get(r["kind"])
        definitions |= dict(spec.run_class.definitions) if spec else {}
    keys = [k.strip() for k in key.split(",") if k.strip()] if key else None
    doc = compare(rows, {i: store.metrics(i) for i in ids}, definitions, by, keys, smooth)
    if format == "csv":
        return Response(
            compare_csv(doc),
            media_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="compare.csv"'},
        )
    return doc


@router.get("/runs/{run_id}/greedy", response_model=m.GreedyEpisode, responses={404: {}, 409: {}})
def run_greedy(run_id: str, store: StoreDep, maps: MapsDep, manager: ManagerDep) -> Any:
    """One greedy episode (epsilon 0) of an ended navigate run's learned policy: its path
    and where each decision (A1 action, TF action or A0 step) began. Kept once computed."""
    row = run_or_404(manager, run_id)
    folder = store.run_dir(run_id)
    if row["kind"] != "navigate":
        raise ApiError(
            409, f"run {run_id} is a {row['kind']} run: only navigate runs have a policy to follow"
        )
    if row["status"] not in END_STATUSES or not (folder / "agent" / "agent.json").is_file():
        raise ApiError(
            409,
            f"run {run_id} is {row['status']}: its learned agent is saved when it ends (finished or stopped in the navigation phase)",
        )
    with _locks_lock:
        lock = _greedy_locks.setdefault(str(folder), threading.Lock())
    with lock:  # one computation per run, however many pages ask at once
        cached = folder / GREEDY_FILE
        if cached.is_file():
            return json.loads(cached.read_text())
        doc = greedy_episode(row, folder, maps.load(row["map"]))
        cached.write_text(json.dumps(doc) + "\n")
    return doc


def _is_run_id(text: str) -> bool:
    return re.fullmatch(m.RUN_ID_PATTERN, text) is not None
