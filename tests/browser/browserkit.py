"""Helpers shared by the real-browser tests (imported as ``browserkit``; fixtures are in
``conftest.py``).

- ``CHROMIUM``, ``CHROMIUM_ARGS``: Debian's chromium, headless, no downloads;
- ``Lab``: a running ``soda serve`` (``url``, ``data``, ``output``: its log so far);
- ``shot(page, "name.png")``: a full-page screenshot in ``test-artifacts/`` (gitignored;
  look at them);
- ``close_software_rendering_notice(frame)``: hide viser's SwiftShader notice.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--disable-component-update",
    "--disable-sync",
]


@dataclass
class Lab:
    """A running ``soda serve``: where it answers and where it keeps its data."""

    url: str
    data: Path
    output: list[str] = field(default_factory=list)


def close_software_rendering_notice(frame: object) -> None:
    """Headless chromium renders with SwiftShader; viser says so in a notice over the scene.

    A user with a GPU never sees it; screenshots are clearer without it.
    """
    with contextlib.suppress(Exception):  # cosmetic only
        frame.evaluate(  # type: ignore[attr-defined]
            "() => { const n = document.getElementById('webgl-software-rendering');"
            " if (n) n.style.display = 'none'; }"
        )


def shot(page: object, name: str) -> Path:
    """Save a full-page screenshot of ``page`` as ``test-artifacts/name``."""
    ARTIFACTS.mkdir(exist_ok=True)
    for frame in page.frames:  # type: ignore[attr-defined]
        if "/viser/" in frame.url:
            close_software_rendering_notice(frame)
    path = ARTIFACTS / name
    page.screenshot(path=str(path), full_page=True)  # type: ignore[attr-defined]
    return path
