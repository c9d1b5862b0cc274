"""The teaching demos' REST endpoints (``soda_lab.api.demo``), in process (TestClient).

Real runs made through the lab's own API (spawned workers, a few seconds each): an explore
run (the GNG), an options run (learned A1 options: TF and HC) and a navigate run (a learned
A1 policy) on the T-Maze. Every endpoint, bad input included; the hill-climb's end is checked
to be a local maximum of the unit's noise-free activation by this test's own kinematics
(one primitive action from the end pose) and the API's noise-free scans, and the same check
is shown to fail at the climb's start, so it is not vacuous.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from soda_lab.app import create_app

from soda.learn.activation_map import activation_map
from soda.learn.gng import HomeostaticGNG
from soda.sim.mapio import load_map
from soda.sim.poses import clearance_m

STEP_M = 0.025  # one A0 drive step in the T-Maze: 0.25 m/s x 0.1 s (Tables 4.1-4.2)
TURN_DEG = 2.0  # one A0 turn step: 20 deg/s x 0.1 s


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("demo-lab")
    app = create_app(data, scene=False)
    with TestClient(app) as c:
        c.data = data  # type: ignore[attr-defined]
        yield c


def _wait(client, run_id: str, timeout: float = 240.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        row = client.get(f"/api/runs/{run_id}").json()
        if row["status"] in ("finished", "failed", "stopped", "interrupted"):
            assert row["status"] == "finished", row
            return row
        assert time.monotonic() < deadline, f"run {run_id} did not finish: {row}"
        time.sleep(0.1)


def _create(client, **body) -> str:
    body.setdefault("map", "tmaze")
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.fixture(scope="module")
def runs(client) -> dict[str, str]:
    explore = _create(
        client, kind="explore", seed=1, speed="max", params={"steps": 20_000, "figures": False}
    )
    walk = _create(client, kind="walk", seed=1, speed="max", params={"steps": 50, "figures": False})
    _wait(client, explore)
    options = _create(
        client,
        kind="options",
        seed=1,
        params={
            "gng_run": explore,
            "option": "a1",
            "episodes": 4,
            "start": "random",
            "max_steps": 300,
            "figures": False,
        },
    )
    navigate = _create(
        client,
        kind="navigate",
        seed=1,
        params={
            "gng_run": explore,
            "condition": "A1",
            "episodes": 2,
            "max_steps": 400,
            "figures": False,
        },
    )
    for rid in (walk, options, navigate):
        _wait(client, rid)
    return {"explore": explore, "walk": walk, "options": options, "navigate": navigate}


def _f_at(client, run_id: str, unit: int, x: float, y: float, theta_rad: float) -> float | None:
    """Noise-free f_unit at a pose through the API's scan, None if the robot does not fit."""
    r = client.post(
        f"/api/runs/{run_id}/demo/scan", json={"x": x, "y": y, "theta_deg": math.degrees(theta_rad)}
    )
    if r.status_code == 422:
        assert "overlap a wall" in r.json()["message"], r.text
        return None
    assert r.status_code == 200, r.text
    doc = r.json()
    return doc["activations"][doc["ids"].index(unit)]


def _is_local_max(client, run_id: str, unit: int, pose: list[float], tol: float = 1e-9) -> bool:
    """f_unit(pose) >= f_unit after each primitive action from it, minus ``tol`` (a move into
    a wall is reverted, so that neighbour is the pose itself and is skipped)."""
    x, y, th = pose
    f0 = _f_at(client, run_id, unit, x, y, th)
    assert f0 is not None
    neighbours = [
        (x + STEP_M * math.cos(th), y + STEP_M * math.sin(th), th),  # forward
        (x - STEP_M * math.cos(th), y - STEP_M * math.sin(th), th),  # backward
        (x, y, th + math.radians(TURN_DEG)),  # left
        (x, y, th - math.radians(TURN_DEG)),  # right
    ]
    for n in neighbours:
        f = _f_at(client, run_id, unit, *n)
        if f is not None and f > f0 + tol:
            return False
    return True


# -- no runs yet ---------------------------------------------------------------------------


def test_without_runs_the_page_is_told_what_to_do(client):
    doc = client.get("/api/demo/runs").json()
    assert doc["runs"] == []
    assert "start an Explore run on the Runs page and come back" in doc["hint"]


# -- which runs, what they offer -------------------------------------------------------------


def test_runs_with_a_gng_are_listed_with_what_they_learned(client, runs):
    doc = client.get("/api/demo/runs").json()
    by_id = {r["id"]: r for r in doc["runs"]}
    assert set(by_id) == {runs["explore"], runs["options"], runs["navigate"]}  # not the walk
    assert doc["other_runs"] == 1 and doc["hint"] is None
    assert by_id[runs["explore"]]["learned_hc"] == 0 and not by_id[runs["explore"]]["policy"]
    assert by_id[runs["options"]]["learned_hc"] > 0 and by_id[runs["options"]]["learned_tf"] > 0
    assert by_id[runs["navigate"]]["policy"] and by_id[runs["navigate"]]["condition"] == "A1"


def test_info(client, runs):
    ex = client.get(f"/api/runs/{runs['explore']}/demo").json()
    assert ex["kind"] == "explore" and ex["map"]["name"] == "tmaze"
    assert ex["map"]["extent"] == [0.0, 10.0, 0.0, 6.0]
    assert ex["laser"]["n_beams"] == 180 and len(ex["laser"]["beam_angles_deg"]) == 180
    assert ex["learned_hc"] == [] and "Options run" in ex["hc_learned_why_not"]
    assert ex["policy"]["available"] is False
    assert ex["default_step"] == pytest.approx(0.1)
    op = client.get(f"/api/runs/{runs['options']}/demo").json()
    assert op["learned_hc"] and op["hc_learned_why_not"] is None
    assert all(len(k) == 2 and 0 <= k[0] <= 3 for k in op["learned_tf"])
    nav = client.get(f"/api/runs/{runs['navigate']}/demo").json()
    pol = nav["policy"]
    assert pol["available"] and pol["condition"] == "A1" and pol["max_steps"] == 400
    assert pol["start"] == {"x": 0.9, "y": 5.0, "theta_deg": 0.0} and pol["goal"] == [9.1, 5.0]


def test_units_are_the_saved_gng(client, runs):
    doc = client.get(f"/api/runs/{runs['explore']}/demo/units").json()
    gng = HomeostaticGNG.load(client.data / "runs" / runs["explore"] / "gng")
    assert doc["ids"] == gng.unit_ids.tolist()
    assert np.allclose(doc["prototypes"], gng.weights_of_alive, atol=5e-4)  # mm rounding
    assert doc["sigma"] == pytest.approx(gng.mean_edge_length)
    assert sorted(map(sorted, doc["edges"])) == sorted(map(sorted, gng.edges.tolist()))
    for a, b in doc["edges"]:
        assert b in doc["neighbours"][str(a)] and a in doc["neighbours"][str(b)]


# -- activation maps --------------------------------------------------------------------------


def test_activation_map_is_the_library_s(client, runs):
    rid = runs["explore"]
    ids = client.get(f"/api/runs/{rid}/demo/units").json()["ids"]
    u = ids[1]
    a = client.get(f"/api/runs/{rid}/demo/activation", params={"unit": u}).json()
    assert a["unit"] == u and a["heading"] == "max" and a["headings"] == 16
    assert (a["nx"], a["ny"]) == (100, 60) and len(a["activation"]) == 6000
    gng = HomeostaticGNG.load(client.data / "runs" / rid / "gng")
    m = activation_map(load_map("tmaze"), gng, u, headings=16, spacing=0.1)
    got = np.array([np.nan if v is None else v for v in a["activation"]]).reshape(60, 100)
    assert np.array_equal(np.isnan(got), np.isnan(m.activation))
    assert np.allclose(got[~np.isnan(got)], m.activation[~np.isnan(m.activation)], atol=6e-6)
    assert a["winners"] == m.winners.ravel().tolist()
    assert a["free"] == int((~np.isnan(got)).sum()) > 1000
    assert a["peak"]["activation"] == pytest.approx(np.nanmax(m.activation), abs=1e-6)
    # One heading: below the max over 16 headings everywhere (90 degrees is one of them).
    one = client.get(f"/api/runs/{rid}/demo/activation", params={"unit": u, "heading": "90"}).json()
    assert one["heading"] == 90.0 and one["headings"] == 1
    for v1, vm in zip(one["activation"], a["activation"], strict=True):
        assert (v1 is None) == (vm is None)
        if v1 is not None:
            assert v1 <= vm + 1e-5


def test_scan_winner_is_the_argmax(client, runs):
    r = client.post(
        f"/api/runs/{runs['explore']}/demo/scan", json={"x": 5.0, "y": 1.5, "theta_deg": 90}
    )
    doc = r.json()
    assert r.status_code == 200 and len(doc["ranges"]) == 180
    assert doc["winner"] == doc["ids"][int(np.argmax(doc["activations"]))] == doc["top_n"][0]
    assert doc["top_activations"] == sorted(doc["top_activations"], reverse=True)


# -- hill-climbing ------------------------------------------------------------------------------


def _roomy_peak(client, rid: str) -> tuple[int, dict]:
    """The unit whose activation peak (max over headings) is farthest from any wall, so a
    climb towards it is unlikely to touch a wall (next to walls the try-and-undo climber can
    stop one step short of the top: a blocked try's undo still moves the robot)."""
    grid = load_map("tmaze")
    clear = clearance_m(grid)
    best = None
    for u in client.get(f"/api/runs/{rid}/demo/units").json()["ids"]:
        a = client.get(f"/api/runs/{rid}/demo/activation", params={"unit": u}).json()
        row, col = grid.world_to_cell(a["peak"]["x"], a["peak"]["y"])
        if best is None or clear[row, col] > best[0]:
            best = (clear[row, col], u, a["peak"])
    assert best is not None
    return best[1], best[2]


def test_a_sampling_climb_ends_on_a_local_maximum(client, runs):
    rid = runs["explore"]
    u, peak = _roomy_peak(client, rid)
    start = {"x": peak["x"] + 0.3, "y": peak["y"] - 0.2, "theta_deg": peak["theta_deg"] + 25}
    r = client.post(
        f"/api/runs/{rid}/demo/hill-climb", json={**start, "unit": u, "method": "sampling"}
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["kind"] == "HC_sampling" and doc["feature"] == u and doc["noise"] is False
    assert doc["cause"] == "no_improvement" and "local maximum" in doc["cause_text"]
    assert doc["steps"] > 0 and doc["sampling_steps"] > 0
    assert doc["final_activation"] > doc["trace"][0]  # it climbed
    assert len(doc["poses"]) == len(doc["trace"]) == len(doc["index"]) == doc["steps"] + 1
    end = doc["end_pose_exact"]
    # This test's own check, on the API's noise-free scans ...
    assert _is_local_max(client, rid, u, end)
    assert _f_at(client, rid, u, *end) == pytest.approx(doc["final_activation"], abs=1e-6)
    # ... agrees with the check the page shows ...
    assert doc["local_max"]["is_local_max"] is True
    assert all(n["delta"] <= 1e-9 for n in doc["local_max"]["neighbours"])
    # ... and is not vacuous: the climb's start is not a local maximum.
    s = doc["start_pose"]
    assert not _is_local_max(client, rid, u, [s["x"], s["y"], math.radians(s["theta_deg"])])


def test_model_and_learned_climbs(client, runs):
    rid = runs["options"]
    info = client.get(f"/api/runs/{rid}/demo").json()
    pose = {"x": 5.0, "y": 1.5, "theta_deg": 90}
    m = client.post(f"/api/runs/{rid}/demo/hill-climb", json={**pose, "method": "model"}).json()
    assert m["kind"] == "HC_model" and m["feature"] == m["start_winner"]
    assert m["cause"] in ("k_markov", "timeout") and isinstance(
        m["local_max"]["is_local_max"], bool
    )
    u = info["learned_hc"][0]
    body = {**pose, "unit": u, "method": "learned", "noise": True, "seed": 3}
    r = client.post(f"/api/runs/{rid}/demo/hill-climb", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["kind"] == "HC" and doc["feature"] == u and doc["noise"] is True
    assert doc["steps"] >= 10 and doc["cause"] in ("k_markov", "timeout")
    if doc["start_winner"] != u:
        assert "not the winner here" in doc["note"]
    # The same request, the same climb (noise keyed on the seed).
    again = client.post(f"/api/runs/{rid}/demo/hill-climb", json=body).json()
    assert again["poses"] == doc["poses"]


# -- trajectory following -------------------------------------------------------------------


def test_open_loop_tf_ends_where_the_winner_changes(client, runs):
    rid = runs["explore"]
    body = {"x": 5.0, "y": 0.8, "theta_deg": 90, "action": 0, "method": "open_loop"}
    doc = client.post(f"/api/runs/{rid}/demo/tf", json=body).json()
    assert doc["kind"] == "TF_macro" and doc["action"] == 0 and doc["action_name"] == "forward"
    j = doc["feature"]
    assert doc["start_winner"] == j
    if doc["cause"] == "winner_changed":
        assert (
            doc["end_winner"] != j
            and f"from unit {j} to unit {doc['end_winner']}" in doc["cause_text"]
        )
        assert doc["winners"][:-1] == [j] * (len(doc["winners"]) - 1)
    else:
        assert doc["cause"] in ("stall_limit", "timeout")
    # Driving forward up the T-Maze's stem: the robot went up.
    assert doc["end_pose"]["y"] > 1.0


def test_learned_tf(client, runs):
    rid = runs["options"]
    info = client.get(f"/api/runs/{rid}/demo").json()
    i, j = info["learned_tf"][0]
    # A place where j wins at heading 0: from the winner map at that heading.
    a = client.get(f"/api/runs/{rid}/demo/activation", params={"unit": j, "heading": "0"}).json()
    k = a["winners"].index(j)
    x, y = a["x0"] + (k % a["nx"]) * a["step"], a["y0"] + (k // a["nx"]) * a["step"]
    body = {"x": x, "y": y, "theta_deg": 0, "action": i, "method": "learned"}
    r = client.post(f"/api/runs/{rid}/demo/tf", json=body)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["kind"] == "TF" and (doc["action"], doc["feature"]) == (i, j)
    assert doc["cause"] in ("winner_changed", "stall_limit", "timeout")
    # A pair it did not learn: refused, naming the method.
    missing = next(a for a in range(4) if [a, j] not in info["learned_tf"])
    r = client.post(f"/api/runs/{rid}/demo/tf", json={**body, "action": missing})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "method"]
    assert "open_loop" in r.json()["message"]


# -- the A1 policy ----------------------------------------------------------------------------


def test_policy_steps_one_high_level_action_at_a_time(client, runs):
    rid = runs["navigate"]
    s = client.post(f"/api/runs/{rid}/demo/policy/reset", json={}).json()
    assert s["condition"] == "A1" and s["pose"] == {"x": 0.9, "y": 5.0, "theta_deg": 0.0}
    sid = s["session"]
    rows = []
    for _ in range(100):
        r = client.post(f"/api/runs/{rid}/demo/policy/step", json={"session": sid})
        assert r.status_code == 200, r.text
        row = r.json()
        rows.append(row)
        assert row["label"].startswith(f"TF_{row['action']},{row['tf']['j']}")
        assert row["tf"]["j"] == row["state"][-1]  # TF_ij starts in the winner's region
        if row["hc"] is not None:
            assert f"HC_{row['hc']['unit']}" in row["label"]
            assert row["steps"] == row["tf"]["steps"] + row["hc"]["steps"]
        assert row["reward"] <= 0 and row["steps"] >= 1
        if row["done"]:
            break
    assert rows[-1]["done"] and rows[-1]["total_steps"] == sum(r["steps"] for r in rows)
    assert rows[-1]["total_steps"] == 400 or rows[-1]["reached"]
    assert [r["decision"] for r in rows] == list(range(1, len(rows) + 1))
    # A1 actions are many primitive steps each: the whole episode took far fewer decisions.
    assert len(rows) < rows[-1]["total_steps"] / 5
    r = client.post(f"/api/runs/{rid}/demo/policy/step", json={"session": sid})
    assert r.status_code == 409 and "Reset" in r.json()["detail"]
    # A fresh session replays the same greedy episode (the agent does not learn here).
    s2 = client.post(f"/api/runs/{rid}/demo/policy/reset", json={}).json()
    first = client.post(f"/api/runs/{rid}/demo/policy/step", json={"session": s2["session"]})
    assert first.json()["poses"] == rows[0]["poses"]


def test_places_paths_and_gateways_of_an_a1_policy(client, runs):
    """The A2 overlay (Sec. 7.2.2): gateways begin or end runs of long actions, every segment
    joins a gateway to a gateway (or the goal), every gateway belongs to one place, and the
    poses are the API's; a run without A1 actions is a 409 that says why."""
    rid = runs["navigate"]
    r = client.get(f"/api/runs/{rid}/demo/places")
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["episodes"] == 5 and 0 <= doc["successes"] <= 5
    split = doc["split"]
    assert split["short_centre_steps"] <= split["long_centre_steps"]
    gates = {g["winner"]: g for g in doc["gateways"]}
    assert gates, "a policy of many A1 actions has gateways"
    info = client.get(f"/api/runs/{rid}/demo").json()
    xmin, xmax, ymin, ymax = info["map"]["extent"]
    for g in gates.values():
        assert g["begins"] + g["ends"] >= 1
        assert set(g["pose"]) == {"x", "y", "theta_deg"}
        assert xmin <= g["pose"]["x"] <= xmax and ymin <= g["pose"]["y"] <= ymax
    for p in doc["paths"]:
        assert p["start"] in gates and (p["end"] == "goal" or p["end"] in gates)
        assert p["traversals"] >= 1 and all(len(row) == 3 for row in p["poses"])
    for w in gates:  # each gateway belongs to exactly one place
        assert sum(w in q["states"] for q in doc["places"]) == 1, w
    assert client.get(f"/api/runs/{rid}/demo/places").json() == doc  # kept, not rebuilt
    for other in ("explore", "options"):
        bad = client.get(f"/api/runs/{runs[other]}/demo/places")
        assert bad.status_code == 409 and "A1 or A1-oracle Navigate run" in bad.json()["message"]


# -- bad input --------------------------------------------------------------------------------


def _loc_msg(r) -> tuple[list, str]:
    d = r.json()
    return d["detail"][0]["loc"], d["message"]


def test_bad_input_names_the_field_and_the_problem(client, runs):
    ex, walk = runs["explore"], runs["walk"]
    r = client.get("/api/runs/nope/demo")
    assert r.status_code == 404 and "no run" in r.json()["detail"]
    r = client.get(f"/api/runs/{walk}/demo/units")
    assert r.status_code == 409 and "Start an Explore run" in r.json()["detail"]
    r = client.get(f"/api/runs/{ex}/demo/activation", params={"unit": 9999})
    loc, msg = _loc_msg(r)
    assert r.status_code == 422 and loc == ["query", "unit"] and "no unit 9999" in msg
    r = client.get(f"/api/runs/{ex}/demo/activation", params={"unit": 5, "heading": "north"})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["query", "heading"]
    r = client.get(f"/api/runs/{ex}/demo/activation", params={"unit": 5, "step": 0.01})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["query", "step"]
    url = f"/api/runs/{ex}/demo/hill-climb"
    r = client.post(url, json={"x": 12.0, "y": 1.0})
    loc, msg = _loc_msg(r)
    assert r.status_code == 422 and loc == ["body", "x"] and "outside the map" in msg
    r = client.post(url, json={"x": 5.0, "y": -1.0})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["body", "y"]
    r = client.post(url, json={"x": 1.0, "y": 1.0})  # the T-Maze's solid lower-left block
    loc, msg = _loc_msg(r)
    assert r.status_code == 422 and loc == ["body", "x"] and "overlap a wall" in msg
    r = client.post(url, json={"x": 5.0, "y": 1.5, "method": "learned"})
    loc, msg = _loc_msg(r)
    assert r.status_code == 422 and loc == ["body", "method"] and "no learned hill-climbing" in msg
    r = client.post(url, json={"x": 5.0, "y": 1.5, "method": "gradient"})
    assert r.status_code == 422 and "method" in r.json()["message"]
    r = client.post(url, json={"x": 5.0, "y": 1.5, "unit": 9999})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["body", "unit"]
    op = runs["options"]
    learned = client.get(f"/api/runs/{op}/demo").json()["learned_hc"]
    other = next(
        u for u in client.get(f"/api/runs/{op}/demo/units").json()["ids"] if u not in learned
    )
    r = client.post(
        f"/api/runs/{op}/demo/hill-climb",
        json={"x": 5.0, "y": 1.5, "unit": other, "method": "learned"},
    )
    loc, msg = _loc_msg(r)
    assert (
        r.status_code == 422
        and loc == ["body", "unit"]
        and f"no learned HC option for unit {other}" in msg
    )
    r = client.post(f"/api/runs/{ex}/demo/tf", json={"x": 5.0, "y": 1.5, "action": 4})
    assert r.status_code == 422 and "action" in r.json()["message"]
    r = client.post(f"/api/runs/{ex}/demo/policy/reset", json={})
    assert r.status_code == 409 and "Navigate run" in r.json()["detail"]
    r = client.post(f"/api/runs/{runs['navigate']}/demo/policy/step", json={"session": "x"})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["body", "session"]
