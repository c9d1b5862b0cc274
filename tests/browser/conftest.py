"""Fixtures shared by the real-browser tests (helpers: ``browserkit``).

- ``browser``: a headless chromium driven by Playwright;
- ``lab``: a ``soda serve`` subprocess on a free port with a temporary data folder (a
  ``browserkit.Lab``), one per test module; ``lab_url``: its URL.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
from browserkit import CHROMIUM, CHROMIUM_ARGS, ROOT, Lab

PAGE_TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is missing (apt-get install chromium; .ci/run does it)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="the playwright package is missing"
    )
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield _PatientBrowser(b)
        b.close()


class _PatientBrowser:
    """The browser, whose pages wait up to ``PAGE_TIMEOUT_MS`` (Playwright's default, 30 s,
    is short for a software-rendering chromium sharing two cores with a test worker)."""

    def __init__(self, browser: object) -> None:
        self._browser = browser

    def new_page(self, **kw: object) -> object:
        page = self._browser.new_page(**kw)  # type: ignore[attr-defined]
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        return page

    def __getattr__(self, name: str) -> object:
        return getattr(self._browser, name)


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    pytest.importorskip("viser", reason="viser is missing: `soda serve` would have no scene")
    data = tmp_path_factory.mktemp("lab-data")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "soda.cli", "serve", "--port", "0", "--data", str(data)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    lines: list[str] = []
    url = None
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    while time.monotonic() < deadline and url is None:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            url = m.group(1)
    if url is None:
        proc.kill()
        pytest.fail("soda serve did not print its URL:\n" + "".join(lines))
    # Keep draining its output so the pipe never fills.
    threading.Thread(target=lambda: [lines.append(x) for x in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    try:
        yield Lab(url=url, data=data, output=lines)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def lab_url(lab: Lab) -> str:
    return lab.url
