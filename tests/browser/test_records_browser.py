"""Real-browser tests of runs as records (issue 16): naming, tagging, filtering, deleting
(a live run's 409), the link to one run, the compare view with three runs and the A1-vs-A0
view, on a real ``soda serve`` with tiny runs made through the API.

Screenshots land in ``test-artifacts/records-*.png`` (gitignored); look at them.
"""

from __future__ import annotations

import json
import time

import pytest
from browserkit import CHROMIUM, shot

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(),
        reason="/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)",
    ),
]
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")
httpx = pytest.importorskip("httpx")

ENDED = ("finished", "failed", "stopped", "interrupted")


def _call(url: str, method: str, path: str, **kw: object) -> httpx.Response:
    return httpx.request(method, url.rstrip("/") + path, timeout=30, **kw)


def _wait(url: str, run_id: str, statuses: tuple[str, ...], timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        row = _call(url, "GET", f"/api/runs/{run_id}").json()
        if row["status"] in statuses:
            return row
        assert time.monotonic() < deadline, f"run {run_id} never became {statuses}: {row}"
        time.sleep(0.3)


def _create(url: str, **body: object) -> str:
    r = _call(url, "POST", "/api/runs", json={"map": "tmaze", **body})
    assert r.status_code == 201, r.text
    return r.json()["id"]


@pytest.fixture(scope="module")
def runs(lab_url: str) -> dict[str, str]:
    """A GNG (explore, 3000 steps) and three finished navigate runs on it: A1 x 2 seeds, A0."""
    gng = _create(lab_url, kind="explore", seed=1, params={"steps": 3000, "figures": False})
    _wait(lab_url, gng, ENDED)
    nav = {"gng_run": gng, "episodes": 4, "max_steps": 300, "figures": False}
    out = {
        "gng": gng,
        "a1_s1": _create(
            lab_url,
            kind="navigate",
            seed=1,
            name="A1 seed 1",
            tags=["class"],
            params={**nav, "condition": "A1"},
        ),
        "a1_s2": _create(
            lab_url,
            kind="navigate",
            seed=2,
            name="A1 seed 2",
            tags=["class"],
            params={**nav, "condition": "A1"},
        ),
        "a0": _create(
            lab_url,
            kind="navigate",
            seed=1,
            name="A0 baseline",
            tags=["baseline"],
            params={**nav, "condition": "A0"},
        ),
    }
    for key in ("a1_s1", "a1_s2", "a0"):
        assert _wait(lab_url, out[key], ENDED)["status"] == "finished"
    return out


def _page(browser: object, url: str, path: str = "") -> object:
    """The lab page without the live scene's client (these tests do not look at it, and a
    software-rendered scene costs a core on a loaded machine)."""
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    page.route("**/viser/**", lambda route: route.abort())
    page.goto(url.rstrip("/") + "/" + path.lstrip("/"))
    page.wait_for_selector("#runs li")
    return page


def _row(page: object, run_id: str) -> object:
    return page.locator(f'#runs li[data-id="{run_id}"]')  # type: ignore[attr-defined]


def test_name_tag_filter_and_edit(browser: object, lab_url: str, runs: dict[str, str]) -> None:
    page = _page(browser, lab_url)
    try:
        # A new run named and tagged from the form.
        page.select_option("#f-kind", "walk")
        page.fill("#f-steps", "50")
        page.fill("#f-name", "my first walk")
        page.fill("#f-tags", "demo, week 1")
        page.click("#start-btn")
        page.wait_for_function(
            "() => [...document.querySelectorAll('#runs li .title')].some(t => t.textContent === 'my first walk')"
        )
        # The run's id from its row: the list can show it before the start's reply selects it.
        walk = page.evaluate(
            "() => [...document.querySelectorAll('#runs li')]"
            ".find(li => li.querySelector('.title').textContent === 'my first walk').dataset.id"
        )
        row = _call(lab_url, "GET", f"/api/runs/{walk}").json()
        assert row["name"] == "my first walk" and row["tags"] == ["demo", "week 1"]
        # The list's filters: tag, kind, status.
        page.select_option("#flt-tag", "class")
        page.wait_for_function("() => document.querySelectorAll('#runs li').length === 2")
        shown = set(page.eval_on_selector_all("#runs li", "els => els.map(e => e.dataset.id)"))
        assert shown == {runs["a1_s1"], runs["a1_s2"]}
        assert "2 of" in page.text_content("#flt-count")
        page.select_option("#flt-tag", "")
        page.select_option("#flt-kind", "explore")
        page.wait_for_function("() => document.querySelectorAll('#runs li').length === 1")
        assert page.eval_on_selector("#runs li", "e => e.dataset.id") == runs["gng"]
        page.click("#flt-clear")
        page.wait_for_function("() => document.querySelectorAll('#runs li').length >= 5")
        # Rename and retag the selected run; the server keeps it.
        _row(page, runs["a0"]).locator(".title").click()
        page.fill("#rec-name", "A0, the baseline")
        page.fill("#rec-tags", "baseline, thesis")
        page.click("#rec-save")
        page.wait_for_function("() => document.querySelector('#rec-msg').textContent === 'Saved.'")
        row = _call(lab_url, "GET", f"/api/runs/{runs['a0']}").json()
        assert row["name"] == "A0, the baseline" and row["tags"] == ["baseline", "thesis"]
        assert "thesis" in _row(page, runs["a0"]).locator(".tags").text_content()
        # The tag chip filters the list.
        _row(page, runs["a0"]).locator(".tag", has_text="thesis").click()
        page.wait_for_function("() => document.querySelectorAll('#runs li').length === 1")
        shot(page, "records-name-tag-filter.png")
    finally:
        page.close()


def test_link_restores_the_selection(browser: object, lab_url: str, runs: dict[str, str]) -> None:
    page = _page(browser, lab_url, f"/?run={runs['a1_s2']}")
    try:
        page.wait_for_function(f"() => window.sodaLab.state.selected === '{runs['a1_s2']}'")
        assert page.text_content("#sel-status") == "finished"
        assert page.input_value("#rec-name") == "A1 seed 2"
        # The half-filled new-run form comes back after the reload, as the selection does.
        page.wait_for_function("() => document.querySelector('#f-kind').options.length > 1")
        page.select_option("#f-kind", "navigate")
        page.select_option("#f-condition", "A0")
        page.fill("#f-episodes", "37")
        page.fill("#f-max-steps", "1234")
        page.fill("#f-tags", "kept, form")
        page.reload()
        page.wait_for_function(f"() => window.sodaLab.state.selected === '{runs['a1_s2']}'")
        assert f"?run={runs['a1_s2']}" in page.text_content("#rec-link")
        page.wait_for_function("() => document.querySelector('#f-kind').value === 'navigate'")
        page.wait_for_function("() => document.querySelector('#f-episodes').value === '37'")
        assert page.input_value("#f-condition") == "A0"
        assert page.input_value("#f-max-steps") == "1234"
        assert page.input_value("#f-tags") == "kept, form"
        assert page.is_visible("#f-condition") and not page.is_visible("#f-steps")
        # Selecting another run puts it in the address bar.
        _row(page, runs["a1_s1"]).locator(".title").click()
        page.wait_for_function(f"() => location.search.includes('run={runs['a1_s1']}')")
        # An explore run says how much of the floor its walk reached.
        _row(page, runs["gng"]).locator(".title").click()
        page.wait_for_function(
            "() => /coverage: the walk has reached \\d+ % of the floor/.test(document.querySelector('#sel-desc').textContent)"
        )
    finally:
        page.close()


def _start_from_the_form(page: object) -> str:
    """Press Start; the id of the run ``POST /api/runs`` created."""
    with page.expect_response(  # type: ignore[attr-defined]
        lambda r: r.request.method == "POST" and r.url.endswith("/api/runs")
    ) as made:
        page.click("#start-btn")  # type: ignore[attr-defined]
    assert made.value.status == 201, made.value.text()
    return made.value.json()["id"]


def test_an_a2_run_over_the_oracle_a1_from_the_form(
    browser: object, lab_url: str, runs: dict[str, str]
) -> None:
    """A navigate run over A1-oracle started from the form, then an A2 run on it: the A1-run
    picker offers it by its condition, and the A2 agent's A1 layer is the oracle's."""
    page = _page(browser, lab_url)
    try:
        page.wait_for_function("() => document.querySelector('#f-kind option[value=a2]')")
        page.select_option("#f-kind", "navigate")
        page.select_option("#f-condition", "A1-oracle")
        assert "sampling climber" in page.text_content("#condition-hint")
        page.select_option("#f-gng-run", runs["gng"])
        page.fill("#f-episodes", "2")
        page.fill("#f-max-steps", "300")
        oracle = _start_from_the_form(page)
        row = _wait(lab_url, oracle, ENDED)
        assert row["status"] == "finished" and row["config"]["condition"] == "A1-oracle", row
        page.select_option("#f-kind", "a2")
        option = f"#f-a1-run option[value='{oracle}']"
        page.wait_for_selector(option, state="attached")
        assert "A1-oracle" in page.text_content(option)
        page.select_option("#f-a1-run", oracle)
        page.fill("#f-episodes", "1")
        a2 = _start_from_the_form(page)
        shot(page, "records-a2-over-the-oracle.png")
        assert _wait(lab_url, a2, ENDED)["status"] == "finished"
        doc = _call(lab_url, "GET", f"/api/runs/{a2}/artifacts/a2.json").json()
        assert doc["a1_run"] == oracle and doc["a1_condition"] == "A1-oracle", doc
    finally:
        page.close()


def test_delete_with_confirm_and_409_for_a_live_run(browser: object, lab_url: str) -> None:
    live = _create(
        lab_url, kind="walk", seed=5, speed="max", name="to delete", params={"steps": 10_000_000}
    )
    deadline = time.monotonic() + 120
    while _call(lab_url, "GET", f"/api/runs/{live}").json()["progress"].get("steps", 0) <= 600:
        assert time.monotonic() < deadline, "the walk never passed 600 steps"
        time.sleep(0.3)
    page = _page(browser, lab_url, f"/?run={live}")
    dialogs: list[str] = []

    def answer(accept: bool):
        def handle(d: object) -> None:
            dialogs.append(d.message)  # type: ignore[attr-defined]
            d.accept() if accept else d.dismiss()  # type: ignore[attr-defined]

        return handle

    try:
        page.wait_for_function(f"() => window.sodaLab.state.selected === '{live}'")
        assert page.is_disabled("#rec-delete")  # a running run cannot be deleted
        status = page.evaluate(
            f"() => fetch('/api/runs/{live}', {{method: 'DELETE'}}).then(r => r.status)"
        )
        assert status == 409
        assert _call(lab_url, "GET", f"/api/runs/{live}").status_code == 200
        # Stopping a long run asks first: declined, it goes on; accepted, it stops.
        page.once("dialog", answer(False))
        page.click('#control-card [data-cmd="stop"]')
        page.wait_for_function("() => true")
        assert _call(lab_url, "GET", f"/api/runs/{live}").json()["status"] == "running"
        page.once("dialog", answer(True))
        page.click('#control-card [data-cmd="stop"]')
        page.wait_for_function(
            "() => document.querySelector('#sel-status').textContent === 'stopped'"
        )
        assert any("for good" in m for m in dialogs), dialogs
        # Deleting asks too: declined, the run stays; accepted, it is gone with its folder.
        page.once("dialog", answer(False))
        page.click("#rec-delete")
        assert _call(lab_url, "GET", f"/api/runs/{live}").status_code == 200
        page.once("dialog", answer(True))
        page.click("#rec-delete")
        page.wait_for_function(f"() => !document.querySelector('#runs li[data-id=\"{live}\"]')")
        assert _call(lab_url, "GET", f"/api/runs/{live}").status_code == 404
        assert sum("Delete" in m for m in dialogs) == 2, dialogs
        assert "?run=" not in page.evaluate("() => location.search")
        assert f"Run {live} deleted" in page.text_content("#sel-none")
        shot(page, "records-deleted.png")
    finally:
        page.close()


def test_compare_three_runs(browser: object, lab_url: str, runs: dict[str, str]) -> None:
    page = _page(browser, lab_url)
    try:
        for key in ("a1_s1", "a1_s2", "a0"):
            _row(page, runs[key]).locator("input.pick").check()
        assert "3 runs chosen" in page.text_content("#cmp-count")
        page.fill("#cmp-smooth", "2")
        page.click("#cmp-go")
        page.wait_for_function(
            "() => !/^(Loading|$)/.test(document.querySelector('#cmp-msg').textContent)"
        )
        msg = page.text_content("#cmp-msg")
        assert page.locator('#cmp-charts figure[data-key="episode_steps"]').count() == 1, msg
        steps = page.locator('#cmp-charts figure[data-key="episode_steps"]')
        # Three runs, one mean line for the two A1 seeds, and its s.e. band.
        assert steps.locator("polyline.series").count() == 4
        assert steps.locator("polygon.band").count() == 1
        keys = page.eval_on_selector_all("#cmp-charts figure", "els => els.map(e => e.dataset.key)")
        assert {"episode_steps", "a1_actions", "success"} <= set(keys)
        legend = page.text_content(".cmp-legend")
        assert "navigate A1 · tmaze" in legend and "navigate A0 · tmaze" in legend
        csv_href = page.get_attribute("#cmp-csv", "href")
        r = _call(lab_url, "GET", csv_href)
        assert r.status_code == 200 and r.text.startswith("key,episode,")
        page.locator("#compare-card").scroll_into_view_if_needed()
        shot(page, "records-compare.png")
    finally:
        page.close()


def test_a1_beside_a0(browser: object, lab_url: str, runs: dict[str, str]) -> None:
    page = _page(browser, lab_url)
    try:
        _row(page, runs["a1_s1"]).locator("input.pick").check()
        _row(page, runs["a0"]).locator("input.pick").check()
        assert page.is_enabled("#cmp-a1a0")
        page.click("#cmp-a1a0")
        page.wait_for_selector(
            "#a1a0-body figure.episode-map[data-condition='A0']", timeout=180_000
        )
        maps = page.eval_on_selector_all(
            "#a1a0-body figure.episode-map",
            "els => els.map(e => [e.dataset.condition, +e.dataset.decisions, +e.dataset.steps])",
        )
        by = {c: (d, s) for c, d, s in maps}
        assert set(by) == {"A1", "A0"}
        assert by["A0"][0] == by["A0"][1]  # A0: one decision per primitive step
        assert by["A1"][0] < by["A1"][1]  # A1: an action covers many primitive steps
        charts = page.eval_on_selector_all(
            "#a1a0-body figure.chart[data-key]", "els => els.map(e => e.dataset.key)"
        )
        assert charts == ["episode_steps", "a1_actions"]
        assert "High-level actions shrink the task" in page.text_content(".a1a0-summary")
        page.locator("#a1a0-card").scroll_into_view_if_needed()
        shot(page, "records-a1-vs-a0.png")
    finally:
        page.close()


def test_the_scene_overlays_an_a1_runs_places(
    browser: object, lab_url: str, runs: dict[str, str]
) -> None:
    """The scene card's button draws the selected A1 run's places, paths and gateways in the
    live scene (POST /api/scene/places) and says what it drew; an A0 run is told why not."""
    page = _page(browser, lab_url)
    try:
        _row(page, runs["a1_s1"]).click()
        page.wait_for_function("() => !document.querySelector('#scene-places').disabled")
        assert page.text_content("#scene-places").startswith("Overlay")
        page.click("#scene-places")
        page.wait_for_function(  # the answer, not the "Building ..." note
            "() => document.querySelector('#scene-places-msg').textContent.startsWith('Run ')",
            timeout=120_000,
        )
        msg = page.text_content("#scene-places-msg")
        assert msg.startswith(f"Run {runs['a1_s1']}:") and "place" in msg, msg
        assert page.get_attribute("#scene-places", "aria-pressed") == "true"
        assert page.text_content("#scene-places").startswith("Hide")
        held = _call(lab_url, "GET", "/api/scene").json()
        assert held["places_run"] == runs["a1_s1"] and held["run_id"] == runs["a1_s1"]
        page.locator(".scene-card").scroll_into_view_if_needed()
        shot(page, "records-scene-places.png")
        _row(page, runs["a0"]).click()  # another run: the button offers to overlay it
        page.wait_for_function(
            "() => document.querySelector('#scene-places').textContent.startsWith('Overlay')"
        )
        page.click("#scene-places")
        page.wait_for_function(
            "() => document.querySelector('#scene-places-msg').textContent.includes('only an A1')"
        )
        assert "A0 navigate run" in page.text_content("#scene-places-msg")
        _row(page, runs["a1_s1"]).click()  # its own run again: the overlay is still held
        page.wait_for_function(
            "() => document.querySelector('#scene-places').textContent.startsWith('Hide')"
        )
        page.click("#scene-places")
        page.wait_for_function(
            "() => document.querySelector('#scene-places').textContent.startsWith('Overlay')"
        )
        assert _call(lab_url, "GET", "/api/scene").json()["places_run"] is None
    finally:
        page.close()


def test_editor_says_the_name_rule_and_refuses_a_case_clash(browser: object, lab_url: str) -> None:
    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        page.goto(lab_url.rstrip("/") + "/editor.html")
        page.wait_for_function("() => window.editorState && window.editorState.ready")
        page.fill("#f-name", "../evil")
        page.click("#save-btn")
        page.wait_for_function(
            "() => /not allowed/.test(document.querySelector('#save-msg').textContent)"
        )
        msg = page.text_content("#save-msg")
        assert "letters, digits, '_' or '-'" in msg and "Method Not Allowed" not in msg, msg
        page.fill("#f-name", "TMaze")
        page.click("#save-btn")
        page.wait_for_function(
            "() => /letter case/.test(document.querySelector('#save-msg').textContent)"
        )
        assert "'tmaze'" in page.text_content("#save-msg")
        # A message over the canvas never moves it (a click would land off where it aimed).
        top_js = "() => document.querySelector('#map-canvas').getBoundingClientRect().top + window.scrollY"
        page.click('#tools [data-tool="start"]')
        top = page.evaluate(top_js)
        wall = page.evaluate("() => window.editorState.toClient(0.0, 4.0)")  # the left wall
        page.mouse.click(wall["x"], wall["y"])
        page.wait_for_function("() => /Refused/.test(document.querySelector('#msg').textContent)")
        assert page.evaluate(top_js) == top
        shot(page, "records-editor-name-rule.png")
    finally:
        page.close()


def test_lab_presentation_mode_fits_1280x720(
    browser: object, lab_url: str, runs: dict[str, str]
) -> None:
    page = browser.new_page(viewport={"width": 1280, "height": 720})  # type: ignore[attr-defined]
    try:
        page.goto(lab_url.rstrip("/") + f"/?run={runs['a1_s1']}&present=1")
        page.wait_for_function(f"() => window.sodaLab.state.selected === '{runs['a1_s1']}'")
        assert page.evaluate("() => document.body.classList.contains('present')")
        page.wait_for_timeout(500)
        sizes = page.evaluate(
            "() => [document.documentElement.scrollHeight, document.documentElement.scrollWidth]"
        )
        page.wait_for_timeout(2000)  # the scene fades in
        shot(page, "records-lab-presentation-1280x720.png")
        assert sizes[0] <= 720 and sizes[1] <= 1280, sizes
        for sel in (
            "#runs",
            '#control-card [data-cmd="pause"]',
            '#control-card [data-cmd="stop"]',
            "#sel-speeds",
            "#scene",
        ):
            box = page.locator(sel).bounding_box()
            assert box is not None and box["y"] + box["height"] <= 721, (sel, box)
        # The camera is locked: the scene takes no pointer input, and says so.
        assert (
            page.evaluate("() => getComputedStyle(document.querySelector('#scene')).pointerEvents")
            == "none"
        )
        assert page.is_visible("#scene-lock")
        assert float(page.evaluate("() => getComputedStyle(document.body).fontSize")[:-2]) >= 16
        page.click("#present-toggle")
        assert (
            page.evaluate("() => getComputedStyle(document.querySelector('#scene')).pointerEvents")
            == "auto"
        )
        assert "present" not in page.evaluate("() => location.search")
    finally:
        page.close()


def test_a_preparing_run_says_so(browser: object, lab_url: str, runs: dict[str, str]) -> None:
    """While a worker compiles (a first run), the list and the run's card say "preparing".
    The server's answer is altered here (numba's cache is warm, so no run stays preparing)."""
    target = runs["a1_s2"]

    def preparing(route: object) -> None:
        resp = route.fetch()  # type: ignore[attr-defined]
        doc = resp.json()
        for r in doc["runs"]:
            if r["id"] == target:
                r["status"] = "running"
                r["progress"] = {**r["progress"], "preparing": True, "steps": 0}
        route.fulfill(response=resp, body=json.dumps(doc))  # type: ignore[attr-defined]

    page = browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
    try:
        page.route("**/viser/**", lambda route: route.abort())
        page.route("**/api/runs", preparing)
        page.goto(lab_url.rstrip("/") + "/")
        page.wait_for_selector(f'#runs li[data-id="{target}"]')
        sub = page.text_content(f'#runs li[data-id="{target}"] .sub')
        assert "preparing (compiling, first run only)" in sub, sub
        # Selected without opening its event stream (which would tell the real status).
        page.evaluate(f"() => {{ window.sodaLab.state.selected = '{target}'; }}")
        page.wait_for_function(
            "() => document.querySelector('#sel-steps').textContent === 'preparing…'"
        )
    finally:
        page.close()
