"""The map editor's endpoints (``soda_lab.api.editor``) in process (TestClient).

Save (201 new, 200 replaced keeping a version), never over a built-in (403), ask before
replacing (409), refuse bad content with 422 naming the field, validate without saving, the
laser preview equal to the simulator's own scan, the download loading back to the same
cells, imports (ROS, Stage, plain image) parsed for editing, and a saved map usable at once
by a run.
"""

from __future__ import annotations

import io
import math
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image
from soda_lab.app import create_app

from soda.sim.grid import OCCUPIED, OccupancyGrid
from soda.sim.mapio import load_map
from soda.sim.world import BatchWorld

RES = 0.05


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    data = tmp_path_factory.mktemp("editor-lab")
    app = create_app(data, scene=False, checkpoint_every_s=60)
    with TestClient(app) as client:
        client.data = data  # type: ignore[attr-defined]
        yield client
    assert app.state.manager.live_pids() == []


def room_cells(rows: int = 60, cols: int = 80) -> np.ndarray:
    """A 4 x 3 m walled room with a wall at x = 2 m from y = 0 to 1.5 m."""
    cells = np.zeros((rows, cols), np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = OCCUPIED
    cells[:30, 40] = OCCUPIED
    return cells


def rle(cells: np.ndarray) -> dict:
    flat = cells.ravel()
    starts = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1])
    counts = np.diff(np.concatenate([starts, [flat.size]]))
    code = np.empty(2 * starts.size, dtype=np.int64)
    code[0::2], code[1::2] = flat[starts], counts
    return {"encoding": "rle", "rows": cells.shape[0], "cols": cells.shape[1], "rle": code.tolist()}


def draft(cells: np.ndarray | None = None, **extra) -> dict:
    cells = room_cells() if cells is None else cells
    body = {
        "grid": rle(cells),
        "resolution": RES,
        "origin": [0.0, 0.0],
        "starts": {"a": [1.0, 2.0, 0.0]},
        "targets": {"b": [3.0, 2.0]},
        "tasks": [["a", "b"]],
        "description": "a test room",
    }
    body.update(extra)
    return body


def cells_of(doc: dict) -> np.ndarray:
    g = doc["grid"]
    code = np.asarray(g["rle"]).reshape(-1, 2)
    return np.repeat(code[:, 0], code[:, 1]).reshape(g["rows"], g["cols"])


def png(cells: np.ndarray) -> bytes:
    """Cells (row 0 at the bottom) as a black-on-white PNG (row 0 at the top)."""
    buf = io.BytesIO()
    Image.fromarray(np.where(cells[::-1] == OCCUPIED, 0, 254).astype(np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def folder(lab) -> Path:
    return Path(lab.data) / "maps"


# -- save ------------------------------------------------------------------------------------


def test_save_a_new_map_lists_it_and_gives_back_the_same_cells(lab):
    r = lab.put("/api/maps/room1", json=draft())
    assert r.status_code == 201, r.text
    doc = r.json()
    assert doc["name"] == "room1" and not doc["builtin"] and doc["previous_version"] is None
    assert doc["starts"] == {"a": [1.0, 2.0, 0.0]} and doc["targets"] == {"b": [3.0, 2.0]}
    assert doc["warnings"] == []
    assert "room1" in [m["name"] for m in lab.get("/api/maps").json()["maps"]]
    got = lab.get("/api/maps/room1").json()
    assert np.array_equal(cells_of(got), room_cells())
    assert got["meta"]["tasks"] == [["a", "b"]] and got["description"] == "a test room"
    assert (folder(lab) / "room1.yaml").is_file() and (folder(lab) / "room1.pgm").is_file()


def test_a_builtin_map_is_never_replaced(lab):
    before = (Path(load_map("tmaze").meta["source"])).read_bytes()
    r = lab.put("/api/maps/tmaze", json=draft(overwrite=True))
    assert r.status_code == 403 and "built-in" in r.json()["detail"]
    assert Path(load_map("tmaze").meta["source"]).read_bytes() == before
    v = lab.post("/api/maps/validate", json={**draft(), "name": "tmaze"}).json()
    assert not v["ok"] and v["problems"][0]["loc"] == ["body", "name"]


def test_overwrite_asks_first_and_keeps_the_previous_version(lab):
    assert lab.put("/api/maps/room2", json=draft()).status_code == 201
    changed = room_cells()
    changed[50, 60:75] = OCCUPIED
    r = lab.put("/api/maps/room2", json=draft(changed))
    assert r.status_code == 409 and "confirm" in r.json()["detail"]
    assert np.array_equal(cells_of(lab.get("/api/maps/room2").json()), room_cells())
    r = lab.put("/api/maps/room2", json=draft(changed, overwrite=True))
    assert r.status_code == 200 and r.json()["previous_version"] == 1
    assert np.array_equal(cells_of(lab.get("/api/maps/room2").json()), changed)
    versions = lab.get("/api/maps/room2/versions").json()["versions"]
    assert [v["version"] for v in versions] == [1]
    # The kept version holds the old cells.
    old = lab.get(versions[0]["download"])
    assert old.status_code == 200
    assert np.array_equal(_load_zip(old.content, "room2-v1").cells, room_cells())
    # Kept versions are not maps of their own.
    assert not any(m["name"].startswith("room2.") for m in lab.get("/api/maps").json()["maps"])


def test_a_bad_save_leaves_the_old_map_untouched(lab):
    assert lab.put("/api/maps/room3", json=draft()).status_code == 201
    files = {p.name: p.read_bytes() for p in folder(lab).glob("room3.*")}
    bad = draft(starts={"a": [2.02, 0.5, 0.0]}, overwrite=True)
    r = lab.put("/api/maps/room3", json=bad)
    assert r.status_code == 422
    assert {p.name: p.read_bytes() for p in folder(lab).glob("room3.*")} == files
    assert lab.get("/api/maps/room3/versions").json()["versions"] == []


# -- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("body", "loc", "words"),
    [
        (
            draft(starts={"a": [2.02, 0.5, 0.0]}),
            ["body", "starts", "a"],
            "start 'a' at (2.02, 0.50) is inside a wall",
        ),
        (draft(starts={"a": [1.9, 0.5, 0.0]}), ["body", "starts", "a"], "too close to a wall"),
        (draft(targets={"b": [2.02, 1.0]}), ["body", "targets", "b"], "inside a wall"),
        (
            draft(np.full((20, 20), OCCUPIED, np.uint8), starts={}, targets={}, tasks=[]),
            ["body", "grid"],
            "no free space",
        ),
        (draft(tasks=[["a", "nowhere"]]), ["body", "tasks", 0], "not a target"),
        (draft(robot_radius_m=2.0), ["body", "grid"], "fits nowhere"),
    ],
)
def test_bad_content_is_refused_naming_the_field(lab, body, loc, words):
    r = lab.put("/api/maps/badmap", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert loc in [d["loc"] for d in detail], detail
    assert words in " ".join(d["msg"] for d in detail)
    assert words in r.json()["message"]
    assert not (folder(lab) / "badmap.yaml").exists()
    # The same problem, without saving.
    v = lab.post("/api/maps/validate", json=body).json()
    assert not v["ok"] and loc in [p["loc"] for p in v["problems"]]


def test_too_big_is_refused_before_decoding(lab):
    body = draft()
    body["grid"] = {"encoding": "rle", "rows": 5000, "cols": 10, "rle": [0, 50000]}
    r = lab.put("/api/maps/huge", json=body)
    assert r.status_code == 422
    d = r.json()["detail"][0]
    assert (
        d["loc"] == ["body", "grid", "rows"] and "at most 4000 cells and 200 m a side" in d["msg"]
    )
    body["grid"] = {"encoding": "rle", "rows": 3000, "cols": 10, "rle": [0, 30000]}
    body["resolution"] = 0.1  # 300 m
    r = lab.put("/api/maps/huge", json=body)
    assert r.status_code == 422 and "300 m" in r.json()["message"]


@pytest.mark.parametrize(
    ("grid", "loc", "words"),
    [
        (
            {"encoding": "rle", "rows": 60, "cols": 80, "rle": [0, 10]},
            ["body", "grid", "rle"],
            "covers 10 cells",
        ),
        ({"encoding": "rle", "rows": 60, "cols": 80, "rle": [0]}, ["body", "grid", "rle"], "pairs"),
        (
            {"encoding": "rle", "rows": 60, "cols": 80, "rle": [7, 4800]},
            ["body", "grid", "rle"],
            "0 (free)",
        ),
        (
            {"encoding": "rle", "rows": 60, "cols": 80, "rle": [0, -4800]},
            ["body", "grid", "rle"],
            "positive",
        ),
        (
            {"encoding": "base64", "rows": 2, "cols": 2, "data": "!!"},
            ["body", "grid", "data"],
            "base64",
        ),
        (
            {"encoding": "base64", "rows": 60, "cols": 80, "data": "AAAA"},
            ["body", "grid", "data"],
            "holds 3 cells",
        ),
    ],
)
def test_malformed_grids_are_refused(lab, grid, loc, words):
    r = lab.put("/api/maps/malformed", json={**draft(), "grid": grid})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == loc and words in d["msg"], d


def test_malformed_bodies_and_names_are_refused(lab):
    r = lab.put("/api/maps/x", json={"resolution": RES})
    assert r.status_code == 422 and ["body", "grid"] in [d["loc"] for d in r.json()["detail"]]
    r = lab.put("/api/maps/x", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = lab.put("/api/maps/x", json={**draft(), "starts": {"a": [1.0, 2.0]}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:3] == ["body", "starts", "a"]
    r = lab.put("/api/maps/x", json={**draft(), "surprise": 1})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "surprise"]
    for name in ("a b", ".hidden", "x" * 65, "a.b"):
        r = lab.put(f"/api/maps/{name}", json=draft())
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "name"], name


def test_base64_cells_are_accepted(lab):
    import base64

    cells = room_cells()
    grid = {
        "encoding": "base64",
        "rows": 60,
        "cols": 80,
        "data": base64.b64encode(cells.tobytes()).decode(),
    }
    r = lab.put("/api/maps/room-b64", json={**draft(), "grid": grid})
    assert r.status_code == 201, r.text
    assert np.array_equal(cells_of(lab.get("/api/maps/room-b64").json()), cells)


def test_validate_reports_warnings_and_saves_nothing(lab):
    v = lab.post(
        "/api/maps/validate", json={**draft(starts={}, targets={}, tasks=[]), "name": "fresh"}
    )
    assert v.status_code == 200
    doc = v.json()
    assert doc["ok"] and [p["loc"] for p in doc["problems"]] == [["body", "starts"]]
    assert doc["problems"][0]["severity"] == "warning"
    assert not (folder(lab) / "fresh.yaml").exists()


# -- scan ------------------------------------------------------------------------------------


def test_scan_matches_the_simulators_laser(lab):
    cells = room_cells()
    grid = OccupancyGrid(cells, RES)
    world = BatchWorld(grid, laser_noise=False, motor_noise=False)
    for pose in ([1.0, 0.7, 0.0], [3.1, 2.2, 135.0], [1.7, 1.0, -90.0]):
        r = lab.post("/api/maps/scan", json={"grid": rle(cells), "resolution": RES, "pose": pose})
        assert r.status_code == 200, r.text
        doc = r.json()
        expected = world.scan_at((pose[0], pose[1], math.radians(pose[2])))
        np.testing.assert_allclose(doc["ranges"], expected, atol=1e-5)
        assert len(doc["angles"]) == 180 and doc["max_range"] == 8.0
        assert doc["angles"][0] == pytest.approx(math.radians(pose[2]) - math.pi / 2, abs=1e-5)
        assert doc["fits"] is True
    # Facing the wall stub's face at x = 2 m from x = 1 m: 1 m straight ahead (beam 89/90).
    r = lab.post(
        "/api/maps/scan", json={"grid": rle(cells), "resolution": RES, "pose": [1.0, 0.7, 0.0]}
    )
    assert r.json()["ranges"][90] == pytest.approx(1.0, abs=1e-3)
    assert r.json()["clearance_m"] == pytest.approx(0.65)  # to the border wall's top (y = 0.05)


def test_scan_takes_the_apis_one_pose_and_answers_it(lab):
    """``pose`` is the API's Pose object (a row [x, y, theta_deg] is the same pose), and the
    answer's ``pose`` is that object, as every other single pose of the API."""
    as_object = lab.post(
        "/api/maps/scan", json={"map": "tmaze", "pose": {"x": 5.0, "y": 5.0, "theta_deg": 270.0}}
    )
    as_row = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": [5.0, 5.0, 270.0]})
    assert as_object.status_code == as_row.status_code == 200
    assert as_object.json() == as_row.json()
    assert as_object.json()["pose"] == {"x": 5.0, "y": 5.0, "theta_deg": 270.0}
    bad = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": {"x": 5.0}})
    assert bad.status_code == 422 and "pose" in bad.json()["detail"][0]["loc"]
    schema = lab.get("/openapi.json").json()["components"]["schemas"]
    assert set(schema["Pose"]["properties"]) == {"x", "y", "theta_deg"}


def test_scan_on_a_saved_map_and_where_the_robot_does_not_fit(lab):
    r = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": [5.0, 5.0, 270.0]})
    assert r.status_code == 200 and r.json()["fits"]
    expected = BatchWorld(load_map("tmaze"), laser_noise=False).scan_at(
        (5.0, 5.0, math.radians(270))
    )
    np.testing.assert_allclose(r.json()["ranges"], expected, atol=1e-5)
    r = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": [1.0, 1.0, 0.0]})  # in the wall
    assert r.status_code == 200 and not r.json()["fits"] and "inside a wall" in r.json()["message"]
    r = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": [5.0, 5.7, 0.0]})  # 0.1 m off
    assert not r.json()["fits"] and "overlaps a wall" in r.json()["message"]
    r = lab.post("/api/maps/scan", json={"map": "tmaze", "pose": [50.0, 1.0, 0.0]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "pose"]
    r = lab.post("/api/maps/scan", json={"map": "nowhere", "pose": [1.0, 1.0, 0.0]})
    assert r.status_code == 404
    r = lab.post("/api/maps/scan", json={"pose": [1.0, 1.0, 0.0]})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "map"]


# -- download --------------------------------------------------------------------------------


def _load_zip(data: bytes, stem: str, tmp: Path | None = None) -> OccupancyGrid:
    import tempfile

    out = Path(tmp or tempfile.mkdtemp())
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert sorted(z.namelist()) == [f"{stem}.pgm", f"{stem}.yaml"]
        z.extractall(out)
    return load_map(out / f"{stem}.yaml")


def test_download_is_a_ros_map_that_loads_back(lab, tmp_path):
    assert lab.put("/api/maps/room-dl", json=draft()).status_code == 201
    r = lab.get("/api/maps/room-dl/download")
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    assert 'filename="room-dl.zip"' in r.headers["content-disposition"]
    grid = _load_zip(r.content, "room-dl", tmp_path)
    assert np.array_equal(grid.cells, room_cells())
    assert grid.resolution == RES and grid.meta["starts"] == {"a": [1.0, 2.0, 0.0]}
    # A built-in map downloads too; unknown maps and versions are 404.
    assert np.array_equal(
        _load_zip(lab.get("/api/maps/tmaze/download").content, "tmaze").cells,
        load_map("tmaze").cells,
    )
    assert lab.get("/api/maps/nowhere/download").status_code == 404
    assert lab.get("/api/maps/room-dl/download?version=7").status_code == 404
    assert lab.get("/api/maps/nowhere/versions").status_code == 404


# -- imports ---------------------------------------------------------------------------------


def test_parse_a_plain_image_a_ros_map_and_a_stage_world(lab):
    cells = room_cells()
    before = sorted(p.name for p in folder(lab).iterdir())
    # Plain image + resolution.
    r = lab.post(
        "/api/maps/parse",
        data={"resolution": str(RES)},
        files={"image": ("plan.png", png(cells), "image/png")},
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["name"] == "plan" and doc["cells"] == [80, 60]
    assert np.array_equal(cells_of(doc), cells)
    # Without the resolution: the field is named.
    r = lab.post("/api/maps/parse", files={"image": ("plan.png", png(cells), "image/png")})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "resolution"]
    # ROS YAML + image: origin and the soda block come along.
    ros = b"image: anything.pgm\nresolution: 0.1\norigin: [-1.0, -2.0, 0.0]\nsoda:\n  targets:\n    door: [1.0, 1.0]\n"
    r = lab.post(
        "/api/maps/parse",
        files={
            "yaml": ("office.yaml", ros, "text/plain"),
            "image": ("office.pgm", png(cells), "image/png"),
        },
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["name"] == "office" and doc["origin"] == [-1.0, -2.0] and doc["resolution"] == 0.1
    assert doc["meta"]["targets"] == {"door": [1.0, 1.0]}
    # A Stage world whose floorplan bitmap is the uploaded image: stretched to its size.
    world = b'include "map.inc"\nfloorplan\n(\n  bitmap "bitmaps/lab.png"\n  size [8.0 6.0 0.5]\n  pose [4.0 3.0 0 0]\n)\n'
    r = lab.post(
        "/api/maps/parse",
        files={
            "world": ("lab.world", world, "text/plain"),
            "image": ("lab.png", png(cells), "image/png"),
        },
    )
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["name"] == "lab"
    assert doc["cells"][0] * doc["resolution"] == pytest.approx(8.0, abs=0.2)
    assert any("include" in n for n in doc["notes"])
    # A broken world names its field; nothing is ever saved by a parse.
    r = lab.post(
        "/api/maps/parse",
        files={
            "world": ("x.world", b"nothing here", "text/plain"),
            "image": ("x.png", png(cells), "image/png"),
        },
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "world"]
    assert sorted(p.name for p in folder(lab).iterdir()) == before


# -- a saved map at work ---------------------------------------------------------------------


def test_a_saved_map_is_usable_by_a_run_at_once(lab):
    assert lab.put("/api/maps/room-run", json=draft()).status_code == 201
    r = lab.post(
        "/api/runs", json={"kind": "walk", "map": "room-run", "seed": 1, "params": {"steps": 200}}
    )
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        row = lab.get(f"/api/runs/{run_id}").json()
        if row["status"] in ("finished", "failed"):
            break
        time.sleep(0.2)
    assert row["status"] == "finished", row
    assert row["progress"]["steps"] == 200
    # A finished run does not hold its map; a live one does: no replacing it under the run.
    assert lab.put("/api/maps/room-run", json=draft(overwrite=True)).status_code == 200
    r = lab.post(
        "/api/runs",
        json={"kind": "walk", "map": "room-run", "paused": True, "params": {"steps": 10**6}},
    )
    live = r.json()["id"]
    r = lab.put("/api/maps/room-run", json=draft(overwrite=True))
    assert r.status_code == 409 and live in r.json()["detail"]
    lab.post(f"/api/runs/{live}/stop")
