"""Runs as records (``soda_lab.api.records``): names and tags, filters, deletion, comparison,
the greedy episode, the store's migration of an older database, and the worded errors.

Real spawned workers on tiny runs: one explore run (3000 steps) whose GNG three navigate
runs share (two A1 seeds, one A0), each 3 episodes of at most 300 steps.
"""

from __future__ import annotations

import csv
import io
import json
import math
import sqlite3

import numpy as np
import pytest
from soda_lab.api.records import mean_se, smoothed
from soda_lab.store import Store
from test_lab_kinds import create, ended, live_lab, wait_for


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    yield from live_lab(tmp_path_factory, "lab-records")


@pytest.fixture(scope="module")
def nav_runs(lab) -> dict[str, str]:
    """A finished explore run and three finished navigate runs on its GNG."""
    gng = create(lab, kind="explore", map="tmaze", seed=1, params={"steps": 3000, "figures": False})
    assert wait_for(lab, gng, ended, timeout=120)["status"] == "finished"
    nav = {"gng_run": gng, "episodes": 3, "max_steps": 300, "figures": False}
    ids = {
        "a1_s1": create(
            lab,
            kind="navigate",
            seed=1,
            params={**nav, "condition": "A1"},
            tags=["thesis", "A1"],
            name="A1 seed 1",
        ),
        "a1_s2": create(
            lab, kind="navigate", seed=2, params={**nav, "condition": "A1"}, tags=["thesis"]
        ),
        "a0": create(
            lab, kind="navigate", seed=1, params={**nav, "condition": "A0"}, tags=["baseline"]
        ),
    }
    for rid in ids.values():
        assert wait_for(lab, rid, ended, timeout=300)["status"] == "finished"
    return {"gng": gng, **ids}


# -- pure pieces ---------------------------------------------------------------------------


def test_smoothing_is_a_trailing_mean_that_keeps_gaps():
    assert smoothed([1.0, 2.0, None, 3.0, 6.0], 2) == [1.0, 1.5, None, 2.5, 4.5]
    assert smoothed([1.0, None], 1) == [1.0, None]


def test_mean_and_standard_error_by_hand():
    out = mean_se([[1.0, 2.0, None], [3.0, None, None]])
    assert out["mean"] == [2.0, 2.0, None]
    assert out["se"][0] == pytest.approx(math.sqrt(2.0) / math.sqrt(2.0))  # std(1,3)=sqrt 2
    assert out["se"][1:] == [None, None]
    assert out["n"] == [2.0, 1.0, 0.0]


# -- names, tags, filters ------------------------------------------------------------------


def test_name_and_tags_at_creation_come_back_and_can_be_edited(lab, nav_runs):
    rid = nav_runs["a1_s1"]
    row = lab.get(f"/api/runs/{rid}").json()
    assert row["name"] == "A1 seed 1" and row["tags"] == ["thesis", "A1"]
    listed = {r["id"]: r for r in lab.get("/api/runs").json()["runs"]}
    assert listed[rid]["name"] == "A1 seed 1"
    r = lab.patch(
        f"/api/runs/{rid}", json={"name": "renamed", "tags": ["thesis", "A1", "A1", " x "]}
    )
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "renamed" and r.json()["tags"] == ["thesis", "A1", "x"]
    r = lab.patch(f"/api/runs/{rid}", json={"tags": ["thesis", "A1"]})  # the name stays
    assert r.json()["name"] == "renamed" and r.json()["tags"] == ["thesis", "A1"]
    r = lab.patch(f"/api/runs/{rid}", json={"name": "A1 seed 1"})  # the tags stay
    assert r.json()["tags"] == ["thesis", "A1"]
    assert lab.get(f"/api/runs/{rid}").json()["name"] == "A1 seed 1"


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"name": "x" * 201}, "name", "at most 200 characters"),
        ({"tags": ["a,b"]}, "tags.0", "must not contain a comma"),
        ({"tags": [""]}, "tags.0", "at least 1 character"),
        ({"colour": "red"}, "colour", "not a field of the body"),
        ({}, "body", "send 'name', 'tags' or both"),
    ],
)
def test_bad_edits_name_the_field(lab, nav_runs, body, field, words):
    r = lab.patch(f"/api/runs/{nav_runs['a0']}", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["message"].startswith(field) and words in r.json()["message"], r.json()


def test_edit_of_a_missing_run_is_404_with_a_message(lab):
    r = lab.patch("/api/runs/0123456789ab", json={"name": "x"})
    assert r.status_code == 404
    assert "no run with id" in r.json()["message"] and r.json()["detail"] == r.json()["message"]


def test_list_filters_by_kind_map_status_and_tag(lab, nav_runs):
    ids = lambda q: {r["id"] for r in lab.get("/api/runs" + q).json()["runs"]}  # noqa: E731
    nav = {nav_runs["a1_s1"], nav_runs["a1_s2"], nav_runs["a0"]}
    assert ids("?kind=navigate") >= nav and nav_runs["gng"] not in ids("?kind=navigate")
    assert ids("?kind=explore&map=tmaze") >= {nav_runs["gng"]}
    assert ids("?map=aces4") == set()
    assert ids("?tag=thesis") == {nav_runs["a1_s1"], nav_runs["a1_s2"]}
    assert ids("?tag=baseline&status=finished") == {nav_runs["a0"]}
    assert ids("?tag=baseline&status=running") == set()
    r = lab.get("/api/runs?status=done")
    assert r.status_code == 422 and r.json()["message"].startswith("status:"), r.text
    r = lab.get("/api/runs?kind=wander")
    assert r.status_code == 422 and "the kinds are" in r.json()["message"], r.text


def test_create_with_bad_name_or_tags_is_refused(lab):
    n = len(lab.get("/api/runs").json()["runs"])
    r = lab.post("/api/runs", json={"kind": "walk", "name": "y" * 300})
    assert r.status_code == 422 and r.json()["message"].startswith("name:"), r.text
    r = lab.post("/api/runs", json={"kind": "walk", "tags": ["t"] * 21})
    assert r.status_code == 422 and r.json()["message"].startswith("tags:"), r.text
    assert len(lab.get("/api/runs").json()["runs"]) == n


# -- worded errors -------------------------------------------------------------------------


def test_a_param_at_the_top_level_says_it_belongs_under_params(lab):
    r = lab.post("/api/runs", json={"kind": "explore", "steps": 500})
    assert r.status_code == 422
    msg = r.json()["message"]
    assert (
        msg.startswith("steps: ")
        and "belongs under params" in msg
        and '"params": {"steps": 500}' in msg
    ), msg


def test_a_pattern_is_said_in_words(lab):
    r = lab.post("/api/runs", json={"kind": "navigate", "params": {"gng_run": "nope"}})
    assert r.status_code == 422
    msg = r.json()["message"]
    assert "12 hex digits" in msg and "^[0-9a-f]" not in msg, msg


def test_409_carries_a_message(lab, nav_runs):
    r = lab.post(f"/api/runs/{nav_runs['a0']}/pause")
    assert r.status_code == 409 and r.json()["message"] == r.json()["detail"] != ""


# -- compare -------------------------------------------------------------------------------


def test_compare_aligns_by_episode_with_groups(lab, nav_runs):
    ids = [nav_runs["a1_s1"], nav_runs["a1_s2"], nav_runs["a0"]]
    r = lab.get("/api/compare", params={"runs": ",".join(ids)})
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["by"] == "episode" and doc["smooth"] == 1
    assert {"episode_steps", "a1_actions", "success", "reward"} <= set(doc["keys"])
    s = doc["series"]["episode_steps"]
    assert s["x"] == [1, 2, 3]
    metrics = {
        rid: lab.get(f"/api/runs/{rid}/metrics", params={"key": "episode_steps"}).json()
        for rid in ids
    }
    for rid in ids:
        assert s["values"][rid] == metrics[rid]["series"]["episode_steps"]["value"]
    groups = {g["group"]: g for g in doc["groups"]}
    assert set(groups) == {"navigate A1 · tmaze", "navigate A0 · tmaze"}
    a1 = groups["navigate A1 · tmaze"]
    assert sorted(a1["runs"]) == sorted(ids[:2])
    both = np.array([s["values"][ids[0]], s["values"][ids[1]]])
    assert a1["series"]["episode_steps"]["mean"] == pytest.approx(both.mean(axis=0).tolist())
    assert a1["series"]["episode_steps"]["se"] == pytest.approx(
        (both.std(axis=0, ddof=1) / math.sqrt(2)).tolist()
    )
    assert groups["navigate A0 · tmaze"]["series"]["episode_steps"]["se"] == [None] * 3
    # A0 decides once per primitive step: decisions per episode = primitive steps.
    assert doc["series"]["a1_actions"]["values"][ids[2]] == s["values"][ids[2]]


def test_compare_smooths_and_exports_csv(lab, nav_runs):
    ids = [nav_runs["a1_s1"], nav_runs["a1_s2"], nav_runs["a0"]]
    q = {"runs": ",".join(ids), "key": "episode_steps", "smooth": 2}
    doc = lab.get("/api/compare", params=q).json()
    raw = lab.get("/api/compare", params={**q, "smooth": 1}).json()
    for rid in ids:
        assert doc["series"]["episode_steps"]["values"][rid] == pytest.approx(
            smoothed(raw["series"]["episode_steps"]["values"][rid], 2)
        )
    assert doc["keys"] == ["episode_steps"]
    r = lab.get("/api/compare", params={**q, "format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0][:5] == ["key", "episode", *ids]
    assert rows[0][5:] == ["navigate A1 · tmaze mean", "navigate A1 · tmaze se"]
    assert len(rows) == 1 + 3
    assert float(rows[1][2]) == pytest.approx(doc["series"]["episode_steps"]["values"][ids[0]][0])


def test_compare_by_step_for_explore_runs(lab, nav_runs):
    other = create(lab, kind="explore", seed=2, params={"steps": 3000, "figures": False})
    wait_for(lab, other, ended, timeout=120)
    doc = lab.get("/api/compare", params={"runs": f"{nav_runs['gng']},{other}"}).json()
    assert doc["by"] == "step"
    assert {"units", "quantisation_error"} <= set(doc["keys"]), doc["keys"]
    assert [g["group"] for g in doc["groups"]] == ["explore · tmaze"]  # seeds aside, one config
    units = doc["series"]["units"]
    assert units["x"] == sorted(units["x"]) and all(v is not None for v in units["values"][other])
    # Runs of different kinds share only what both logged (none here: navigate logs episodes).
    mixed = lab.get("/api/compare", params={"runs": f"{nav_runs['gng']},{nav_runs['a0']}"}).json()
    assert mixed["keys"] == []


@pytest.mark.parametrize(
    ("query", "status", "words"),
    [
        ({"runs": ""}, 422, "at least one run id"),
        ({"runs": "zzz"}, 422, "12 hex digits"),
        ({"runs": "0123456789ab"}, 404, "no run with id"),
        ({"runs": "0123456789ab", "by": "time"}, 422, "'episode' or 'step'"),
        ({"runs": "0123456789ab", "format": "xml"}, 422, "'json' or 'csv'"),
    ],
)
def test_compare_bad_queries(lab, query, status, words):
    r = lab.get("/api/compare", params=query)
    assert r.status_code == status, r.text
    assert words in r.json()["message"], r.json()


# -- the greedy episode --------------------------------------------------------------------


def test_greedy_episode_of_a1_and_a0(lab, nav_runs):
    a1 = lab.get(f"/api/runs/{nav_runs['a1_s1']}/greedy")
    a0 = lab.get(f"/api/runs/{nav_runs['a0']}/greedy")
    assert a1.status_code == 200 and a0.status_code == 200, (a1.text, a0.text)
    a1, a0 = a1.json(), a0.json()
    for ep in (a1, a0):
        assert len(ep["poses"]) == ep["steps"] + 1 and ep["steps"] <= 300
        assert len(ep["decision_steps"]) == ep["decisions"]
        start = ep["start"]  # one Pose; rows in the same units (degrees)
        assert ep["poses"][0] == pytest.approx(
            [start["x"], start["y"], start["theta_deg"]], abs=1e-3
        )
    assert a0["decisions"] == a0["steps"]  # one decision per primitive step
    assert a1["decisions"] < a1["steps"]  # an A1 action spans many primitive steps
    assert any(h >= 0 for h in a1["hc_steps"])
    again = lab.get(f"/api/runs/{nav_runs['a1_s1']}/greedy").json()  # kept, not recomputed
    assert again == a1
    assert (lab.data / "runs" / nav_runs["a1_s1"] / "greedy_episode.json").is_file()


def test_greedy_of_a_non_navigate_run_is_409(lab, nav_runs):
    r = lab.get(f"/api/runs/{nav_runs['gng']}/greedy")
    assert r.status_code == 409 and "only navigate runs" in r.json()["message"]


# -- delete --------------------------------------------------------------------------------


def test_delete_refuses_a_live_run_then_removes_a_stopped_one(lab):
    rid = create(lab, kind="walk", paused=True, params={"steps": 100000})
    wait_for(lab, rid, lambda r: r["status"] == "paused")
    r = lab.delete(f"/api/runs/{rid}")
    assert r.status_code == 409 and "stop it before deleting" in r.json()["message"], r.text
    assert lab.get(f"/api/runs/{rid}").status_code == 200
    assert lab.post(f"/api/runs/{rid}/stop").status_code == 200
    wait_for(lab, rid, ended)
    folder = lab.data / "runs" / rid
    assert folder.is_dir()
    r = lab.delete(f"/api/runs/{rid}")
    assert r.status_code == 204, r.text
    assert lab.get(f"/api/runs/{rid}").status_code == 404
    assert not folder.exists()
    assert lab.get(f"/api/runs/{rid}/metrics").status_code == 404
    assert rid not in {r["id"] for r in lab.get("/api/runs").json()["runs"]}
    assert lab.delete(f"/api/runs/{rid}").status_code == 404


def test_delete_keeps_a_gng_a_live_run_reads(lab, nav_runs):
    rid = create(
        lab,
        kind="navigate",
        paused=True,
        params={"gng_run": nav_runs["gng"], "episodes": 1, "max_steps": 50},
    )
    wait_for(lab, rid, lambda r: r["status"] in ("paused", "running"))
    r = lab.delete(f"/api/runs/{nav_runs['gng']}")
    assert r.status_code == 409 and rid in r.json()["message"], r.text
    lab.post(f"/api/runs/{rid}/stop")
    wait_for(lab, rid, ended)
    assert lab.delete(f"/api/runs/{rid}").status_code == 204


def test_openapi_has_compare_delete_and_patch(lab):
    paths = lab.get("/openapi.json").json()["paths"]
    assert "get" in paths["/api/compare"]
    assert {"delete", "patch", "get"} <= set(paths["/api/runs/{run_id}"])
    assert "get" in paths["/api/runs/{run_id}/greedy"]


# -- the store's migration -----------------------------------------------------------------


def test_an_older_database_gains_name_and_tags(tmp_path):
    db = sqlite3.connect(tmp_path / "lab.sqlite")
    db.executescript(
        """CREATE TABLE runs (id TEXT PRIMARY KEY, kind TEXT NOT NULL, map TEXT NOT NULL,
        seed INTEGER NOT NULL, config TEXT NOT NULL, speed TEXT NOT NULL,
        code_version TEXT NOT NULL, status TEXT NOT NULL, pid INTEGER, heartbeat REAL,
        progress TEXT NOT NULL, created REAL NOT NULL, updated REAL NOT NULL, error TEXT);
        INSERT INTO runs VALUES ('00000000000a', 'walk', 'tmaze', 0, '{"steps": 5}', 'x1',
        '0.1', 'finished', NULL, NULL, '{"steps": 5}', 1.0, 2.0, NULL);"""
    )
    db.commit()
    db.close()
    store = Store(tmp_path)
    row = store.get_run("00000000000a")
    assert row is not None and row["name"] is None and row["tags"] == []
    assert row["config"] == {"steps": 5} and row["status"] == "finished"
    store.set_labels("00000000000a", "old run", ["kept"])
    store.close()
    again = Store(tmp_path)  # opening twice adds nothing twice
    assert again.get_run("00000000000a")["name"] == "old run"
    assert again.get_run("00000000000a")["tags"] == ["kept"]
    cols = [
        r[1] for r in sqlite3.connect(tmp_path / "lab.sqlite").execute("PRAGMA table_info(runs)")
    ]
    assert cols.count("name") == 1 and cols.count("tags") == 1
    again.close()
    json.dumps(row)  # a row stays JSON-ready


# -- coverage of a walk --------------------------------------------------------------------


def test_trail_coverage_by_hand():
    from soda_lab.runs.walk import trail_coverage

    from soda.sim.grid import FREE, OCCUPIED, OccupancyGrid

    cells = np.full((8, 8), FREE, np.uint8)  # 4 m x 4 m at 0.5 m: 16 squares of 1 m
    cells[:2, :2] = OCCUPIED  # the bottom-left square is a wall
    grid = OccupancyGrid(cells, 0.5, origin=(-1.0, 0.0))
    assert trail_coverage(grid, np.zeros((0, 3))) == 0.0
    poses = np.array([[-0.5, 1.5, 0.0], [-0.4, 1.2, 1.0], [2.9, 3.9, 0.0], [-0.5, 0.5, 0.0]])
    # Squares (row 1, col 0) and (row 3, col 3) are floor; (0, 0) is the wall: 2 of 15.
    assert trail_coverage(grid, poses) == pytest.approx(2 / 15)
    assert trail_coverage(grid, np.array([[9.0, 9.0, 0.0]])) == 0.0  # off the map


def test_explore_progress_carries_coverage(lab, nav_runs):
    p = lab.get(f"/api/runs/{nav_runs['gng']}").json()["progress"]
    assert 0.0 < p["coverage"] <= 1.0, p


# -- map names that differ only in case; the first run's "preparing" -----------------------


def test_map_names_that_differ_only_in_case_are_refused(lab):
    from test_editor_api import draft

    r = lab.put("/api/maps/TMaze", json=draft())
    assert r.status_code == 409, r.text
    assert "differs from the existing map 'tmaze' only in letter case" in r.json()["message"]
    assert lab.put("/api/maps/room_a", json=draft()).status_code == 201
    r = lab.put("/api/maps/ROOM_A", json=draft())
    assert r.status_code == 409 and "'room_a'" in r.json()["message"], r.text
    names = {m["name"] for m in lab.get("/api/maps").json()["maps"]}
    assert "TMaze" not in names and "ROOM_A" not in names
    assert lab.put("/api/maps/room_a", json=draft(overwrite=True)).status_code == 200  # same name


def test_a_started_run_is_no_longer_preparing(lab, nav_runs):
    # The worker says "preparing" while it compiles, and takes it back before stepping.
    assert lab.get(f"/api/runs/{nav_runs['gng']}").json()["progress"]["preparing"] is False
