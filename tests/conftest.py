"""Fixtures shared by the test modules (the browser tests have their own, tests/browser/)."""

from __future__ import annotations

import pytest

from soda.sim.mapio import load_map


@pytest.fixture(scope="module")
def tmaze():
    """The built-in T-Maze (a fresh grid per module: a test may change its meta)."""
    return load_map("tmaze")
