"""Real-browser tests of what the live scene shows, on a real ``soda serve``.

- the freeze sequence: an A1 navigate run that finishes at speed ``max``, then two more
  runs; each later run's robot must appear (and move) in the viser client, whose panel
  names the run it shows, and the lab page's note says the same;
- the laser: a dozen frames of a running walk, read from the client's three.js state
  (``window.__viserMutable.nodeRefFromName["/laser"]``): every beam ends on a wall (within
  a cell or two) or at the laser's maximum range, and its origin is the robot's position.
  The frames are saved as screenshots (``test-artifacts/scene-laser-*.png``) to look at.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from browserkit import CHROMIUM, close_software_rendering_notice, shot
from test_lab_browser import _api, _viser_frame, _wait_moving

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")

# The /laser node's segments as the client holds them: [x0, y0, z0, x1, y1, z1] per beam.
LASER_JS = """() => {
  const m = window.__viserMutable;
  const n = m && m.nodeRefFromName && m.nodeRefFromName["/laser"];
  const r = m && m.nodeRefFromName && m.nodeRefFromName["/robot"];
  if (!n || !n.visible || !r || !r.visible) return null;
  let seg = null;
  n.traverse((o) => {
    const a = o.geometry && o.geometry.attributes && o.geometry.attributes.instanceStart;
    if (!seg && a) seg = Array.from(a.data.array);
  });
  return seg && { seg, robot: [r.position.x, r.position.y] };
}"""


def _post(url: str, path: str, body: dict) -> dict:
    import httpx

    r = httpx.post(url.rstrip("/") + path, json=body, timeout=30)
    assert r.status_code < 300, r.text
    return r.json()


def _wait_run(url: str, run_id: str, statuses: tuple[str, ...], timeout: float = 240) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        row = _api(url, f"/api/runs/{run_id}")
        if row["status"] in statuses:
            return row
        time.sleep(0.3)
    raise AssertionError(f"run {run_id} never became {statuses} (it is {row['status']})")


def _wait_panel_names(frame: object, run_id: str, timeout: float = 60) -> None:
    """The viser panel's title names the run whose snapshots it shows."""
    frame.wait_for_function(  # type: ignore[attr-defined]
        "id => document.body.innerText.includes('Watching run') && "
        "document.body.innerText.includes(id)",
        arg=run_id,
        timeout=timeout * 1000,
    )


def _lab_page(browser: object, lab_url: str) -> tuple[object, object]:
    """The lab page, healthy, and its scene's frame."""
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    page.goto(lab_url)
    page.wait_for_selector("#health.ok", timeout=30_000)
    return page, _viser_frame(page)


def _a1_run(lab_url: str, seed: int) -> str:
    """A tiny A1 navigate run at speed max (its own 3000-step GNG, 3 episodes)."""
    params = {"gng_steps": 3000, "episodes": 3, "max_steps": 400, "condition": "A1"}
    body = {"kind": "navigate", "seed": seed, "speed": "max", "params": params}
    return _post(lab_url, "/api/runs", body)["id"]


def test_freeze_sequence_each_later_run_reaches_the_scene(browser: object, lab_url: str) -> None:
    page, frame = _lab_page(browser, lab_url)
    try:
        nav = _a1_run(lab_url, seed=2)
        row = _wait_run(lab_url, nav, ("finished", "failed", "stopped"))
        assert row["status"] == "finished", row.get("error")
        shot(page, "scene-freeze-1-navigate-done.png")
        for k, seed in enumerate((1, 2)):
            run_id = _post(
                lab_url,
                "/api/runs",
                {"kind": "walk", "seed": seed, "speed": "x10", "params": {"steps": 100_000}},
            )["id"]
            _wait_run(lab_url, run_id, ("running",), 60)
            _wait_panel_names(frame, run_id)
            _wait_moving(frame, 30)
            page.wait_for_function(
                "id => document.querySelector('#scene-note').dataset.run === id",
                arg=run_id,
            )
            assert _api(lab_url, "/api/scene")["run_id"] == run_id
            close_software_rendering_notice(frame)
            shot(page, f"scene-freeze-{k + 2}-walk.png")
            _post(lab_url, f"/api/runs/{run_id}/stop", {})
    finally:
        page.close()


def test_laser_ends_on_walls_in_a_dozen_frames(browser: object, lab_url: str) -> None:
    from soda.sim.grid import OCCUPIED
    from soda.sim.mapio import load_map

    grid = load_map("tmaze")
    occupied = grid.cells == OCCUPIED
    max_range = 8.0  # m; beams that see nothing end here (Stage's max range, tmaze's laser)
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    run_id = None
    try:
        page.goto(lab_url)
        page.wait_for_selector("#health.ok", timeout=30_000)
        frame = _viser_frame(page)
        run_id = _post(
            lab_url,
            "/api/runs",
            {"kind": "walk", "seed": 7, "speed": "x10", "params": {"steps": 100_000}},
        )["id"]
        _wait_panel_names(frame, run_id)
        _wait_moving(frame, 30)
        close_software_rendering_notice(frame)
        checked = 0
        for i in range(12):
            got = frame.evaluate(LASER_JS)  # type: ignore[attr-defined]
            assert got is not None, "no laser in the scene"
            seg = np.asarray(got["seg"], dtype=np.float64).reshape(-1, 2, 3)
            assert seg.shape[0] == 180
            origin = seg[:, 0, :2]
            assert np.ptp(origin, axis=0).max() < 1e-4, "the beams do not share one origin"
            # The robot node may be one message ahead or behind: a step or two at x10.
            assert math.dist(origin[0], got["robot"]) < 0.2, (origin[0], got["robot"])
            ends = seg[:, 1, :2]
            lengths = np.linalg.norm(ends - origin, axis=1)
            for (x, y), length in zip(ends, lengths, strict=True):
                if length >= max_range - 0.05:
                    continue
                r, c = grid.world_to_cell(x, y)
                near = occupied[max(r - 2, 0) : r + 3, max(c - 2, 0) : c + 3]
                assert near.any(), f"frame {i}: a beam ends in open floor at ({x:.2f}, {y:.2f})"
                checked += 1
            shot(page, f"scene-laser-{i:02d}.png")
            time.sleep(0.4)
        assert checked > 12 * 90  # most beams hit a wall in the T-Maze
    finally:
        if run_id is not None:
            _post(lab_url, f"/api/runs/{run_id}/stop", {})
        page.close()


# Whether the client holds a node and shows it (viser: a hidden node's object is invisible).
NODE_SHOWN_JS = """(name) => {
  const m = window.__viserMutable;
  const n = m && m.nodeRefFromName && m.nodeRefFromName[name];
  return !!(n && n.visible);
}"""


def test_places_overlay_reaches_the_scene(browser: object, lab_url: str) -> None:
    """POST /api/scene/places on a finished A1 navigate run: the viser client shows the
    overlay's nodes over that run (screenshot ``scene-places.png``), and removes them."""
    page, frame = _lab_page(browser, lab_url)
    try:
        nav = _a1_run(lab_url, seed=3)
        assert _wait_run(lab_url, nav, ("finished", "failed", "stopped"))["status"] == "finished"
        drawn = _post(lab_url, "/api/scene/places", {"run_id": nav})
        assert drawn["places_run"] == nav and drawn["gateways"] >= 1, drawn
        _wait_panel_names(frame, nav)
        for name in ("/places/gateways", "/places/states"):  # (labels are HTML, no node)
            frame.wait_for_function(NODE_SHOWN_JS, arg=name, timeout=60_000)  # type: ignore[attr-defined]
        close_software_rendering_notice(frame)
        shot(page, "scene-places.png")
        assert _post(lab_url, "/api/scene/places", {"run_id": nav, "show": False}) == {
            "places_run": None,
            "places": 0,
            "paths": 0,
            "gateways": 0,
            "definition": None,
        }
        frame.wait_for_function(  # type: ignore[attr-defined]
            f"() => !({NODE_SHOWN_JS})('/places/gateways')", timeout=60_000
        )
    finally:
        page.close()
