"""The laser range-finder (Sec. 4.1): 180 beams over the forward half-circle, 8 m range.

Beam layout (**decision**, Stage's): beam ``i`` points at ``theta - pi/2 + i * pi / 179``
relative to the robot's heading ``theta``, so beam 0 points to the robot's right, beam 179
to its left, and the end beams are exactly +-90 degrees (Stage spaces a ranger's samples
over the full field of view, endpoints included, i.e. 180/179 = 1.0056 degrees apart).
Beam 90 is half a spacing left of straight ahead.

Ranges (noise off) are exact for the occupancy grid: the distance from the robot's centre
to the first boundary of an OCCUPIED cell along the beam (see ``geometry``), or
``max_range`` when the beam meets none within it. A robot whose centre is inside an
occupied cell reads 0 on every beam.

Noise (spec decision on Stage's two-stage error): for a beam that hit something,

    r1 = round_q(r + N(0, sigma)),    r2 = round_q(r1 + N(0, sigma)),
    reading = clip(r2, 0, max_range)

with ``sigma = 10 mm`` and ``q = 1 mm``; max-range readings get no noise (as in Stage), nor
do the zeros of a laser placed inside a wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from soda.sim.rng import fill_normals


@dataclass(frozen=True)
class LaserParams:
    """The simulated range-finder; defaults are the thesis's robot (Sec. 4.1)."""

    n_beams: int = 180
    """Number of beams (Sec. 4.1)."""
    fov: float = math.pi
    """Field of view in radians, centred on the heading; beams span its two ends."""
    max_range: float = 8.0
    """Maximum range in metres (Sec. 4.1)."""
    noise_sigma: float = 0.010
    """Standard deviation of each of the two Gaussian error stages, metres."""
    noise_quantum: float = 0.001
    """Rounding step after each error stage, metres (millimetres, as Stage reports)."""

    def __post_init__(self) -> None:
        if self.n_beams < 2:
            raise ValueError(f"laser needs at least 2 beams, got {self.n_beams}")
        if not 0 < self.fov <= 2 * math.pi:
            raise ValueError(f"laser field of view must be in (0, 2 pi], got {self.fov}")
        if not self.max_range > 0:
            raise ValueError(f"laser max_range must be positive, got {self.max_range}")

    def beam_angles(self) -> np.ndarray:
        """(n_beams,) angles relative to the heading, radians, right to left."""
        return -self.fov / 2 + np.arange(self.n_beams) * (self.fov / (self.n_beams - 1))


@njit(cache=True, inline="always")
def _nearest_in_bucket(b, ox, oy, dx, dy, inv_dx, inv_dy, best, geo):
    """Nearest hit t < best among bucket b's segments (branch-free inner loops)."""
    h_start, h_c, h_lo, h_hi, v_start, v_c, v_lo, v_hi = geo[:8]
    for j in range(h_start[b], h_start[b + 1]):  # horizontal: y = c, x in [lo, hi]
        t = (h_c[j] - oy) * inv_dy
        xh = ox + t * dx
        if (t >= 0.0) & (t < best) & (xh >= h_lo[j]) & (xh <= h_hi[j]):
            best = t
    for j in range(v_start[b], v_start[b + 1]):  # vertical: x = c, y in [lo, hi]
        t = (v_c[j] - ox) * inv_dx
        yh = oy + t * dy
        if (t >= 0.0) & (t < best) & (yh >= v_lo[j]) & (yh <= v_hi[j]):
            best = t
    return best


@njit(cache=True, inline="always")
def cast_ray(ox, oy, dx, dy, max_range, geo):
    """Distance along unit direction (dx, dy) to the first wall segment, else max_range.

    Walks the bucket grid with Amanatides & Woo's traversal; stops as soon as the nearest
    hit found lies inside the bucket being left (later buckets can only hold farther hits).
    """
    bx0, by0, bsize, brows, bcols = geo[8:]
    inv_dx = 1.0 / dx if dx != 0.0 else math.inf
    inv_dy = 1.0 / dy if dy != 0.0 else math.inf
    ix = int(math.floor((ox - bx0) / bsize))
    iy = int(math.floor((oy - by0) / bsize))
    if ix < 0 or iy < 0 or ix >= bcols or iy >= brows:
        return max_range
    if dx > 0.0:
        step_x = 1
        tmax_x = ((ix + 1) * bsize + bx0 - ox) * inv_dx
        tdelta_x = bsize * inv_dx
    elif dx < 0.0:
        step_x = -1
        tmax_x = (ix * bsize + bx0 - ox) * inv_dx
        tdelta_x = -bsize * inv_dx
    else:
        step_x = 0
        tmax_x = math.inf
        tdelta_x = math.inf
    if dy > 0.0:
        step_y = 1
        tmax_y = ((iy + 1) * bsize + by0 - oy) * inv_dy
        tdelta_y = bsize * inv_dy
    elif dy < 0.0:
        step_y = -1
        tmax_y = (iy * bsize + by0 - oy) * inv_dy
        tdelta_y = -bsize * inv_dy
    else:
        step_y = 0
        tmax_y = math.inf
        tdelta_y = math.inf
    best = max_range
    while True:
        best = _nearest_in_bucket(iy * bcols + ix, ox, oy, dx, dy, inv_dx, inv_dy, best, geo)
        t_exit = min(tmax_x, tmax_y)
        if best <= t_exit or t_exit >= max_range:
            return best
        if tmax_x < tmax_y:
            ix += step_x
            tmax_x += tdelta_x
            if ix < 0 or ix >= bcols:
                return best
        else:
            iy += step_y
            tmax_y += tdelta_y
            if iy < 0 or iy >= brows:
                return best


@njit(cache=True)
def cell_is(grid, res, gx0, gy0, x, y, value):
    """Whether world point (x, y) lies in a cell of the given value (outside: False)."""
    col = int(math.floor((x - gx0) / res))
    row = int(math.floor((y - gy0) / res))
    if row < 0 or col < 0 or row >= grid.shape[0] or col >= grid.shape[1]:
        return False
    return grid[row, col] == value


@njit(cache=True, inline="always")
def cast_scan_buckets(x, y, theta, cos_b, sin_b, max_range, cells, res, gx0, gy0, walk, out):
    """The baseline kernel: every beam walks the buckets (``cast_ray``) on its own.

    ``walk`` is ``WallGeometry.walk_layout()``. Kept beside the segments-first kernel as
    the measured baseline of ``soda bench sim`` (``baseline_steps_per_s``).
    """
    if cell_is(cells, res, gx0, gy0, x, y, 1):
        out[:] = 0.0
        return
    ct = math.cos(theta)
    st = math.sin(theta)
    for b in range(cos_b.shape[0]):
        # Rotate the beam's offset direction by the heading.
        dx = ct * cos_b[b] - st * sin_b[b]
        dy = st * cos_b[b] + ct * sin_b[b]
        out[b] = cast_ray(x, y, dx, dy, max_range, walk)


@njit(cache=True, inline="always")
def fast_atan2(y, x):
    """atan2 to within 2e-6 rad (a degree-11 odd polynomial on the first octant).

    Only used to bound which beams can meet a segment; the hit itself is computed
    exactly, so the bound needs to be conservative, not exact (see ``SPAN_PAD``).
    """
    ax = abs(x)
    ay = abs(y)
    mx = max(ax, ay)
    if mx == 0.0:
        return 0.0
    z = min(ax, ay) / mx
    s = z * z
    r = z * (
        0.99997726
        + s
        * (-0.33262347 + s * (0.19354346 + s * (-0.11643287 + s * (0.05265332 - s * 0.01172120))))
    )
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    return -r if y < 0.0 else r


SPAN_PAD = 1e-4
"""Radians added on both sides of a segment's angular span: 50x ``fast_atan2``'s error
plus the rounding of a computed hit point seen from at least ``NEAR`` metres."""
NEAR = 1e-3
"""A segment closer than this (metres) to the laser is tested against every beam."""
_TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always")
def _hit_span(out, across, along, lo, hi, first, last, d_along, inv_across):
    """Beams first..last against one piece: t = (c - o_across) / d_across, hit in [lo, hi].

    The same arithmetic as ``_nearest_in_bucket`` (``across`` is c - o_across, ``along``
    the laser's coordinate along the piece), so every hit is bit-identical to the walk's.
    """
    for b in range(first, last + 1):  # a select, not a jump (measured 10-20 % faster)
        t = across * inv_across[b]
        h = along + t * d_along[b]
        o = out[b]
        out[b] = t if (t >= 0.0) & (t < o) & (h >= lo) & (h <= hi) else o


@njit(cache=True, inline="always")
def _piece(out, horizontal, x, y, c, lo, hi, reach, rel0, spacing, n_turn, dirs):
    """Intersect one piece with the beams of its angular span (all beams when very near).

    ``n_turn`` is the number of beam spacings in a full turn, rounded down.
    """
    n = out.shape[0]
    if horizontal:
        across = c - y
        along = x
        d_along, inv_across = dirs[0], dirs[3]
    else:
        across = c - x
        along = y
        d_along, inv_across = dirs[1], dirs[2]
    gap = min(max(along, lo), hi) - along
    d2 = across * across + gap * gap
    if d2 > reach * reach:
        return
    if d2 < NEAR * NEAR:
        _hit_span(out, across, along, lo, hi, 0, n - 1, d_along, inv_across)
        return
    half = 0.5 * (hi - lo)
    if half < 0.5 * math.sqrt(d2):
        # A short piece: its span lies within (pi / 2) * half / distance of its middle's
        # direction (the angle at the laser in the triangle laser-middle-end is acute,
        # so at most asin(half / |laser-end|) <= (pi / 2) * half / distance).
        mid = lo + half - along
        middle = fast_atan2(across, mid) if horizontal else fast_atan2(mid, across)
        spread = 0.5 * math.pi * half / math.sqrt(d2)
        start = middle - spread
        width = 2.0 * spread
    else:
        # Angles of the two ends, counter-clockwise from the first to the second; a piece
        # that does not contain the laser subtends less than pi.
        if horizontal:
            a_lo = fast_atan2(across, lo - x)
            a_hi = fast_atan2(across, hi - x)
            start, end = (a_hi, a_lo) if across > 0.0 else (a_lo, a_hi)
        else:
            a_lo = fast_atan2(lo - y, across)
            a_hi = fast_atan2(hi - y, across)
            start, end = (a_lo, a_hi) if across > 0.0 else (a_hi, a_lo)
        width = end - start
        width -= _TWO_PI * math.floor(width / _TWO_PI)
    start -= rel0  # relative to beam 0, in [0, 2 pi)
    start -= _TWO_PI * math.floor(start / _TWO_PI)
    first = int(math.ceil((start - SPAN_PAD) / spacing))
    last = int(math.floor((start + width + SPAN_PAD) / spacing))
    if first <= n - 1:
        _hit_span(out, across, along, lo, hi, max(first, 0), min(last, n - 1), d_along, inv_across)
    if last >= n_turn:  # the span wraps past a full turn, back onto the first beams
        _hit_span(out, across, along, lo, hi, 0, min(last - n_turn, n - 1), d_along, inv_across)
    if first <= 0:  # near beam 0, the last beam of a full-circle laser may point the same way
        first_back = int(math.ceil((start - SPAN_PAD + _TWO_PI) / spacing))
        if first_back <= n - 1:
            _hit_span(out, across, along, lo, hi, first_back, n - 1, d_along, inv_across)


@njit(cache=True, inline="always")
def _farthest(out):
    """max(out), with four accumulators (no loop-carried dependency to wait on)."""
    m0 = m1 = m2 = m3 = 0.0
    n4 = out.shape[0] - out.shape[0] % 4
    for b in range(0, n4, 4):
        m0 = max(m0, out[b])
        m1 = max(m1, out[b + 1])
        m2 = max(m2, out[b + 2])
        m3 = max(m3, out[b + 3])
    for b in range(n4, out.shape[0]):
        m0 = max(m0, out[b])
    return max(max(m0, m1), max(m2, m3))


@njit(cache=True, inline="always")
def cast_scan_segments(x, y, theta, cos_b, sin_b, max_range, cells, res, gx0, gy0, geo, out):
    """Segments first, into a polar depth buffer (``out``): exact, cheaper than the walk.

    The pieces (``WallGeometry.piece_layout``) are visited bucket ring by bucket ring
    around the laser's bucket, nearest first; ring r lies at least (r - 1) bucket sides
    away, so the scan stops at the first ring beyond every beam's current range. Each
    piece within reach is intersected only with the beams of its angular span, with the
    walk's arithmetic, keeping the nearest hit per beam: the result is bit-identical to
    ``cast_scan_buckets`` (pinned by the tests).
    """
    pieces = geo[1]
    rel0, spacing, dirs = geo[2]
    ph_start, ph_c, ph_lo, ph_hi, pv_start, pv_c, pv_lo, pv_hi = pieces[:8]
    bx0, by0, bsize, brows, bcols = pieces[8:]
    n = out.shape[0]
    if cell_is(cells, res, gx0, gy0, x, y, 1):
        out[:] = 0.0
        return
    out[:] = max_range
    wx0, wy0, wsize, wrows, wcols = geo[0][8:]
    if not (
        0 <= math.floor((x - wx0) / wsize) < wcols and 0 <= math.floor((y - wy0) / wsize) < wrows
    ):
        return  # as the walk: a laser off the walk's bucket grid sees nothing
    ix = min(int(math.floor((x - bx0) / bsize)), bcols - 1)
    iy = min(int(math.floor((y - by0) / bsize)), brows - 1)
    ct = math.cos(theta)
    st = math.sin(theta)
    for b in range(n):
        dx = ct * cos_b[b] - st * sin_b[b]
        dy = st * cos_b[b] + ct * sin_b[b]
        dirs[0, b] = dx
        dirs[1, b] = dy
        dirs[2, b] = 1.0 / dx if dx != 0.0 else math.inf
        dirs[3, b] = 1.0 / dy if dy != 0.0 else math.inf
    rel0 += theta
    n_turn = int(math.floor(_TWO_PI / spacing))
    n_rings = max(ix, iy, bcols - 1 - ix, brows - 1 - iy)
    reach = max_range + 1e-6  # slack for rounding: t is never below the true distance by more
    for ring in range(n_rings + 1):
        if ring >= 2:  # ring r is at least (r - 1) buckets away: stop beyond every beam
            reach = _farthest(out) + 1e-6
            if (ring - 1) * bsize > reach:
                return
        for by in range(max(iy - ring, 0), min(iy + ring, brows - 1) + 1):
            edge_row = by == iy - ring or by == iy + ring
            step = 1 if edge_row else 2 * ring
            bx = ix - ring
            while bx <= ix + ring:
                if 0 <= bx < bcols:
                    bucket = by * bcols + bx
                    for j in range(ph_start[bucket], ph_start[bucket + 1]):
                        _piece(
                            out,
                            True,
                            x,
                            y,
                            ph_c[j],
                            ph_lo[j],
                            ph_hi[j],
                            reach,
                            rel0,
                            spacing,
                            n_turn,
                            dirs,
                        )
                    for j in range(pv_start[bucket], pv_start[bucket + 1]):
                        _piece(
                            out,
                            False,
                            x,
                            y,
                            pv_c[j],
                            pv_lo[j],
                            pv_hi[j],
                            reach,
                            rel0,
                            spacing,
                            n_turn,
                            dirs,
                        )
                bx += step


@njit(cache=True, inline="always")
def cast_scan(x, y, theta, cos_b, sin_b, max_range, cells, res, gx0, gy0, geo, out):
    """Noiseless ranges of every beam from pose (x, y, theta) into ``out`` (n_beams,).

    ``geo`` is ``WallGeometry.kernel_args()``; its last entry picks the kernel:
    segments-first (default) or the baseline bucket walk. Both give the same ranges.

    This, both kernels and ``add_range_noise`` are ``inline="always"``: numba passes a
    tuple argument member by member (``geo`` holds 17 arrays of several fields each) and
    counts the references of the arrays it unpacks, twice per step through this dispatch.
    Inlined into the step, the full T-Maze step went from 185-198k to 212-237k steps/s
    (docs/benchmarks.md, "Inlined calls"), the ranges unchanged. Both kernels are inlined
    alike, so the baseline of ``soda bench sim`` loses the same call costs as the kernel
    it is set against.
    """
    if geo[3] == 0:
        cast_scan_segments(x, y, theta, cos_b, sin_b, max_range, cells, res, gx0, gy0, geo, out)
    else:
        cast_scan_buckets(x, y, theta, cos_b, sin_b, max_range, cells, res, gx0, gy0, geo[0], out)


@njit(cache=True, inline="always")
def add_range_noise(ranges, max_range, sigma, quantum, key, scratch):
    """Stage's two-stage noise, in place; beam b uses normals 2b and 2b + 1 of ``key``.

    ``scratch`` is any float64 buffer of at least 4 n_beams values (the normals, and
    ``fill_normals``'s list of draws to redo).
    """
    n = ranges.shape[0]
    z = scratch[: 2 * n]
    fill_normals(key, z, scratch[2 * n : 4 * n])
    inv_q = 1.0 / quantum
    for b in range(n):  # a select, not a jump, so that the loop vectorises
        r = ranges[b]
        r1 = math.floor((r + sigma * z[2 * b]) * inv_q + 0.5) * quantum
        r2 = math.floor((r1 + sigma * z[2 * b + 1]) * inv_q + 0.5) * quantum
        # Nothing hit, or the laser inside a wall: no noise.
        ranges[b] = r if (r >= max_range) | (r <= 0.0) else min(max(r2, 0.0), max_range)
