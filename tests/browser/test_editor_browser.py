"""Real-browser test of the map editor (``/editor.html``): Debian's chromium via Playwright.

One walk through what a first-time user does: create a room, draw a wall with the line tool
by mouse, place a start pose and a target, probe the laser, save; reload the page and the
wall is there (read back through the API and the page's ``window.editorState``); a start
pose inside a wall is refused with a visible message, and so is a save after a wall was
drawn over a start; undo brings the map back and saving again asks before it overwrites;
then the lab page starts an explore run on the new map and it runs.

Screenshots ``editor-*.png`` land in ``test-artifacts/``; look at them.
"""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest
from browserkit import CHROMIUM, shot

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")

NAME = "walled-room"
WALL_X = 4.02  # the drawn wall: cells x in [4.0, 4.1) m (2 cells), y from 0.5 to 4.5 m


def _api(url: str, path: str) -> dict:
    r = httpx.get(url.rstrip("/") + path, timeout=10)
    r.raise_for_status()
    return r.json()


def _cells(doc: dict) -> np.ndarray:
    g = doc["grid"]
    rle = np.asarray(g["rle"]).reshape(-1, 2)
    return np.repeat(rle[:, 0], rle[:, 1]).reshape(g["rows"], g["cols"])


def _at(page: object, x: float, y: float) -> tuple[float, float]:
    p = page.evaluate("([x, y]) => window.editorState.toClient(x, y)", [x, y])  # type: ignore[attr-defined]
    return p["x"], p["y"]


def _drag(page: object, a: tuple[float, float], b: tuple[float, float]) -> None:
    mouse = page.mouse  # type: ignore[attr-defined]
    mouse.move(*_at(page, *a))
    mouse.down()
    mouse.move(*_at(page, *b), steps=8)
    mouse.up()


def _click(page: object, x: float, y: float) -> None:
    page.mouse.click(*_at(page, x, y))  # type: ignore[attr-defined]


def _ready(page: object) -> None:
    page.wait_for_function("() => window.editorState && window.editorState.ready")  # type: ignore[attr-defined]
    page.wait_for_function("() => document.querySelector('#checks li')")  # type: ignore[attr-defined]


def test_editor_draw_save_reload_refuse_and_run(browser: object, lab_url: str) -> None:
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        page.goto(lab_url + "editor.html")
        _ready(page)
        assert page.get_attribute(".pages a[aria-current=page]", "href") == "editor.html"

        # A new 8 x 6 m room at 5 cm: a border wall, free inside.
        page.fill("#n-name", NAME)
        page.fill("#n-width", "8")
        page.fill("#n-height", "6")
        page.fill("#n-res", "0.05")
        page.click("#new-btn")
        page.wait_for_function("n => window.editorState.S.name === n", arg=NAME)
        _ready(page)
        assert page.evaluate("() => [window.editorState.S.cols, window.editorState.S.rows]") == [
            160,
            120,
        ]
        shot(page, "editor-01-new.png")

        # A wall with the line tool, by mouse.
        page.click("#tools [data-tool=line]")
        assert page.evaluate(f"() => window.editorState.cellAt({WALL_X}, 2.5)") == 0
        _drag(page, (WALL_X, 0.5), (WALL_X, 4.5))
        assert page.evaluate(f"() => window.editorState.cellAt({WALL_X}, 2.5)") == 1

        # A start pose (drag to aim: east), a target, in free space.
        page.click("#tools [data-tool=start]")
        page.fill("#opt-name", "home")
        _drag(page, (1.5, 3.0), (2.5, 3.0))
        page.wait_for_function("() => 'home' in window.editorState.S.starts")
        assert abs(page.evaluate("() => window.editorState.S.starts.home[2]")) < 1.0
        page.click("#tools [data-tool=target]")
        page.fill("#opt-name", "goal")
        _click(page, 6.5, 3.0)
        page.wait_for_function("() => 'goal' in window.editorState.S.targets")
        page.wait_for_function("() => document.querySelector('#checks li.ok')", timeout=10_000)

        # The probe: the robot's disc and the server's laser fan beside the wall.
        page.click("#tools [data-tool=probe]")
        _drag(page, (3.0, 2.5), (3.6, 2.5))
        page.wait_for_function(
            "() => /fits here/.test(document.querySelector('#probe-info').textContent)"
        )
        ranges = page.evaluate("() => window.editorState.S.probe.ranges")
        assert len(ranges) == 180
        ahead = ranges[90]  # from x = 3 m facing the wall's face at x = 4 m
        assert 0.97 <= ahead <= 1.03, ahead
        shot(page, "editor-04-probe.png")

        # Save: a new user map.
        assert page.input_value("#f-name") == NAME
        page.click("#save-btn")
        page.wait_for_function(
            "() => /Saved as/.test(document.querySelector('#save-msg').textContent)"
        )
        page.wait_for_function(  # the link is enabled just after the message lands
            "() => document.querySelector('#run-link').getAttribute('aria-disabled') === 'false'"
        )
        shot(page, "editor-02-drawn.png")
        doc = _api(lab_url, f"/api/maps/{NAME}")
        cells = _cells(doc)
        assert cells[int(2.5 / 0.05), int(WALL_X / 0.05)] == 1
        assert doc["starts"]["home"][:2] == [1.5, 3.0] and doc["targets"]["goal"] == [6.5, 3.0]

        # Reload: the page reopens the saved map (?map=NAME) and the wall is there.
        assert f"map={NAME}" in page.url
        page.reload()
        _ready(page)
        page.wait_for_function("n => window.editorState.S.savedAs === n", arg=NAME)
        assert page.evaluate(f"() => window.editorState.cellAt({WALL_X}, 2.5)") == 1
        assert page.evaluate("() => Object.keys(window.editorState.S.starts)") == ["home"]

        # A start pose inside the wall: refused at once, with a message saying why.
        page.click("#tools [data-tool=start]")
        page.fill("#opt-name", "bad")
        _click(page, WALL_X, 2.5)
        page.wait_for_selector("#msg.error")
        msg = page.text_content("#msg")
        assert "inside a wall" in msg and "'bad'" in msg, msg
        assert "bad" not in page.evaluate("() => window.editorState.S.starts")
        shot(page, "editor-03-refused.png")

        # A wall drawn over the start: the checks flag it, the save is refused by the server.
        page.click("#tools [data-tool=line]")
        _drag(page, (0.5, 3.0), (2.5, 3.0))
        page.wait_for_function("() => document.querySelector('#checks li.error')", timeout=10_000)
        page.click("#save-btn")
        page.wait_for_selector("#save-msg.error")
        assert "start 'home' at (1.50, 3.00) is inside a wall" in page.text_content("#save-msg")
        shot(page, "editor-05-save-refused.png")

        # Undo (Ctrl+Z) removes that wall; saving again asks first, then keeps version 1.
        page.keyboard.press("Control+z")
        assert page.evaluate("() => window.editorState.cellAt(1.5, 3.0)") == 0
        page.wait_for_function("() => document.querySelector('#checks li.ok')", timeout=10_000)
        asked: list[str] = []

        def accept(dialog: object) -> None:
            asked.append(dialog.message)  # type: ignore[attr-defined]
            dialog.accept()  # type: ignore[attr-defined]

        page.on("dialog", accept)
        page.click("#save-btn")
        page.wait_for_function(
            "() => /version 1/.test(document.querySelector('#save-msg').textContent)"
        )
        assert asked and "exists already" in asked[0]
        versions = _api(lab_url, f"/api/maps/{NAME}/versions")["versions"]
        assert [v["version"] for v in versions] == [1]
        assert page.get_attribute("#run-link", "href") == f"/?map={NAME}"
    finally:
        page.close()

    # The lab: the new map is in the run form; an explore run on it starts and runs.
    lab = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        lab.goto(lab_url)
        lab.wait_for_function(f"() => document.querySelector('#f-map option[value=\"{NAME}\"]')")
        lab.select_option("#f-kind", "explore")
        lab.select_option("#f-map", NAME)
        lab.fill("#f-steps", "20000")
        lab.click("#f-speed button[data-speed=x10]")
        lab.click("#start-btn")
        lab.wait_for_function(
            "() => document.querySelector('#sel-status').textContent.trim() === 'running'",
            timeout=60_000,
        )
        run_id = lab.text_content("#sel-id").strip()
        run = _api(lab_url, f"/api/runs/{run_id}")
        assert run["map"] == NAME and run["kind"] == "explore"
        deadline = time.monotonic() + 20
        while (
            time.monotonic() < deadline
            and _api(lab_url, f"/api/runs/{run_id}")["progress"]["steps"] < 10
        ):
            time.sleep(0.2)
        assert _api(lab_url, f"/api/runs/{run_id}")["progress"]["steps"] >= 10
        shot(lab, "editor-06-run-on-new-map.png")
        lab.once("dialog", lambda d: d.accept())  # stopping a long run asks first
        lab.click("#control-card [data-cmd=stop]")
        lab.wait_for_function(
            "() => document.querySelector('#sel-status').textContent.trim() === 'stopped'",
            timeout=30_000,
        )
    finally:
        lab.close()


def test_editor_opens_a_builtin_as_a_copy_and_imports_an_image(
    browser: object, lab_url: str, tmp_path: object
) -> None:
    from pathlib import Path

    from PIL import Image

    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        # A built-in map opens as a copy under a new name; the built-in is never the target.
        page.goto(lab_url + "editor.html?map=tmaze")
        _ready(page)
        page.wait_for_function("() => window.editorState.S.name === 'tmaze-copy'")
        assert page.input_value("#f-name") == "tmaze-copy"
        assert "copy" in page.text_content("#msg")
        assert page.evaluate("() => Object.keys(window.editorState.S.starts).length") == 4
        page.wait_for_function("() => document.querySelector('#checks li.ok')", timeout=10_000)
        shot(page, "editor-07-builtin-copy.png")

        # A plain black-on-white image and its scale, read for editing (not saved).
        pixels = np.full((60, 100), 255, np.uint8)
        pixels[0, :] = pixels[-1, :] = pixels[:, 0] = pixels[:, -1] = 0
        pixels[20:40, 50] = 0
        image = Path(str(tmp_path)) / "floor.png"
        Image.fromarray(pixels).save(image)
        page.click(".tabs [data-tab=import]")
        page.select_option("#i-kind", "image")
        page.set_input_files("#i-image", str(image))
        page.fill("#i-res", "0.1")
        page.click("#import-btn")
        page.wait_for_function("() => window.editorState.S.name === 'floor'")
        assert page.evaluate("() => [window.editorState.S.cols, window.editorState.S.rows]") == [
            100,
            60,
        ]
        assert page.evaluate("() => window.editorState.cellAt(5.05, 3.0)") == 1
        assert "floor" not in [m["name"] for m in _api(lab_url, "/api/maps")["maps"]]
        shot(page, "editor-08-imported.png")
    finally:
        page.close()
