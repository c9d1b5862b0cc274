"""The access token in a real browser (issue 13, item 8): it arrives once in the address and
never travels in a URL again.

A ``soda serve --token T --no-scene`` subprocess; chromium opens the printed ``/?token=T``.
The page must strip the token from the address bar, every later request (REST, events,
links) must carry no ``token=``, and the lab must keep working, also after a reload with
the bare address (the cookie the first answer set carries the token).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from browserkit import CHROMIUM, ROOT

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is missing"),
]
pytest.importorskip("playwright.sync_api", reason="the playwright package is missing")

TOKEN = "t0ken-for-the-browser-test"


def test_token_leaves_the_address_bar_and_no_url_carries_it(
    browser: object, tmp_path: Path
) -> None:
    cmd = [
        sys.executable,
        "-m",
        "soda.cli",
        "serve",
        "--port",
        "0",
        "--data",
        str(tmp_path),
        "--token",
        TOKEN,
        "--no-scene",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        url = None
        deadline = time.monotonic() + 60
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            m = re.search(r"(http://127\.0\.0\.1:\d+/)\?token=", line)
            url = m.group(1) if m else None
        assert url, "soda serve did not print its URL"
        page = browser.new_page()  # type: ignore[attr-defined]
        seen: list[str] = []
        page.on("request", lambda req: seen.append(req.url))
        page.goto(url + "?token=" + TOKEN)
        page.wait_for_function(
            "() => document.querySelector('#health').textContent.startsWith('server ok')"
        )
        page.wait_for_function("() => document.querySelector('#f-map').options.length > 0")
        assert "token" not in page.url  # stripped from the address bar (and the history)
        later = [u for u in seen[1:] if "token=" in u]
        assert later == [], later  # REST calls carried it in the header or cookie, not the URL
        # A reload of the bare address still works: the cookie carries the token.
        page.goto(url)
        page.wait_for_function(
            "() => document.querySelector('#health').textContent.startsWith('server ok')"
        )
        assert all("token=" not in u for u in seen[1:])
        page.close()
        # And a browser without the cookie or the token is refused.
        fresh = browser.new_page()  # type: ignore[attr-defined]
        fresh.goto(url)
        assert "token" in (fresh.content() or "")  # the 401's message names the token
        fresh.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        if proc.stdout:
            proc.stdout.close()
