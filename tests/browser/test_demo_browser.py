"""Real-browser test of the teaching demo page (``web_assets/demo.html``).

A ``soda serve`` subprocess (fixture ``lab``); the runs are made through its REST API: a
T-Maze explore run (30,000 steps at speed max, seconds) and a small A1 navigate run on its
GNG. Chromium then: sees the empty-state advice before any run exists, picks the run and a
unit, waits for the activation map (values in ``window.demoState.activation``, pixels on the
canvas), clicks on the map to place the robot, presses Hill-climb (sampling) and waits for
the animation to end; the end pose is then checked NUMERICALLY to be a local maximum of the
unit's noise-free activation (this test's kinematics, the API's noise-free scans). Then a
trajectory-following run, three steps of the A1 policy and the guided tour.

Screenshots ``demo-01-unit.png`` ... ``demo-06-tour.png`` land in ``test-artifacts/``.
"""

from __future__ import annotations

import math
import time

import httpx
import pytest
from browserkit import CHROMIUM, shot

from soda.sim.mapio import load_map
from soda.sim.poses import clearance_m

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")

STEP_M = 0.025  # one A0 drive step in the T-Maze (0.25 m/s x 0.1 s)
TURN_RAD = math.radians(2.0)  # one A0 turn step (20 deg/s x 0.1 s)


def _post(url: str, path: str, body: dict) -> httpx.Response:
    return httpx.post(url.rstrip("/") + path, json=body, timeout=30)


def _get(url: str, path: str) -> dict:
    r = httpx.get(url.rstrip("/") + path, timeout=30)
    r.raise_for_status()
    return r.json()


def _finish(url: str, run_id: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        row = _get(url, f"/api/runs/{run_id}")
        if row["status"] in ("finished", "failed", "stopped", "interrupted"):
            assert row["status"] == "finished", row
            return
        time.sleep(0.2)
    raise AssertionError(f"run {run_id} did not finish in {timeout} s")


def _f(url: str, run_id: str, unit: int, x: float, y: float, th: float) -> float | None:
    """Noise-free activation of ``unit`` at a pose (API scan); None where the robot does
    not fit (a move there is reverted by the simulator, so it is no neighbour)."""
    r = _post(url, f"/api/runs/{run_id}/demo/scan", {"x": x, "y": y, "theta_deg": math.degrees(th)})
    if r.status_code == 422:
        return None
    r.raise_for_status()
    doc = r.json()
    return doc["activations"][doc["ids"].index(unit)]


def _gains(url: str, run_id: str, unit: int, pose: list[float]) -> list[float]:
    """f(neighbour) - f(pose) for the four primitive actions from ``pose``."""
    x, y, th = pose
    f0 = _f(url, run_id, unit, x, y, th)
    assert f0 is not None
    out = []
    for n in (
        (x + STEP_M * math.cos(th), y + STEP_M * math.sin(th), th),
        (x - STEP_M * math.cos(th), y - STEP_M * math.sin(th), th),
        (x, y, th + TURN_RAD),
        (x, y, th - TURN_RAD),
    ):
        f = _f(url, run_id, unit, *n)
        if f is not None:
            out.append(f - f0)
    return out


def test_demo_page(browser: object, lab_url: str) -> None:
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    url = lab_url.rstrip("/")
    try:
        # -- no run yet: the page says what to do ------------------------------------------
        page.goto(url + "/demo.html")
        page.wait_for_selector("#no-runs:not([hidden])", timeout=20_000)
        advice = page.text_content("#no-runs").lower()
        assert "start an explore run on the runs page and come back" in advice
        assert page.get_attribute("nav.pages a[aria-current=page]", "href") == "demo.html"

        # -- runs through the REST API ------------------------------------------------------
        r = _post(
            url,
            "/api/runs",
            {
                "kind": "explore",
                "map": "tmaze",
                "seed": 2,
                "speed": "max",
                "params": {"steps": 30_000, "figures": False},
            },
        )
        assert r.status_code == 201, r.text
        explore = r.json()["id"]
        _finish(url, explore)
        r = _post(
            url,
            "/api/runs",
            {
                "kind": "navigate",
                "map": "tmaze",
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
        assert r.status_code == 201, r.text
        navigate = r.json()["id"]
        _finish(url, navigate)

        # -- pick the run and a unit: the activation map appears ------------------------------
        page.goto(url + "/demo.html")
        page.wait_for_function("() => window.demoState && window.demoState.ready", timeout=30_000)
        page.select_option("#run-select", explore)
        page.wait_for_function(
            "id => demoState.ready && demoState.runId === id && demoState.activation", arg=explore
        )
        ids = page.evaluate("() => demoState.units.ids")
        assert len(ids) >= 4
        # The unit whose peak lies farthest from the walls (see test_demo_api: next to a wall
        # the try-and-undo climber can stop one step short of the top).
        grid = load_map("tmaze")
        clear = clearance_m(grid)
        best = None
        for u in ids:
            p = _get(url, f"/api/runs/{explore}/demo/activation?unit={u}")["peak"]
            room = clear[grid.world_to_cell(p["x"], p["y"])]
            if best is None or room > best[0]:
                best = (room, u, p)
        assert best is not None
        unit, peak = best[1], best[2]
        page.click(f".tile[data-unit='{unit}']")
        page.wait_for_function(
            "u => demoState.unit === u && demoState.activation && demoState.activation.unit === u"
            " && !demoState.activationLoading",
            arg=unit,
        )
        act = page.evaluate("() => demoState.activation")
        values = [v for v in act["activation"] if v is not None]
        assert len(values) == act["free"] > 1000
        assert 0 <= min(values) < max(values) <= 1 and max(values) == pytest.approx(
            act["max"], abs=1e-5
        )
        # The canvas really shows it: the map's pixel at the peak is coloured by the overlay.
        rgba = page.evaluate(
            """p => { const c = document.getElementById('map'), [x0,,, y1] = demoState.info.map.extent;
                const s = c.width / (demoState.info.map.extent[1] - x0);
                return Array.from(c.getContext('2d').getImageData(Math.round((p.x - x0) * s) + 12,
                  Math.round((y1 - p.y) * s), 1, 1).data); }""",
            peak,
        )
        assert rgba[3] == 255 and not (rgba[0] > 240 and rgba[1] > 240 and rgba[2] > 240), rgba
        assert page.text_content("#proto-id") == str(unit)
        assert page.locator("#neighbours button").count() >= 1
        shot(page, "demo-01-unit.png")

        page.click("#overlay-mode button[data-overlay=winner]")
        page.click("#heading-mode button[data-heading=robot]")
        page.wait_for_function(
            "() => demoState.activation.heading !== 'max' && !demoState.activationLoading"
        )
        assert page.evaluate("() => demoState.activation.headings") == 1
        shot(page, "demo-02-activation.png")
        page.click("#overlay-mode button[data-overlay=activation]")
        page.click("#heading-mode button[data-heading=max]")
        page.wait_for_function(
            "() => demoState.activation.heading === 'max' && !demoState.activationLoading"
        )

        # -- click to place the robot, then hill-climb (sampling) ------------------------------
        start = (peak["x"] + 0.8, peak["y"] - 0.1)
        pt = page.evaluate("([x, y]) => demoState.toClient(x, y)", list(start))
        page.mouse.click(pt["x"], pt["y"])
        page.wait_for_function(
            "([x, y]) => demoState.scan && Math.hypot(demoState.robot.x - x, demoState.robot.y - y) < 0.03",
            arg=list(start),
        )
        assert page.is_enabled("#hc-sampling")
        assert not page.is_enabled("#hc-learned")  # an explore run learned no HC options
        assert "no learned hill-climbing" in page.get_attribute("#hc-learned", "title")
        page.click("#hc-sampling")
        page.wait_for_function(
            "() => demoState.lastOption && demoState.lastOption.done && !demoState.animating",
            timeout=180_000,
        )
        res = page.evaluate("() => demoState.lastOption")
        assert res["kind"] == "HC_sampling" and res["feature"] == unit
        assert res["final_activation"] > res["trace"][0]
        end = res["end_pose_exact"]
        gains = _gains(url, explore, unit, end)
        assert len(gains) >= 3 and max(gains) <= 1e-9, gains  # a local maximum, numerically
        # The check can fail: the start of the climb is no local maximum.
        s = res["start_pose"]
        assert max(_gains(url, explore, unit, [s["x"], s["y"], math.radians(s["theta_deg"])])) > 0
        # The robot was moved there, and the page says why the climb stopped.
        robot = page.evaluate("() => demoState.robot")
        assert math.hypot(robot["x"] - end[0], robot["y"] - end[1]) < 1e-3
        assert "local maximum" in page.text_content("#local-max")
        assert "no improvement" in page.text_content("#result-cause")
        shot(page, "demo-03-hill-climb.png")

        # -- follow a trajectory ---------------------------------------------------------------
        pt = page.evaluate("() => demoState.toClient(5.0, 0.9)")
        page.mouse.move(pt["x"], pt["y"])
        page.mouse.down()
        up = page.evaluate("() => demoState.toClient(5.0, 2.0)")
        page.mouse.move(up["x"], up["y"], steps=5)  # drag: turn the robot to face up the stem
        page.mouse.up()
        page.wait_for_function(
            "() => demoState.scan && Math.abs(demoState.robot.theta_deg - 90) < 3 && !demoState.animating"
        )
        page.select_option("#tf-action", "0")
        assert "open-loop" in page.text_content("#tf-which")
        page.click("#tf-go")
        try:
            page.wait_for_function(
                "() => demoState.lastOption.kind === 'TF_macro' && demoState.lastOption.done",
                timeout=180_000,
            )
        except Exception:  # say what the page showed (a flake seen once in CI under load)
            shot(page, "demo-04-tf-timeout.png")
            seen = page.evaluate(
                "() => ({title: document.querySelector('#result-title').textContent,"
                " cause: document.querySelector('#result-cause').textContent,"
                " kind: demoState.lastOption && demoState.lastOption.kind,"
                " done: demoState.lastOption && demoState.lastOption.done,"
                " animating: demoState.animating, robot: demoState.robot,"
                " disabled: document.querySelector('#tf-go').disabled})"
            )
            raise AssertionError(f"the TF run never finished on the page: {seen}") from None
        tf = page.evaluate("() => demoState.lastOption")
        assert tf["end_pose"]["y"] > 1.2
        cause = page.text_content("#result-cause")
        assert "Why it stopped" in cause and ("winner changed" in cause or "stalled" in cause)
        shot(page, "demo-04-tf.png")

        # -- step a learned A1 policy -----------------------------------------------------------
        page.select_option("#run-select", navigate)
        page.wait_for_function("id => demoState.ready && demoState.runId === id", arg=navigate)
        page.click("#policy-reset")
        page.wait_for_function("() => demoState.policy.session && !demoState.animating")
        for k in range(3):
            if page.evaluate("() => demoState.policy.done"):
                break
            page.click("#policy-step")
            page.wait_for_function(
                "n => demoState.policy.rows.length === n && !demoState.animating", arg=k + 1
            )
        rows = page.evaluate("() => demoState.policy.rows")
        assert rows and all(r["label"].startswith("TF_") for r in rows)
        table = page.text_content("#policy-table")
        assert "TF_" in table and "HC_" in table and "unit" in table
        assert page.locator("#policy-table tbody tr").count() == len(rows)
        shot(page, "demo-05-policy.png")

        # -- the A2 overlay: places, paths and gateways of this policy (Sec. 7.2.2) -------------
        page.check("#places-show")
        page.wait_for_function("() => window.demoPlaces.doc !== null")
        doc = page.evaluate("() => window.demoPlaces.doc")
        assert doc["gateways"] and doc == _get(lab_url, f"/api/runs/{navigate}/demo/places")
        assert "gateway" in page.text_content("#places-caption")
        # The gateways' squares are drawn where the API puts them: the pixel at a gateway's
        # pose is its yellow (unless the robot, drawn last, stands on it).
        colours = page.evaluate(
            """(gs) => { const c = document.querySelector('#map');
              const [x0, x1, , y1] = demoState.info.map.extent; const s = c.width / (x1 - x0);
              return gs.map((p) => Array.from(c.getContext('2d').getImageData(
                Math.round((p.x - x0) * s), Math.round((y1 - p.y) * s), 1, 1).data)); }""",
            [g["pose"] for g in doc["gateways"] if g["pose"]],
        )
        shot(page, "demo-05b-places.png")
        yellow = [c for c in colours if c[0] > 200 and c[1] > 170 and c[2] < 120]
        assert len(yellow) >= max(1, len(colours) - 1), colours
        page.uncheck("#places-show")
        assert page.text_content("#places-caption") == ""

        # -- the guided tour --------------------------------------------------------------------
        page.click("#tour-open")
        n = page.evaluate("() => demoState.tour.length")
        assert 4 <= n <= 6
        seen = []
        for k in range(n):
            page.wait_for_function("k => demoState.tourStep === k", arg=k)
            seen.append(page.text_content("#tour-title"))
            assert page.locator(".tour-focus").count() == 1
            if k == 3:
                shot(page, "demo-06-tour.png")
            page.click("#tour-next")
        assert page.evaluate("() => demoState.tourStep") is None
        assert page.is_hidden("#tour")
        text = " ".join(seen).lower()
        for idea in ("senses", "prototype", "distinctive state", "high-level actions"):
            assert idea in text, seen

        # -- an A2 policy whose options were re-learned over A0 (Sec. 7.2.2, last paragraph) --
        body = {"a1_run": navigate, "episodes": 1, "a0_options": True, "a0_trace_episodes": 1}
        r = _post(
            url,
            "/api/runs",
            {"kind": "a2", "map": "tmaze", "seed": 3, "params": {**body, "a0_episodes": 1}},
        )
        assert r.status_code == 201, r.text
        a2 = r.json()["id"]
        _finish(url, a2, timeout=180)
        page.goto(f"{url}/demo.html?run={a2}")  # the page lists the runs when it loads
        page.wait_for_function("id => demoState.ready && demoState.runId === id", arg=a2)
        page.click("#policy-reset")
        page.wait_for_function("() => demoState.policy.session && !demoState.animating")
        assert "with primitive actions" in page.text_content("#policy-hint")
        page.click("#policy-step")
        page.wait_for_function("() => demoState.policy.rows.length === 1 && !demoState.animating")
        row = page.evaluate("() => demoState.policy.rows[0]")
        if row["a2"]["kind"] != "a1":  # a gateway or path option: no A1 action inside
            assert "of primitive actions" in row["label"] and row["a2"]["a1_actions"] == 0, row
        page.wait_for_function("() => document.querySelectorAll('#policy-table tbody tr').length")
        assert row["label"] in page.text_content("#policy-table")
        shot(page, "demo-07-a2-over-a0.png")
    finally:
        page.close()
