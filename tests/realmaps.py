"""The real floor maps of ../shared/maps used by tests: where they live and how each loads
(imported as ``realmaps``; a plain module, not a conftest, so that it never collides with
``tests/browser/conftest.py``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# (file, load_map arguments, expected width and height in metres, tolerance in metres).
# The resolutions are those ../shared/maps/README.md gives; SLAM maps need unknown-as-wall
# plus a small closing, Stage's hospital (1 px walls) needs thickening.
REAL_MAPS = [
    (
        "aces.pgm",
        {"resolution": 0.05, "unknown_as_wall": True, "close_gaps_m": 0.1},
        (56.45, 56.7),
        0.01,
    ),
    (
        "intel.pgm",
        {"resolution": 0.05, "unknown_as_wall": True, "close_gaps_m": 0.1},
        (44.4, 42.4),
        0.01,
    ),
    ("willow-full.pgm", {"resolution": 0.1}, (54.0, 58.7), 0.01),
    ("willow-erratic.world", {}, (58.7, 54.0), 0.15),  # rotated by 90 degrees
    ("everything.world", {"thicken_m": 0.05}, (40.0, 18.0), 0.05),
    ("autolab.world", {}, (20.0, 20.0), 0.05),
    ("GDC3.vectormap.txt", {}, (88.0 + 1.0, 56.06 + 1.0), 0.1),  # plus 2 x 0.5 m margin
]


def shared_maps_folder() -> Path:
    """``../shared/maps`` beside the checkout (CI has it there); ``$SODA_SHARED_MAPS`` overrides."""
    env = os.environ.get("SODA_SHARED_MAPS")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "maps"


def shared_maps_dir() -> Path:
    folder = shared_maps_folder()
    if not folder.is_dir():
        pytest.skip(f"shared maps folder {folder} is absent (set SODA_SHARED_MAPS to point at it)")
    return folder
