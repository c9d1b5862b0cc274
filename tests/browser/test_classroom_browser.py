"""Real-browser tests of the teaching demo as a classroom (issue 16, ``classroom.js``):
presentation mode at 1280 x 720 with nothing to scroll, the animation player (pause, step,
scrub, speed), the policy's "run to goal", the guided tour's "show me" and the hint for a
climb with nothing to climb. Runs made through the API: a T-Maze explore run (30,000 steps)
and a small A1 navigate run on its GNG.

Screenshots ``classroom-*.png`` land in ``test-artifacts/``; look at them.
"""

from __future__ import annotations

import time

import pytest
from browserkit import ARTIFACTS, CHROMIUM, shot

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")
httpx = pytest.importorskip("httpx")

READY = "id => window.demoState && demoState.ready && demoState.runId === id && demoState.activation && !demoState.animating"


def _finish(url: str, body: dict) -> str:
    r = httpx.post(url.rstrip("/") + "/api/runs", json={"map": "tmaze", **body}, timeout=30)
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        row = httpx.get(url.rstrip("/") + f"/api/runs/{run_id}", timeout=30).json()
        if row["status"] in ("finished", "failed", "stopped", "interrupted"):
            assert row["status"] == "finished", row
            return run_id
        time.sleep(0.3)
    raise AssertionError(f"run {run_id} did not finish")


@pytest.fixture(scope="module")
def runs(lab_url: str) -> dict[str, str]:
    explore = _finish(
        lab_url, {"kind": "explore", "seed": 2, "params": {"steps": 30_000, "figures": False}}
    )
    nav = _finish(
        lab_url,
        {
            "kind": "navigate",
            "seed": 2,
            "params": {
                "gng_run": explore,
                "condition": "A1",
                "episodes": 2,
                "max_steps": 600,
                "figures": False,
            },
        },
    )
    return {"explore": explore, "navigate": nav}


def _open(browser: object, url: str, run_id: str, query: str = "", size=(1440, 1000)) -> object:
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})  # type: ignore[attr-defined]
    page.goto(url.rstrip("/") + f"/demo.html?run={run_id}{query}")
    page.wait_for_function(READY, arg=run_id)
    return page


def test_presentation_mode_fits_1280x720(browser: object, lab_url: str, runs: dict) -> None:
    page = _open(browser, lab_url, runs["navigate"], "&present=1", size=(1280, 720))
    try:
        assert page.evaluate("() => document.body.classList.contains('present')")
        page.wait_for_timeout(300)  # layout settles after the map is drawn
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "classroom-presentation-1280x720.png"), full_page=True)
        sizes = page.evaluate(
            "() => [document.documentElement.scrollHeight, document.documentElement.scrollWidth]"
        )
        assert sizes[0] <= 720 and sizes[1] <= 1280, sizes
        # The map, the controls and the activation trace are all on the screen.
        for sel in (
            "#map",
            "#hc-sampling",
            "#tf-go",
            "#policy-step",
            "#policy-run",
            "#pl-play",
            "#pl-scrub",
            "#trace",
        ):
            box = page.locator(sel).bounding_box()
            assert box is not None and box["width"] > 0, sel
            assert box["x"] >= 0 and box["y"] >= 0, (sel, box)
            assert box["x"] + box["width"] <= 1280 + 1 and box["y"] + box["height"] <= 720 + 1, (
                sel,
                box,
            )
        # Large text: the buttons are bigger than the page's usual 14 px.
        size = page.evaluate(
            "() => parseFloat(getComputedStyle(document.querySelector('#tf-go')).fontSize)"
        )
        assert size >= 16
        # Leaving it brings the full page back (which needs scrolling at this size).
        page.click("#present-toggle")
        assert not page.evaluate("() => document.body.classList.contains('present')")
        assert page.evaluate("() => document.documentElement.scrollHeight") > 720
        assert "present" not in page.evaluate("() => location.search")
    finally:
        page.close()


def test_animation_player_pause_step_scrub_speed(browser: object, lab_url: str, runs: dict) -> None:
    page = _open(browser, lab_url, runs["explore"])
    try:
        winner = page.evaluate("() => demoState.scan.winner")
        page.click(f".tile[data-unit='{winner}']")
        page.wait_for_function(
            "u => demoState.unit === u && demoState.activation && demoState.activation.unit === u",
            arg=winner,
        )
        page.click("#pl-play")  # pause first: the climb waits at its first frame
        assert page.text_content("#pl-play").strip().endswith("Play")
        page.click("#tf-go")
        page.wait_for_function("() => demoState.lastOption && demoState.animating")
        n = page.evaluate("() => sodaClassroom.player.n")
        page.wait_for_timeout(500)
        assert page.evaluate("() => sodaClassroom.player.k") == 0  # held
        page.click("#pl-step")
        page.click("#pl-step")
        assert page.evaluate("() => sodaClassroom.player.k") == 2
        assert page.text_content("#pl-pos").startswith("step 2 of")
        if n > 4:  # scrub to the middle
            page.evaluate(
                "m => { const s = document.querySelector('#pl-scrub'); s.value = String(m); s.dispatchEvent(new Event('input')); }",
                n // 2,
            )
            assert page.evaluate("() => sodaClassroom.player.k") == n // 2
        page.evaluate(
            "() => { const s = document.querySelector('#pl-speed'); s.value = '4'; s.dispatchEvent(new Event('input')); }"
        )
        assert page.text_content("#pl-speed-out") == "4×"
        assert page.evaluate("() => demoState.animating")  # still waiting for the teacher
        page.click("#pl-play")
        page.wait_for_function("() => demoState.lastOption.done && !demoState.animating")
        assert page.evaluate("() => sodaClassroom.player.k") == n - 1
        # After the end the frames can still be scrubbed through.
        page.evaluate(
            "() => { const s = document.querySelector('#pl-scrub'); s.value = '1'; s.dispatchEvent(new Event('input')); }"
        )
        assert page.evaluate("() => sodaClassroom.player.k") == 1
        shot(page, "classroom-player.png")
    finally:
        page.close()


def test_policy_runs_to_the_goal_or_the_time_out(browser: object, lab_url: str, runs: dict) -> None:
    page = _open(browser, lab_url, runs["navigate"])
    try:
        page.evaluate(
            "() => { const s = document.querySelector('#pl-speed'); s.value = '4'; s.dispatchEvent(new Event('input')); }"
        )
        assert page.is_enabled("#policy-run")  # no reset needed: it resets first
        page.click("#policy-run")
        page.wait_for_function(
            "() => demoState.policy.done && !demoState.policy.running && !demoState.animating",
            timeout=240_000,
        )
        rows = page.evaluate("() => demoState.policy.rows")
        assert rows and (rows[-1]["reached"] or rows[-1]["timeout"]), rows[-1]
        assert sum(r["steps"] for r in rows) <= 600  # the run's time-out
        assert page.locator("#policy-table tbody tr").count() == len(rows)
        assert page.text_content("#policy-run") == "Run to goal"
        shot(page, "classroom-run-to-goal.png")
    finally:
        page.close()


def test_tour_show_me_does_each_step(browser: object, lab_url: str, runs: dict) -> None:
    page = _open(browser, lab_url, runs["explore"])
    try:
        page.evaluate(
            "() => { const s = document.querySelector('#pl-speed'); s.value = '4'; s.dispatchEvent(new Event('input')); }"
        )
        page.click("#tour-open")
        # Step 1: the robot goes to the map's start.
        page.click("#tour-show")
        page.wait_for_function("() => demoState.tourShown === 0")
        start = page.evaluate("() => Object.values(demoState.info.map.starts)[0]")
        robot = page.evaluate("() => demoState.robot")
        assert abs(robot["x"] - start[0]) < 1e-6 and abs(robot["y"] - start[1]) < 1e-6
        assert "start" in page.text_content("#tour-shown")
        # Step 2: the winner's prototype is picked.
        page.click("#tour-next")
        assert page.text_content("#tour-shown") == ""
        page.click("#tour-show")
        page.wait_for_function("() => demoState.tourShown === 1")
        assert page.evaluate("() => demoState.unit === demoState.scan.winner")
        # Step 4: a climb happens, to a distinctive state.
        page.click("#tour-next")
        page.click("#tour-next")
        assert page.evaluate("() => demoState.tourStep") == 3
        page.click("#tour-show")
        page.wait_for_function("() => demoState.tourShown === 3", timeout=120_000)
        last = page.evaluate("() => demoState.lastOption")
        assert last["kind"].startswith("HC") and last["done"]
        assert "distinctive state" in page.text_content("#tour-shown")
        shot(page, "classroom-tour-show-me.png")
        # Step 6 switches to the navigate run and steps its policy.
        page.click("#tour-next")
        page.click("#tour-next")
        page.click("#tour-show")
        page.wait_for_function("() => demoState.tourShown === 5", timeout=240_000)
        assert page.evaluate("() => demoState.runId") == runs["navigate"]
        assert page.evaluate("() => demoState.policy.rows.length") >= 1
        assert "high-level action" in page.text_content("#tour-shown")
    finally:
        page.close()


def test_climbing_a_unit_with_no_activation_gets_a_hint(
    browser: object, lab_url: str, runs: dict
) -> None:
    page = _open(browser, lab_url, runs["explore"])
    try:
        flat = page.evaluate(
            "() => { const s = demoState.scan; const k = s.activations.findIndex(a => a < 1e-3);"
            " return k < 0 ? null : s.ids[k]; }"
        )
        assert flat is not None, "every unit is active here: the test needs one that is not"
        winner = page.evaluate("() => demoState.scan.winner")
        page.click(f".tile[data-unit='{flat}']")
        page.wait_for_function("u => demoState.unit === u", arg=flat)
        page.click("#hc-sampling")
        page.wait_for_selector("#flat-hint", timeout=120_000)
        text = page.text_content("#flat-hint")
        assert f"unit {flat}'s activation was only 0.00" in text and f"unit {winner}" in text, text
        page.click("#flat-hint button")
        page.wait_for_function("u => demoState.unit === u", arg=winner)
        shot(page, "classroom-flat-hint.png")
    finally:
        page.close()
