"""The lab's ``navigate`` run kind: API (real spawned workers) and, in process, exact
primitive steps, bit-identical resume and agreement with ``NavigationAgent`` itself.

Small sizes throughout (a GNG of 3000 steps, a few short episodes).
"""

from __future__ import annotations

import csv
import json
import math
import time

import pytest
from soda_lab.params import NavigateParams
from soda_lab.runs.worker import NavigateRun, latest_checkpoint, navigation_task, write_checkpoint
from test_lab_kinds import (
    STEP_M,
    _artifacts,
    _snapshots,
    create,
    ended,
    live_lab,
    wait_for,
)

from soda.learn.gng import HomeostaticGNG
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.mapio import load_map


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    yield from live_lab(tmp_path_factory, "lab-navigate")


def test_navigate_kind_has_thesis_defaults(lab):
    kinds = {k["kind"]: k for k in lab.get("/api/kinds").json()["kinds"]}
    d = kinds["navigate"]["defaults"]
    assert d["condition"] == "A1" and d["episodes"] == 1000 and d["gng_steps"] == 500_000
    assert d["start"] is None and d["goal"] is None and d["max_steps"] is None
    assert kinds["navigate"]["default_speed"] == "max"
    grid = load_map("tmaze")
    t = navigation_task(grid, NavigateParams())
    assert t.max_steps == 10_000 and t.goal == tuple(grid.meta["targets"]["top_right"])
    assert navigation_task(load_map("aces4"), NavigateParams()).max_steps == 30_000


@pytest.mark.parametrize(
    ("params", "field", "words"),
    [
        ({"condition": "A2"}, ["body", "params", "condition"], "'A1', 'A1-oracle', 'TF' or 'A0'"),
        ({"start": "nowhere"}, ["body", "params", "start"], "no start 'nowhere' (its starts:"),
        ({"goal": "nowhere"}, ["body", "params", "goal"], "no target 'nowhere' (its targets:"),
        ({"start": "top_left", "goal": "top_left"}, ["body", "params", "goal"], "within 0.5 m"),
        ({"episodes": 0}, ["body", "params", "episodes"], "greater than or equal to 1"),
        ({"gng_run": "0123456789ab"}, ["body", "params", "gng_run"], "no run with id"),
    ],
)
def test_create_bad_navigate_params(lab, params, field, words):
    n = len(lab.get("/api/runs").json()["runs"])
    r = lab.post("/api/runs", json={"kind": "navigate", "params": params})
    assert r.status_code == 422, r.text
    doc = r.json()
    assert doc["detail"][0]["loc"] == field, doc
    assert words in doc["message"], doc["message"]
    assert ".".join(field[1:]) in doc["message"]
    assert len(lab.get("/api/runs").json()["runs"]) == n


def test_navigate_run_explores_then_navigates(lab):
    run_id = create(
        lab,
        kind="navigate",
        seed=3,
        paused=True,
        params={"gng_steps": 3000, "episodes": 2, "max_steps": 300, "condition": "TF"},
    )
    row = wait_for(lab, run_id, lambda r: r["status"] == "paused")
    assert row["progress"]["phase"] == "gng" and row["progress"]["steps"] == 0
    p = lab.post(f"/api/runs/{run_id}/step").json()["progress"]
    assert p["steps"] == 1 and p["phase"] == "gng"
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    row = wait_for(lab, run_id, ended, timeout=60)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert p["phase"] == "navigate" and p["episodes"] == 2 and p["gng_steps"] == 3000
    assert p["steps"] == p["gng_steps"] + p["nav_steps"] and p["nav_steps"] <= 600
    m = lab.get(f"/api/runs/{run_id}/metrics").json()
    for key in ("episode_steps", "a1_actions", "reward", "success"):
        assert m["series"][key]["episode"] == [1, 2], key
    assert "units" in m["series"]  # the exploration's records
    names = _artifacts(lab, run_id)
    assert {"gng.npz", "explore.json", "navigate.json", "episodes.csv", "navigate.png"} <= names
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/navigate.json").content)
    assert summary["status"] == "finished" and summary["condition"] == "TF"
    assert summary["start"] is None and summary["max_steps"] == 300 and summary["options"] > 0


def test_navigate_run_a1_single_steps_on_an_explore_run(lab):
    explore = create(lab, kind="explore", seed=4, params={"steps": 3000, "figures": False})
    assert wait_for(lab, explore, ended)["status"] == "finished"
    run_id = create(
        lab,
        kind="navigate",
        seed=4,
        paused=True,
        params={
            "gng_run": explore,
            "episodes": 2,
            "max_steps": 300,
            "condition": "A1",
            "start": "bottom",
            "goal": "top_left",
            "figures": False,
        },
    )
    row = wait_for(lab, run_id, lambda r: r["status"] == "paused")
    p = row["progress"]
    assert p["phase"] == "navigate" and p["steps"] == 0 and p["gng_steps"] == 3000
    snaps = []
    for k in range(1, 6):  # single primitive steps inside the first A1 action
        r = lab.post(f"/api/runs/{run_id}/step")
        assert r.status_code == 200 and r.json()["progress"]["steps"] == k
        deadline = time.monotonic() + 5
        while _snapshots(lab, run_id)[-1]["steps"] != k:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        snaps.append(_snapshots(lab, run_id)[-1])
    time.sleep(0.2)
    assert lab.get(f"/api/runs/{run_id}").json()["progress"]["steps"] == 5
    a, b = snaps[-2:]
    d = math.hypot(b["pose"][0] - a["pose"][0], b["pose"][1] - a["pose"][1])
    assert d <= 4 * STEP_M, (a["pose"], b["pose"])
    opt = b["option"]
    assert opt is not None and opt["kind"] in ("TF", "HC") and len(opt["poses"]) >= 2
    assert opt["poses"][-1] == pytest.approx(b["pose"][:2])
    assert b["winner"] == b["top_n"][0] and b["episodes"] == 0
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    row = wait_for(lab, run_id, ended, timeout=60)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert (
        p["episodes"] == 2
        and p["steps"] == p["nav_steps"]
        and "explore.json" not in _artifacts(lab, run_id)
    )
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/navigate.json").content)
    assert summary["gng_run"] == explore and summary["goal"] == "top_left"
    last = [s for s in _snapshots(lab, run_id) if s.get("curves")][-1]
    assert last["curves"]["x"] == [1, 2] and len(last["curves"]["reward"]) == 2
    assert len(last["dstates"]) >= 1  # HC end points


# -- in process: exact steps, bit-identical resume, the library's own episodes -----------------


@pytest.mark.parametrize("condition", ["A1", "A1-oracle", "A0"])
def test_navigate_run_resumes_bit_identically_and_matches_the_agent(tmp_path, condition):
    grid = load_map("tmaze")
    params = NavigateParams(
        condition=condition, gng_steps=3000, episodes=3, max_steps=300, figures=False
    )

    def make(name: str) -> NavigateRun:
        return NavigateRun(name * 12, grid, 7, params, tmp_path / (name * 12))

    a = make("a")
    while not a.done():
        a.step_chunk(400)
    a.finish("finished")

    b = make("b")
    while b.phase == "gng":
        b.step_chunk(500)
    b.step_chunk(350)
    for _ in range(3):
        s0 = b.steps
        b.step_chunk(1)
        assert b.steps == s0 + 1
    write_checkpoint(b)
    b.close()
    folder, step = latest_checkpoint(tmp_path / "bbbbbbbbbbbb")
    c = make("b")
    c.restore(folder)
    assert c.steps == step <= b.steps and c.phase == "navigate"
    while not c.done():
        c.step_chunk(333)
    c.finish("finished")

    def key(run: NavigateRun) -> list[tuple]:
        return [(r["steps"], r["a1_actions"], r["reward"], r["success"]) for r in run._records]

    assert key(a) == key(c) and a.steps == c.steps
    assert (len(a._dstates) > 0) == (condition != "A0")  # the HC steps' ends, learned or sampled

    # The same agent run by the library alone (A0: its compiled kernel) does the same.
    d = tmp_path / "aaaaaaaaaaaa"
    gng = HomeostaticGNG.load(d / "gng")
    agent = NavigationAgent(grid, navigation_task(grid, params), Percept(gng), condition, 7)
    eps = [agent.run_episode() for _ in range(3)]
    with open(d / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(e.steps, e.reward) for e in eps] == [
        (int(r["steps"]), float(r["reward"])) for r in rows
    ]
