"""Extra sensors of the navigation learner (Ch. 6): the eight-point compass and coarse (x, y) bins.

Compass: the heading quantised to 8 sectors of 45 degrees centred on the compass points,
``sector = floor((theta + pi/8) / (pi/4)) mod 8``: 0 = east (+x), 1 = north-east, 2 = north,
... 7 = south-east (counter-clockwise).

Position bins (Sec. 6.3: "ten-meter bins"): ``(floor((x - x0) / b), floor((y - y0) / b))``
with ``(x0, y0)`` the map's lower-left corner and ``b`` the bin size in metres.
"""

from __future__ import annotations

import math

import numpy as np

COMPASS_POINTS = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")


def compass(theta: np.ndarray | float) -> np.ndarray:
    """Eight-point compass sector (0 = east, counter-clockwise) of headings in radians.

    A single float (e.g. ``poses[0, 2]``) takes a scalar path, the same arithmetic without
    numpy's per-call overhead (the env shell calls this every step), and returns an int64.
    """
    if isinstance(theta, float):  # np.float64 too
        return np.int64(math.floor((theta + math.pi / 8) / (math.pi / 4)) % 8)
    sector = np.floor((np.asarray(theta) + np.pi / 8) / (np.pi / 4)).astype(np.int64)
    return np.mod(sector, 8)


def xy_bins(xy: np.ndarray, origin: tuple[float, float], bin_size: float) -> np.ndarray:
    """(..., 2) positions in metres -> (..., 2) integer bin indices of ``bin_size`` metres."""
    if not bin_size > 0:
        raise ValueError(f"bin size must be positive, got {bin_size}")
    xy = np.asarray(xy, dtype=np.float64)
    return np.floor((xy - np.asarray(origin)) / bin_size).astype(np.int64)
