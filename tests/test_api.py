"""The lab's REST API, in process (TestClient), with real spawned worker processes.

One app (and run manager) for the whole module: every endpoint, good and bad input, and the
control semantics (pause freezes the step count, step adds exactly one, stop is final).
"""

from __future__ import annotations

import csv
import io
import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from soda_lab.app import create_app

from soda.sim.mapio import load_map

SNAPSHOT_KEYS = {
    "run_id",
    "kind",
    "map",
    "steps",
    "episodes",
    "pose",
    "ranges",
    "stall",
    "winner",
    "top_n",
    "gng",
    "curves",
    "option",
    "dstates",
}


class FakeScene:
    """Records what the app's scene feeder hands to a scene."""

    def __init__(self) -> None:
        self.maps: list[str] = []
        self.snapshots: list[dict] = []
        self.prototypes: list[tuple] = []
        self.on_control = None
        self._lock = threading.Lock()

    def set_map(self, grid) -> None:
        with self._lock:
            self.maps.append(grid.name)

    def update(self, snapshot: dict) -> None:
        with self._lock:
            self.snapshots.append(snapshot)

    def set_prototypes(self, weights, ids, run_id=None) -> None:
        with self._lock:
            self.prototypes.append((np.asarray(weights).shape, list(ids)))


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    data = tmp_path_factory.mktemp("lab")
    scene = FakeScene()
    app = create_app(data, scene=scene, checkpoint_every_s=0.5)
    pids: set[int] = set()
    with TestClient(app) as client:
        client.data = data  # type: ignore[attr-defined]
        client.scene = scene  # type: ignore[attr-defined]
        client.pids = pids  # type: ignore[attr-defined]
        client.manager = app.state.manager  # type: ignore[attr-defined]
        yield client
        pids.update(app.state.manager.live_pids())
    # The lifespan's shutdown stopped every worker: none may outlive the app.
    assert app.state.manager.live_pids() == []
    for pid in pids:
        assert not _alive(pid), f"worker {pid} outlived the app"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_for(client, run_id: str, pred, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        row = client.get(f"/api/runs/{run_id}").json()
        client.pids.update(client.manager.live_pids())
        if pred(row):
            return row
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting; last row {row}")
        time.sleep(0.05)


def create(client, **body) -> str:
    body.setdefault("map", "tmaze")
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def ended(row: dict) -> bool:
    return row["status"] in ("finished", "failed", "stopped", "interrupted")


def png_bytes(cells: np.ndarray) -> bytes:
    """A map image: 1 = wall (black), 0 = free (white); row 0 at the top."""
    buf = io.BytesIO()
    Image.fromarray(np.where(cells == 1, 0, 254).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def box_map(rows: int = 40, cols: int = 60) -> np.ndarray:
    cells = np.zeros((rows, cols), np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = 1
    return cells


@pytest.fixture(scope="module")
def finished_run(lab) -> str:
    run_id = create(
        lab,
        kind="explore",
        seed=3,
        params={"steps": 3000, "history_every": 1000, "figures": False},
    )
    row = wait_for(lab, run_id, ended)
    assert row["status"] == "finished", row
    return run_id


# -- health, kinds -------------------------------------------------------------------------


def test_health(lab):
    r = lab.get("/api/health")
    assert r.status_code == 200
    doc = r.json()
    assert doc["status"] == "ok" and doc["version"].startswith("0.") and doc["runs_active"] >= 0


def test_kinds_give_the_thesis_defaults(lab):
    kinds = {k["kind"]: k for k in lab.get("/api/kinds").json()["kinds"]}
    assert set(kinds) == {"explore", "walk", "options", "navigate", "a2", "experiment"}
    d = kinds["explore"]["defaults"]
    assert d["steps"] == 500_000 and d["gng"]["lambda_"] == 2000 and d["gng"]["a_max"] == 100
    assert kinds["explore"]["params_schema"]["properties"]["steps"]["maximum"] == 100_000_000


def test_openapi_lists_the_api(lab):
    paths = lab.get("/openapi.json").json()["paths"]
    for p in ("/api/health", "/api/maps", "/api/runs", "/api/runs/{run_id}/events"):
        assert p in paths


# -- maps ----------------------------------------------------------------------------------


def test_map_list_and_detail(lab):
    maps = {m["name"]: m for m in lab.get("/api/maps").json()["maps"]}
    t = maps["tmaze"]
    assert (
        t["builtin"] and t["width_m"] == pytest.approx(10.0) and t["height_m"] == pytest.approx(6.0)
    )
    assert "top_left" in t["targets"] and len(t["starts"]["top_left"]) == 3
    assert t["tasks"][0] == ["top_left", "top_right"] and len(t["tasks"]) == 6  # Fig. 6.1
    doc = lab.get("/api/maps/tmaze").json()
    g = doc["grid"]
    rle = np.array(g["rle"]).reshape(-1, 2)
    cells = np.repeat(rle[:, 0], rle[:, 1]).reshape(g["rows"], g["cols"])
    assert np.array_equal(cells, load_map("tmaze").cells)
    png = lab.get("/api/maps/tmaze/image")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert Image.open(io.BytesIO(png.content)).size == (g["cols"], g["rows"])
    assert lab.get("/api/maps/nowhere").status_code == 404
    assert lab.get("/api/maps/nowhere/image").status_code == 404


def _maps_folder_files(lab) -> set[str]:
    return {p.name for p in (Path(lab.data) / "maps").iterdir()}


def test_map_upload_image_and_resolution(lab):
    r = lab.post(
        "/api/maps",
        data={"name": "box", "resolution": "0.05"},
        files={"image": ("box.png", png_bytes(box_map()), "image/png")},
    )
    assert r.status_code == 201, r.text
    assert r.json()["width_m"] == pytest.approx(3.0) and not r.json()["builtin"]
    assert "box" in [m["name"] for m in lab.get("/api/maps").json()["maps"]]
    assert lab.get("/api/maps/box").json()["grid"]["rows"] == 40
    # Same name again: refused unless overwrite.
    again = {"image": ("box.png", png_bytes(box_map()), "image/png")}
    assert (
        lab.post("/api/maps", data={"name": "box", "resolution": "0.05"}, files=again).status_code
        == 409
    )
    r = lab.post(
        "/api/maps", data={"name": "box", "resolution": "0.1", "overwrite": "true"}, files=again
    )
    assert r.status_code == 201 and r.json()["width_m"] == pytest.approx(6.0)
    assert lab.delete("/api/maps/box").status_code == 204
    assert lab.get("/api/maps/box").status_code == 404
    assert lab.delete("/api/maps/box").status_code == 404
    assert not any(n.startswith("box") for n in _maps_folder_files(lab))


def test_map_upload_ros_yaml(lab):
    yaml_text = (
        "image: ../../elsewhere/room.pgm\nresolution: 0.1\norigin: [-1.0, -2.0, 0.0]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
        "soda:\n  targets:\n    door: [1.0, 1.0]\n"
    )
    r = lab.post(
        "/api/maps",
        files={
            "yaml": ("room.yaml", yaml_text.encode(), "application/x-yaml"),
            "image": ("room.pgm", png_bytes(box_map(30, 30)), "image/png"),
        },
    )
    assert r.status_code == 201, r.text
    doc = r.json()
    assert doc["name"] == "room" and doc["origin"] == [-1.0, -2.0]
    assert doc["targets"] == {"door": [1.0, 1.0]}
    assert {"room.yaml", "room.pgm"} <= _maps_folder_files(lab)
    assert lab.delete("/api/maps/room").status_code == 204


def test_map_upload_bad_input(lab):
    before = _maps_folder_files(lab)
    img = {"image": ("x.png", png_bytes(box_map()), "image/png")}
    for name in ("../x", "a/b", "", "a b", ".hidden", "x" * 65):
        r = lab.post("/api/maps", data={"name": name, "resolution": "0.05"}, files=img)
        assert r.status_code == 422, (name, r.text)
        assert r.json()["detail"][0]["loc"] == ["body", "name"]
    # A built-in map is never overwritten, nor deleted.
    r = lab.post("/api/maps", data={"name": "tmaze", "resolution": "0.05"}, files=img)
    assert r.status_code == 409 and "built-in" in r.json()["detail"]
    assert lab.delete("/api/maps/tmaze").status_code == 403
    # A bare image without its scale; a file that is not an image; a bad YAML.
    r = lab.post("/api/maps", data={"name": "x"}, files=img)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "resolution"]
    r = lab.post(
        "/api/maps",
        data={"name": "x", "resolution": "0.05"},
        files={"image": ("x.png", b"not a picture", "image/png")},
    )
    assert r.status_code == 422 and "not a readable" in r.json()["message"]
    bad_yaml = {"yaml": ("x.yaml", b"image: x.png\nresolution: -1\n", "text/plain"), **img}
    r = lab.post("/api/maps", data={"name": "x"}, files=bad_yaml)
    assert r.status_code == 422 and "'resolution' must be a positive number" in r.json()["message"]
    assert "/.upload-" not in r.json()["message"]  # no temporary paths in messages
    all_walls = {"image": ("w.png", png_bytes(np.ones((20, 20), np.uint8)), "image/png")}
    r = lab.post("/api/maps", data={"name": "walls", "resolution": "0.05"}, files=all_walls)
    assert r.status_code == 422 and "no free space" in r.json()["message"]
    # Oversized: 413 before anything is parsed.
    big = {"image": ("big.png", b"\0" * (20 * 1024 * 1024 + 1), "image/png")}
    r = lab.post("/api/maps", data={"name": "big", "resolution": "0.05"}, files=big)
    assert r.status_code == 413 and "20 MB" in r.json()["detail"]
    # Nothing half-written is left behind.
    assert _maps_folder_files(lab) == before


# -- runs: create and validation -----------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"kind": "explore", "map": "nowhere"}, ["body", "map"], "unknown map 'nowhere'"),
        (
            {"kind": "teleport"},
            ["body", "kind"],
            "the kinds are a2, experiment, explore, navigate, options, walk",
        ),
        ({"map": "tmaze"}, ["body", "kind"], "experiment, explore, navigate, options, walk"),
        (
            {"kind": "explore", "params": {"steps": 0}},
            ["body", "params", "steps"],
            "greater than or equal to 2",
        ),
        (
            {"kind": "explore", "params": {"steps": 10**9}},
            ["body", "params", "steps"],
            "less than or equal",
        ),
        (
            {"kind": "explore", "params": {"gng": {"alpha": 2}}},
            ["body", "params", "gng", "alpha"],
            "less than or equal to 1",
        ),
        (
            {"kind": "explore", "params": {"nonsense": 1}},
            ["body", "params", "nonsense"],
            "Extra inputs",
        ),
        ({"kind": "walk", "seed": -1}, ["body", "seed"], "greater than or equal to 0"),
        ({"kind": "walk", "speed": "x2"}, ["body", "speed"], "'x1', 'x10' or 'max'"),
    ],
)
def test_create_run_bad_input(lab, body, field, words):
    r = lab.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    doc = r.json()
    assert doc["detail"][0]["loc"] == field
    assert words in doc["message"] and ".".join(field[1:]) in doc["message"]


def test_create_run_malformed_json(lab):
    r = lab.post(
        "/api/runs", content=b'{"kind": "explore",', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and "not valid JSON" in r.json()["message"]
    n = len(lab.get("/api/runs").json()["runs"])
    r = lab.post("/api/runs", content=b"[1, 2]", headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert len(lab.get("/api/runs").json()["runs"]) == n  # nothing half-created


# -- runs: a finished explore run ------------------------------------------------------------


def test_explore_run_finishes_with_its_artifacts(lab, finished_run):
    row = lab.get(f"/api/runs/{finished_run}").json()
    p = row["progress"]
    assert p["steps"] == 3000 and p["total"] == 3000 and p["episodes"] == 0 and p["units"] >= 2
    assert row["kind"] == "explore" and row["seed"] == 3 and row["config"]["steps"] == 3000
    assert row["config"]["gng"]["lambda_"] == 2000  # defaults filled in
    assert row["code_version"].startswith("0.") and row["error"] is None
    assert finished_run in [r["id"] for r in lab.get("/api/runs").json()["runs"]]

    m = lab.get(f"/api/runs/{finished_run}/metrics").json()
    units = m["series"]["units"]
    assert units["step"] == [1000, 2000, 3000] and units["value"][-1] == p["units"]
    assert "quantisation_error" in m["definitions"]
    assert lab.get(f"/api/runs/{finished_run}/metrics?key=edges").json()["series"].keys() == {
        "edges"
    }
    r = lab.get(f"/api/runs/{finished_run}/metrics?format=csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert {"step", "episode", "key", "value"} == set(rows[0]) and len(rows) == 21
    assert lab.get(f"/api/runs/{finished_run}/metrics?format=xml").status_code == 422

    names = {a["name"] for a in lab.get(f"/api/runs/{finished_run}/artifacts").json()["artifacts"]}
    assert {"config.json", "gng.npz", "gng.json", "explore.json", "metrics.csv"} <= names
    gng = lab.get(f"/api/runs/{finished_run}/artifacts/gng.json")
    assert gng.status_code == 200 and json.loads(gng.content)["steps"] == 3000
    summary = json.loads(lab.get(f"/api/runs/{finished_run}/artifacts/explore.json").content)
    assert summary["status"] == "finished" and summary["coverage_error"] > 0
    for bad in ("nothing.txt", "..%2F..%2Flab.sqlite", "..%2Fruns", ".hidden", "checkpoints"):
        assert lab.get(f"/api/runs/{finished_run}/artifacts/{bad}").status_code == 404, bad


def test_actions_on_a_finished_run_are_conflicts(lab, finished_run):
    for action in ("pause", "resume", "step", "stop"):
        r = lab.post(f"/api/runs/{finished_run}/{action}")
        assert r.status_code == 409 and "finished" in r.json()["detail"], action
    r = lab.post(f"/api/runs/{finished_run}/speed", json={"speed": "x1"})
    assert r.status_code == 409


def test_actions_on_a_missing_run_are_404(lab):
    for action in ("pause", "resume", "step", "stop"):
        assert lab.post(f"/api/runs/0123456789ab/{action}").status_code == 404
    assert lab.post("/api/runs/nope/speed", json={"speed": "max"}).status_code == 404
    for path in ("", "/metrics", "/artifacts", "/artifacts/gng.npz", "/events"):
        r = lab.get(f"/api/runs/nope{path}")
        assert r.status_code == 404 and "no run" in r.json()["detail"], path
    r = lab.post("/api/scene/watch", json={"run_id": "0123456789ab"})
    assert r.status_code == 404


# -- runs: controls ----------------------------------------------------------------------------


def test_pause_step_resume_speed_stop(lab):
    run_id = create(lab, kind="explore", params={"steps": 10_000_000, "figures": False})
    wait_for(lab, run_id, lambda r: r["status"] == "running" and r["progress"]["steps"] > 500)
    r = lab.post(f"/api/runs/{run_id}/pause")
    assert r.status_code == 200 and r.json()["status"] == "paused"
    steps = r.json()["progress"]["steps"]
    assert r.json()["progress"]["checkpoint_step"] == steps  # pause writes a checkpoint
    time.sleep(0.4)
    row = lab.get(f"/api/runs/{run_id}").json()
    assert row["status"] == "paused" and row["progress"]["steps"] == steps
    assert lab.post(f"/api/runs/{run_id}/pause").json()["progress"]["steps"] == steps
    for k in (1, 2, 3):
        r = lab.post(f"/api/runs/{run_id}/step")
        assert r.status_code == 200 and r.json()["progress"]["steps"] == steps + k
    time.sleep(0.2)
    assert lab.get(f"/api/runs/{run_id}").json()["progress"]["steps"] == steps + 3

    # Real time: 10 primitive steps a second.
    r = lab.post(f"/api/runs/{run_id}/speed", json={"speed": "x1"})
    assert r.status_code == 200
    assert lab.get(f"/api/runs/{run_id}").json()["speed"] == "x1"
    r = lab.post(f"/api/runs/{run_id}/resume")
    assert r.status_code == 200 and r.json()["status"] == "running"
    t0, s0 = time.monotonic(), r.json()["progress"]["steps"]
    time.sleep(1.5)
    r = lab.post(f"/api/runs/{run_id}/pause")
    rate = (r.json()["progress"]["steps"] - s0) / (time.monotonic() - t0)
    assert 5 <= rate <= 13, rate
    r = lab.post(f"/api/runs/{run_id}/step")
    assert r.status_code == 200
    r = lab.post(f"/api/runs/{run_id}/speed", json={"speed": "max"})
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    r = lab.post(f"/api/runs/{run_id}/step")
    assert r.status_code == 409 and "paused" in r.json()["detail"]

    r = lab.post(f"/api/runs/{run_id}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    row = lab.get(f"/api/runs/{run_id}").json()
    assert row["status"] == "stopped" and row["pid"] is None
    assert row["progress"]["checkpoint_step"] == row["progress"]["steps"]
    names = {a["name"] for a in lab.get(f"/api/runs/{run_id}/artifacts").json()["artifacts"]}
    assert {"gng.npz", "explore.json"} <= names  # the network as it stood
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 409


def test_start_paused_and_step_from_zero(lab):
    run_id = create(lab, kind="explore", paused=True, params={"steps": 5000, "figures": False})
    row = wait_for(lab, run_id, lambda r: r["status"] == "paused")
    assert row["progress"]["steps"] == 0
    r = lab.post(f"/api/runs/{run_id}/step").json()["progress"]
    assert r["steps"] == 1 and r["units"] == 0  # the first two scans start the GNG
    r = lab.post(f"/api/runs/{run_id}/step").json()["progress"]
    assert r["steps"] == 2 and r["units"] == 2
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    row = wait_for(lab, run_id, ended)
    assert row["status"] == "finished" and row["progress"]["steps"] == 5000


def test_walk_run_events_and_scene(lab):
    run_id = create(lab, kind="walk", speed="max", params={"steps": 20_000, "figures": False})
    events: list[tuple[str, dict]] = []
    with lab.stream("GET", f"/api/runs/{run_id}/events") as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        kind = None
        for line in r.iter_lines():
            if line.startswith("event: "):
                kind = line[7:]
            elif line.startswith("data: "):
                events.append((kind, json.loads(line[6:])))
    statuses = [d["status"] for k, d in events if k == "status"]
    assert statuses[-1] == "finished" and "running" in statuses
    assert any(k == "progress" for k, _ in events)
    row = lab.get(f"/api/runs/{run_id}").json()
    assert row["progress"]["steps"] == 20_000 and row["progress"]["stalls"] >= 0
    m = lab.get(f"/api/runs/{run_id}/metrics").json()["series"]
    assert m["stall_fraction"]["step"][-1] == 20_000

    # The scene got this run's map and snapshots in the contract's shape.
    scene = lab.scene
    mine = [s for s in scene.snapshots if s["run_id"] == run_id]
    assert mine and "tmaze" in scene.maps
    snap = mine[-1]
    assert set(snap) == SNAPSHOT_KEYS
    assert snap["kind"] == "walk" and len(snap["ranges"]) == 180 and len(snap["pose"]) == 3
    assert snap["gng"] is None and snap["winner"] is None and snap["dstates"] == []
    assert lab.get("/api/scene").json()["scene"] is True


def test_explore_run_snapshots_carry_the_gng_and_prototypes(lab):
    # Self-contained (it used to read the snapshots other tests' runs left behind, which
    # failed whenever pytest-xdist ran it first on its worker).
    scene = lab.scene
    prototypes_before = len(scene.prototypes)
    run_id = create(lab, kind="explore", speed="max", params={"steps": 5_000_000, "figures": False})
    deadline = time.monotonic() + 90
    mine: list[dict] = []
    while time.monotonic() < deadline:
        mine = [s for s in scene.snapshots if s["run_id"] == run_id and s["gng"]]
        if mine and len(scene.prototypes) > prototypes_before:
            break
        time.sleep(0.2)
    lab.post(f"/api/runs/{run_id}/stop")
    assert mine and set(mine[-1]) == SNAPSHOT_KEYS and mine[-1]["kind"] == "explore"
    assert mine[-1]["winner"] == mine[-1]["top_n"][0]
    assert len(scene.prototypes) > prototypes_before and scene.prototypes[-1][0][1] == 180


def test_scene_watch_switches_the_map(lab):
    r = lab.post(
        "/api/maps",
        data={"name": "pen", "resolution": "0.05"},
        files={"image": ("pen.png", png_bytes(box_map()), "image/png")},
    )
    assert r.status_code == 201
    a = create(
        lab, kind="walk", map="pen", speed="x10", params={"steps": 100_000, "figures": False}
    )
    wait_for(lab, a, lambda r: r["status"] == "running" and r["progress"]["steps"] > 0)
    deadline = time.monotonic() + 10
    while "pen" not in lab.scene.maps and time.monotonic() < deadline:
        time.sleep(0.05)
    assert lab.scene.maps[-1] == "pen"
    # A map in use cannot be deleted.
    r = lab.delete("/api/maps/pen")
    assert r.status_code == 409 and a in r.json()["detail"]
    r = lab.post("/api/scene/watch", json={"run_id": a}).json()
    assert r["run_id"] == a and r["scene"] is True and r["snapshots_fed"] > 0
    assert lab.post("/api/scene/watch", json={"run_id": "../etc"}).status_code == 422
    assert lab.post(f"/api/runs/{a}/stop").json()["status"] == "stopped"
    assert lab.delete("/api/maps/pen").status_code == 204


def test_pending_queue_when_all_slots_are_busy(lab):
    slots = lab.manager.max_concurrent
    held = [
        create(lab, kind="walk", paused=True, params={"steps": 1000, "figures": False})
        for _ in range(slots)
    ]
    for run_id in held:
        wait_for(lab, run_id, lambda r: r["status"] == "paused")
    extra = create(lab, kind="walk", speed="max", params={"steps": 1000, "figures": False})
    time.sleep(0.3)
    row = lab.get(f"/api/runs/{extra}").json()
    assert row["status"] == "queued"
    assert lab.post(f"/api/runs/{extra}/pause").status_code == 409  # not started yet
    assert lab.post(f"/api/runs/{extra}/speed", json={"speed": "max"}).status_code == 200
    assert lab.get("/api/health").json()["runs_active"] >= slots + 1
    # A queued run can be stopped before it ever starts.
    never = create(lab, kind="walk", params={"steps": 10})
    assert lab.post(f"/api/runs/{never}/stop").json()["status"] == "stopped"
    assert lab.post(f"/api/runs/{held[0]}/stop").json()["status"] == "stopped"
    row = wait_for(lab, extra, ended)
    assert row["status"] == "finished"
    assert lab.get(f"/api/runs/{never}").json()["status"] == "stopped"
    for run_id in held[1:]:
        assert lab.post(f"/api/runs/{run_id}/stop").status_code == 200


# -- access token ------------------------------------------------------------------------------


def test_token_required_when_configured(tmp_path):
    app = create_app(tmp_path, token="s3cret", scene=False)
    with TestClient(app) as c:
        assert c.get("/api/health").status_code == 401
        assert c.get("/api/health", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get("/api/runs?token=wrong").status_code == 401
        assert c.get("/openapi.json").status_code == 401
        ok = c.get("/api/health", headers={"Authorization": "Bearer s3cret"})
        assert ok.status_code == 200 and "set-cookie" not in ok.headers
        r = c.get("/api/health?token=s3cret")
        assert r.status_code == 200 and "soda_token=s3cret" in r.headers["set-cookie"]
        assert "HttpOnly" in r.headers["set-cookie"]
        # The cookie alone now lets the page (and its event streams) in.
        assert c.get("/api/maps").status_code == 200
        c.cookies.clear()
        assert c.get("/api/maps").status_code == 401
        assert c.post("/api/runs", json={"kind": "walk"}).status_code == 401
    assert os.path.exists(tmp_path / "lab.sqlite")
