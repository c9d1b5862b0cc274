"""Real-browser tests of the lab: Debian's chromium driven by Playwright, no downloads.

Two layers:

- the scene alone: a tiny FastAPI app with ``mount_viser`` and a ``LabScene`` fed fake
  snapshots; the browser loads ``/viser/`` through the relay and the robot moves;
- the whole lab: a real ``soda serve`` subprocess on a free port with a temporary data
  folder; the page starts a T-Maze run at x10, and the robot's pose read from the viser
  client's scene state (``window.__viserMutable.nodeRefFromName["/robot"]``, the three.js
  object viser's own end-to-end tests read) changes while running, stops changing while
  paused, moves by one step on ``step`` and the run ends on ``stop``.

Screenshots land in ``test-artifacts/`` (gitignored); look at them.
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from browserkit import CHROMIUM, close_software_rendering_notice, shot

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")

# The viser client's scene state: the robot frame's pose (x, y, yaw) in viser's world frame.
ROBOT_POSE_JS = """() => {
  const m = window.__viserMutable;
  const n = m && m.nodeRefFromName && m.nodeRefFromName["/robot"];
  if (!n || !n.visible) return null;
  const q = n.quaternion;
  return [n.position.x, n.position.y, 2 * Math.atan2(q.z, q.w)];
}"""

STEP_M = 0.025  # one A0 step: 0.25 m/s x 0.1 s (T-Maze motor, Tables 4.1-4.2)
STEP_RAD = math.radians(2.0)  # 20 deg/s x 0.1 s


SCENE_CANVAS_OPACITY_JS = """() => {
  const all = [...document.querySelectorAll('canvas')];
  const gl = all.find((c) => c.dataset.engine) ||
    all.sort((a, b) => b.width * b.height - a.width * a.height)[0];
  return getComputedStyle(gl).opacity;
}"""
"""The opacity of the viser client's three.js canvas (not the panel's uPlot charts)."""


def _viser_frame(page: object, timeout: float = 30.0) -> object:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for frame in page.frames:  # type: ignore[attr-defined]
            if "/viser/" in frame.url:
                return frame
        time.sleep(0.1)
    raise AssertionError("the scene iframe never loaded /viser/")


def _pose(frame: object) -> tuple[float, float, float] | None:
    try:
        p = frame.evaluate(ROBOT_POSE_JS)  # type: ignore[attr-defined]
    except Exception:  # the frame is (re)loading
        return None
    return None if p is None else (float(p[0]), float(p[1]), float(p[2]))


def _wait_pose(frame: object, timeout: float = 60.0) -> tuple[float, float, float]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        p = _pose(frame)
        if p is not None:
            return p
        time.sleep(0.2)
    raise AssertionError("the robot never appeared in the scene")


def _moved(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Distance between two poses: metres plus radians of heading (wrapped)."""
    dth = abs((b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi)
    return math.hypot(b[0] - a[0], b[1] - a[1]) + dth


def _wait_moving(frame: object, seconds: float = 20.0) -> tuple[float, float, float]:
    start = _wait_pose(frame)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        time.sleep(0.3)
        p = _pose(frame)
        if p is not None and _moved(start, p) > 1e-4:
            return p
    raise AssertionError(f"the robot did not move in {seconds} s (pose {start})")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- the scene alone, through the relay ----------------------------------------------------


def test_scene_through_the_relay_shows_a_moving_robot(browser: object, tmp_path: Path) -> None:
    pytest.importorskip("viser")
    import uvicorn
    from fastapi import FastAPI
    from soda_lab.scene.relay import mount_viser
    from soda_lab.scene.scene import LabScene

    from soda.sim.mapio import load_map

    scene = LabScene()
    app = FastAPI()
    mount_viser(app, scene)
    grid = load_map("tmaze")
    scene.set_map(grid)
    rng = np.random.default_rng(0)
    scene.set_prototypes(rng.uniform(0.3, 5.0, (12, 180)), list(range(100, 112)))
    stop = threading.Event()

    def feed() -> None:
        i = 0
        while not stop.is_set():
            i += 1
            x = 0.9 + (i % 320) * 0.025
            scene.update(
                {
                    "run_id": "demo",
                    "kind": "explore",
                    "map": "tmaze",
                    "steps": i,
                    "episodes": 0,
                    "pose": [x, 5.0, 0.0],
                    "ranges": [0.8 + 0.004 * k for k in range(180)],
                    "stall": False,
                    "winner": 100 + (i // 30) % 12,
                    "top_n": [101, 102, 103],
                    "gng": {"units": 12, "edges": 20, "error": 0.05},
                    "curves": None,
                    "option": {"kind": "TF", "poses": [[0.9, 5.0], [5.0, 5.0], [5.0, 1.0]]},
                    "dstates": [[0.9, 5.0], [5.0, 5.0]],
                }
            )
            time.sleep(0.01)

    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threads = [threading.Thread(target=server.run, daemon=True), threading.Thread(target=feed)]
    for t in threads:
        t.start()
    page = browser.new_page(viewport={"width": 1280, "height": 800})  # type: ignore[attr-defined]
    outside: list[str] = []
    page.on(
        "request",
        lambda r: (
            outside.append(r.url)
            if not re.match(r"^(https?|wss?)://127\.0\.0\.1[:/]|^(data|blob):", r.url)
            else None
        ),
    )
    try:
        deadline = time.monotonic() + 10
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        ws = f"ws://127.0.0.1:{port}/viser/ws"
        page.goto(f"http://127.0.0.1:{port}/viser/?websocket={ws}")
        frame = page.main_frame
        before = _wait_pose(frame)
        after = _wait_moving(frame)
        assert _moved(before, after) > 1e-4
        close_software_rendering_notice(frame)
        time.sleep(1.0)
        shot(page, "scene-relay.png")
        assert outside == [], f"the client fetched from outside 127.0.0.1: {outside}"
    finally:
        page.close()
        stop.set()
        server.should_exit = True
        for t in threads:
            t.join(timeout=10)
        scene.close()


# -- the whole lab: soda serve ---------------------------------------------------------------


def _api(url: str, path: str) -> dict:
    import httpx

    r = httpx.get(url.rstrip("/") + path, timeout=10)
    r.raise_for_status()
    return r.json()


def _wait_status(page: object, status: str, timeout: float = 60.0) -> None:
    page.wait_for_function(  # type: ignore[attr-defined]
        "s => document.querySelector('#sel-status').textContent.trim() === s",
        arg=status,
        timeout=timeout * 1000,
    )


def _wait_steps(url: str, run_id: str, steps: int, timeout: float = 20.0) -> int:
    deadline = time.monotonic() + timeout
    got = -1
    while time.monotonic() < deadline:
        got = int(_api(url, f"/api/runs/{run_id}")["progress"].get("steps", -1))
        if got >= steps:
            return got
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} reached {got} steps, expected {steps}")


def _settled_pose(frame: object, url: str, steps: int) -> tuple[float, float, float]:
    """The scene's pose once it shows the paused run's step ``steps``: GET /api/scene's
    ``snapshot_step`` has reached it (soft: up to 10 s) and the drawn pose has stayed put for
    a second (under load the last snapshots before a pause can land late)."""
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        shown = _api(url, "/api/scene").get("snapshot_step")
        if shown is not None and shown >= steps:
            break
        time.sleep(0.1)
    pose = _wait_pose(frame)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        time.sleep(1.0)
        again = _wait_pose(frame)
        if _moved(pose, again) < 1e-12:
            break
        pose = again
    return pose


def test_lab_start_pause_resume_step_stop(browser: object, lab_url: str) -> None:
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        page.goto(lab_url)
        page.wait_for_selector("#health.ok", timeout=30_000)
        page.wait_for_function("() => document.querySelector('#f-map option[value=tmaze]')")
        shot(page, "lab-01-first-visit.png")

        # A navigation run's Start/Goal default to the map's first task, named in the form.
        page.select_option("#f-kind", "navigate")
        assert "(top_left)" in page.text_content("#f-nav-start option[value='']")
        assert "(top_right)" in page.text_content("#f-nav-goal option[value='']")

        # An out-of-range seed passes the page's own check; the API's 422 lands beside it.
        page.select_option("#f-kind", "explore")
        page.fill("#f-seed", str(2**31))
        page.click("#start-btn")
        page.wait_for_function(
            "() => document.querySelector('.field-error[data-field=seed]').textContent.length"
        )
        seed_error = page.text_content(".field-error[data-field=seed]")
        assert "2147483647" in seed_error or "less" in seed_error.lower(), seed_error
        assert page.text_content("#form-error") == ""
        shot(page, "lab-02-validation-error.png")

        # Start an explore run in the T-Maze at x10 (100 steps/s), long enough not to end.
        page.fill("#f-seed", "1")
        page.select_option("#f-map", "tmaze")
        page.fill("#f-steps", "20000")
        page.click("#f-speed button[data-speed=x10]")
        page.click("#start-btn")
        _wait_status(page, "running")
        run_id = page.text_content("#sel-id").strip()
        assert re.fullmatch(r"[0-9a-f]{12}", run_id), run_id

        frame = _viser_frame(page)
        moving = _wait_moving(frame, 60)
        close_software_rendering_notice(frame)
        time.sleep(2.0)  # let the trail, the curves and the gallery fill in
        assert _moved(moving, _wait_pose(frame)) > 1e-4
        # The scene is drawn at full strength: viser's client holds its canvas at 5 % opacity
        # until an environment map has loaded, which in the lab's iframe never happened (a
        # washed-out scene, the robot barely visible); the lab's scene configures none.
        opacity = frame.evaluate(SCENE_CANVAS_OPACITY_JS)
        assert float(opacity) == 1.0, f"the scene's canvas is at opacity {opacity}"
        shot(page, "lab-03-running.png")

        # Pause: the pose stops changing.
        page.click("#control-card [data-cmd=pause]")
        _wait_status(page, "paused")
        time.sleep(1.0)  # the last snapshots in flight land
        held = _wait_pose(frame)
        time.sleep(2.0)
        assert _moved(held, _wait_pose(frame)) < 1e-9, "the robot moved while paused"
        shot(page, "lab-04-paused.png")

        # Resume: it moves again.
        page.click("#control-card [data-cmd=resume]")
        _wait_status(page, "running")
        _wait_moving(frame, 20)

        # Single steps: each advances the run by exactly one step and the pose by at most
        # one primitive action (a stalled step may leave it where it was).
        page.click("#control-card [data-cmd=pause]")
        _wait_status(page, "paused")
        time.sleep(1.0)
        changed = False
        for _ in range(6):
            steps = int(_api(lab_url, f"/api/runs/{run_id}")["progress"]["steps"])
            before = _settled_pose(frame, lab_url, steps)
            page.click("#control-card [data-cmd=step]")
            assert _wait_steps(lab_url, run_id, steps + 1) == steps + 1
            deadline = time.monotonic() + 5
            after = before
            while time.monotonic() < deadline and _moved(before, after) < 1e-9:
                time.sleep(0.1)
                after = _wait_pose(frame)
            dxy = math.hypot(after[0] - before[0], after[1] - before[1])
            dth = abs((after[2] - before[2] + math.pi) % (2 * math.pi) - math.pi)
            # Motor noise (eq. 4.1-4.2) is Gaussian: allow 4x the nominal step, far below
            # what two or more steps would do.
            assert dxy <= 4 * STEP_M and dth <= 4 * STEP_RAD, (before, after)
            assert int(_api(lab_url, f"/api/runs/{run_id}")["progress"]["steps"]) == steps + 1
            if _moved(before, after) > 1e-9:
                changed = True
                break
        assert changed, "six single steps never moved the robot"
        shot(page, "lab-05-stepped.png")

        # Stop: the run ends and stays in the list.
        page.once("dialog", lambda d: d.accept())  # stopping a long run asks first
        page.click("#control-card [data-cmd=stop]")
        _wait_status(page, "stopped")
        assert page.is_disabled("#control-card [data-cmd=pause]")
        assert run_id in page.text_content("#runs")
        shot(page, "lab-06-stopped.png")
    finally:
        page.close()


def test_the_a2_form_sends_its_bootstrap_choice_as_a_boolean(browser: object, lab_url: str) -> None:
    """An a2 run's form shows the A1-run, length-split, bootstrap, node and options-over-A0
    fields; the bootstrap and options-over-A0 choices reach ``POST /api/runs`` as JSON
    booleans (the strict params refuse a string), the node choice as its name, the episode
    counts as integers, and the missing A1 run is named beside its field."""
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    sent: list[dict] = []
    try:
        page.goto(lab_url)
        page.wait_for_selector("#health.ok", timeout=30_000)
        page.wait_for_function("() => document.querySelector('#f-kind option[value=a2]')")
        page.select_option("#f-kind", "a2")
        fields = ("#f-a1-run", "#f-lengths", "#f-bootstrap", "#f-nodes", "#f-a0-options")
        for field in (*fields, "#f-a0-episodes", "#f-a0-trace-episodes"):
            assert page.is_visible(field), field
        page.select_option("#f-bootstrap", "true")
        page.select_option("#f-nodes", "state")
        page.select_option("#f-a0-options", "true")
        page.fill("#f-a0-episodes", "40")
        page.on(
            "request",
            lambda req: (
                sent.append(req.post_data_json)
                if req.method == "POST" and req.url.endswith("/api/runs")
                else None
            ),
        )
        page.click("#start-btn")
        page.wait_for_function(
            "() => document.querySelector('.field-error[data-field=a1_run]').textContent.length"
        )
        assert sent and sent[-1]["params"]["bootstrap"] is True, sent
        assert sent[-1]["params"]["nodes"] == "state", sent
        assert sent[-1]["params"]["a0_options"] is True, sent
        assert (sent[-1]["params"]["a0_episodes"], sent[-1]["params"]["a0_trace_episodes"]) == (
            40,
            20,
        )
        assert "a1_run" in page.text_content(".field-error[data-field=a1_run]")
        shot(page, "lab-a2-form.png")
    finally:
        page.close()
