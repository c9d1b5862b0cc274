"""Wall geometry for ray casting: an occupancy grid's boundary as axis-aligned segments.

A beam that starts in free space ends where it first enters an OCCUPIED cell, i.e. on the
first cell edge it crosses between an occupied cell and a non-occupied one. So the exact
laser geometry of a grid is the set of such edges. Collinear neighbouring edges are merged
into maximal runs, which turns a clean CAD-like map (the T-Maze) into about twenty
segments and a SLAM map into a few thousand.

For large maps the segments are indexed in a uniform grid of square *buckets* (compressed
rows: ``bucket_start[b] : bucket_start[b + 1]`` index ``bucket_items``). A map with few
segments uses a single bucket. The laser has two kernels over this index (``laser``): the
beam-by-beam walk through buckets (Amanatides-Woo, the baseline), which reads each bucket's
segments in ``kernel_args``'s walk layout, and the segments-first scan, which reads each
bucket's *pieces*: every segment cut at the bucket lines it crosses, so each piece lies in
exactly one bucket and is never tested twice (``piece_layout``).

Segment arrays (float64, one row per segment): ``kind`` 0 = horizontal (``y = c``,
``x in [lo, hi]``), 1 = vertical (``x = c``, ``y in [lo, hi]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from soda.sim.grid import OccupancyGrid
from soda.sim.laser import LaserParams

HORIZONTAL = 0
VERTICAL = 1

SEGMENTS_FIRST = "segments"
BUCKET_WALK = "buckets"
SCAN_KERNELS = (SEGMENTS_FIRST, BUCKET_WALK)
"""The laser's exact scan kernels (``laser.cast_scan``): index = the kernel's code."""

SEGMENTS_FIRST_MAX_SEGMENTS = 2000
"""Above this many segments ``default_scan_kernel`` picks the bucket walk."""

PIECE_BUCKET_RANGES = 0.5
"""Bucket side of the segments-first scan, in laser ranges (4 m for the thesis's laser).
Small buckets cut long walls into many pieces, each costing an angular span; large ones
stop the near-to-far scan later; of 0.25, 0.5 and 1 on aces4, 0.5 was the fastest."""

# Below this many segments one bucket (test them all) beats any index (measured: the
# T-Maze's ~20 segments cast 180 beams in ~5 us brute force, 2x faster than 1 m buckets).
BRUTE_FORCE_MAX_SEGMENTS = 64


@dataclass(frozen=True)
class WallGeometry:
    """Boundary segments of a grid's occupied cells plus a bucket index over them."""

    kind: np.ndarray  # (S,) int64, HORIZONTAL or VERTICAL
    c: np.ndarray  # (S,) the constant coordinate (y for horizontal, x for vertical), m
    lo: np.ndarray  # (S,) start of the varying coordinate, m
    hi: np.ndarray  # (S,) end of the varying coordinate, m
    bucket_origin: np.ndarray  # (2,) world xy of bucket (0, 0)'s lower-left corner, m
    bucket_size: float  # side of a square bucket, m
    bucket_shape: tuple[int, int]  # (rows, cols) of buckets
    bucket_start: np.ndarray  # (rows*cols + 1,) int64, CSR row pointers
    bucket_items: np.ndarray  # (M,) int64 segment indices

    @property
    def n_segments(self) -> int:
        return int(self.kind.shape[0])

    def kernel_args(self, laser: LaserParams, scan: str = SEGMENTS_FIRST) -> tuple:
        """The tuple the compiled kernels take (``laser.cast_scan``'s ``geo``).

        ``(walk, pieces, beams, kernel)``: the bucket walk's layout (below), the pieces'
        layout (``piece_layout``), the beam layout with a scratch buffer for the
        segments-first kernel, and which kernel ``cast_scan`` runs (``scan``, one of
        ``SCAN_KERNELS``).
        """
        if scan not in SCAN_KERNELS:
            raise ValueError(f"unknown scan kernel '{scan}' (known: {', '.join(SCAN_KERNELS)})")
        beams = (
            -laser.fov / 2,
            laser.fov / (laser.n_beams - 1),
            np.zeros((4, laser.n_beams)),  # per-scan beam directions and their inverses
        )
        piece_size = max(self.bucket_size, PIECE_BUCKET_RANGES * laser.max_range)
        return (self.walk_layout(), self.piece_layout(piece_size), beams, SCAN_KERNELS.index(scan))

    def walk_layout(self) -> tuple:
        """The bucket walk's segments (``laser.cast_scan_buckets``'s ``geo``).

        Per bucket, its horizontal and its vertical segments are copied into contiguous
        runs (``h_start[b]:h_start[b + 1]`` of ``h_c, h_lo, h_hi``, likewise ``v_*``), so the
        innermost loop reads memory in order and tests one kind without branching:
        measured 2.3x faster than indexing one mixed segment list.
        """
        h_items: list[np.ndarray] = []
        v_items: list[np.ndarray] = []
        for b in range(self.bucket_start.shape[0] - 1):
            segs = self.bucket_items[self.bucket_start[b] : self.bucket_start[b + 1]]
            h_items.append(segs[self.kind[segs] == HORIZONTAL])
            v_items.append(segs[self.kind[segs] == VERTICAL])
        h_start = np.zeros(len(h_items) + 1, dtype=np.int64)
        np.cumsum([len(h) for h in h_items], out=h_start[1:])
        v_start = np.zeros(len(v_items) + 1, dtype=np.int64)
        np.cumsum([len(v) for v in v_items], out=v_start[1:])
        h = np.concatenate(h_items).astype(np.int64)
        v = np.concatenate(v_items).astype(np.int64)
        return (
            h_start,
            np.ascontiguousarray(self.c[h]),
            np.ascontiguousarray(self.lo[h]),
            np.ascontiguousarray(self.hi[h]),
            v_start,
            np.ascontiguousarray(self.c[v]),
            np.ascontiguousarray(self.lo[v]),
            np.ascontiguousarray(self.hi[v]),
            float(self.bucket_origin[0]),
            float(self.bucket_origin[1]),
            self.bucket_size,
            self.bucket_shape[0],
            self.bucket_shape[1],
        )

    def piece_layout(self, size: float) -> tuple:
        """Segments cut into pieces per bucket of side ``size`` (``laser.cast_scan_segments``).

        Same tuple shape as ``walk_layout`` over a grid of ``size``-metre buckets with the
        same origin, but a segment crossing bucket lines is split at them, and each piece is listed in the one bucket that holds it (a piece lying on a
        bucket line in the bucket above or right of it). The pieces of a segment cover it
        exactly, end to end with shared end points, so a beam hits the segment with
        parameter t iff it hits one of its pieces with the same t (same arithmetic, same
        closed intervals): the scan's result cannot change, only the work.
        """
        bx0, by0 = float(self.bucket_origin[0]), float(self.bucket_origin[1])
        rows, cols = self.bucket_shape
        # The same extent (walk grid plus its slack bucket) in buckets of the new size.
        bcols = int(np.ceil(cols * self.bucket_size / size))
        brows = int(np.ceil(rows * self.bucket_size / size))
        size = float(size)
        per_bucket: list[list[tuple[int, float, float, float]]] = [[] for _ in range(brows * bcols)]
        for s in range(self.n_segments):
            horizontal = self.kind[s] == HORIZONTAL
            c, lo, hi = float(self.c[s]), float(self.lo[s]), float(self.hi[s])
            origin_along, origin_across = (bx0, by0) if horizontal else (by0, bx0)
            across = min(
                max(int(np.floor((c - origin_across) / size)), 0),
                (brows if horizontal else bcols) - 1,
            )
            n_along = bcols if horizontal else brows
            first = min(max(int(np.floor((lo - origin_along) / size)), 0), n_along - 1)
            last = min(max(int(np.floor((hi - origin_along) / size)), 0), n_along - 1)
            for along in range(first, last + 1):
                p_lo = lo if along == first else origin_along + along * size
                p_hi = hi if along == last else origin_along + (along + 1) * size
                if p_hi <= p_lo and along != first:
                    continue  # a zero-length tail on a bucket line: the previous piece ends there
                b = across * bcols + along if horizontal else along * bcols + across
                per_bucket[b].append((int(self.kind[s]), c, p_lo, p_hi))
        layout: list = []
        for kind in (HORIZONTAL, VERTICAL):
            runs = [[p for p in bucket if p[0] == kind] for bucket in per_bucket]
            start = np.zeros(len(runs) + 1, dtype=np.int64)
            np.cumsum([len(r) for r in runs], out=start[1:])
            flat = np.array([p[1:] for r in runs for p in r], dtype=np.float64).reshape(-1, 3)
            layout += [start, *(np.ascontiguousarray(flat[:, i]) for i in range(3))]
        return (*layout, bx0, by0, size, brows, bcols)

    def as_xyxy(self) -> np.ndarray:
        """(S, 4) array of x1, y1, x2, y2 (for plotting and for peer simulators)."""
        out = np.empty((self.n_segments, 4))
        h = self.kind == HORIZONTAL
        out[h] = np.stack([self.lo[h], self.c[h], self.hi[h], self.c[h]], axis=1)
        out[~h] = np.stack([self.c[~h], self.lo[~h], self.c[~h], self.hi[~h]], axis=1)
        return out


def _runs(mask: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs of True along axis 1: (row, start, stop) with stop exclusive."""
    out: list[tuple[int, int, int]] = []
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), dtype=np.int8)
    padded[:, 1:-1] = mask
    diff = np.diff(padded, axis=1)
    starts = np.argwhere(diff == 1)
    stops = np.argwhere(diff == -1)
    # argwhere is row-major, so starts and stops pair up in order.
    for (r, s), (_, e) in zip(starts, stops, strict=True):
        out.append((int(r), int(s), int(e)))
    return out


def boundary_segments(occupied: np.ndarray, resolution: float, origin: tuple[float, float]):
    """Merged boundary edges between occupied and non-occupied cells.

    Returns ``(kind, c, lo, hi)`` arrays. Edges on the outer border of the grid are included
    only where an occupied cell touches it from inside (a beam can never cross them from
    outside, since the laser always starts inside the grid).
    """
    occ = np.asarray(occupied, dtype=bool)
    rows, cols = occ.shape
    ox, oy = origin
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = occ
    kinds: list[int] = []
    cs: list[float] = []
    los: list[float] = []
    his: list[float] = []
    # Horizontal edges at grid line j (between cell rows j-1 and j), j = 0..rows.
    below = padded[:-1, 1:-1]  # cell row j-1
    above = padded[1:, 1:-1]  # cell row j
    for j, s, e in _runs(below != above):
        kinds.append(HORIZONTAL)
        cs.append(oy + j * resolution)
        los.append(ox + s * resolution)
        his.append(ox + e * resolution)
    # Vertical edges at grid line i (between cell cols i-1 and i), i = 0..cols.
    left = padded[1:-1, :-1].T
    right = padded[1:-1, 1:].T
    for i, s, e in _runs(left != right):
        kinds.append(VERTICAL)
        cs.append(ox + i * resolution)
        los.append(oy + s * resolution)
        his.append(oy + e * resolution)
    return (
        np.asarray(kinds, dtype=np.int64),
        np.asarray(cs, dtype=np.float64),
        np.asarray(los, dtype=np.float64),
        np.asarray(his, dtype=np.float64),
    )


def default_scan_kernel(geometry: WallGeometry) -> str:
    """The faster exact scan for these walls: segments first up to
    ``SEGMENTS_FIRST_MAX_SEGMENTS`` segments, the bucket walk beyond (measured in
    docs/benchmarks.md: on a dense SLAM map the walk's early stop at the first hit wins)."""
    return SEGMENTS_FIRST if geometry.n_segments <= SEGMENTS_FIRST_MAX_SEGMENTS else BUCKET_WALK


def wall_geometry(grid: OccupancyGrid, bucket_size: float | None = None) -> WallGeometry:
    """Boundary segments of ``grid.occupied`` and their bucket index.

    ``bucket_size`` defaults to the whole map when there are at most
    ``BRUTE_FORCE_MAX_SEGMENTS`` segments, else 1 m.
    """
    kind, c, lo, hi = boundary_segments(grid.occupied, grid.resolution, grid.origin)
    xmin, xmax, ymin, ymax = grid.extent
    if bucket_size is None:
        bucket_size = (
            1.0 if kind.shape[0] > BRUTE_FORCE_MAX_SEGMENTS else max(xmax - xmin, ymax - ymin)
        )
    bucket_size = float(bucket_size)
    # One extra bucket of slack on the far sides so edges on the last grid line index cleanly.
    bcols = int(np.ceil((xmax - xmin) / bucket_size)) + 1
    brows = int(np.ceil((ymax - ymin) / bucket_size)) + 1
    members: list[list[int]] = [[] for _ in range(brows * bcols)]
    for s in range(kind.shape[0]):
        if kind[s] == HORIZONTAL:
            x0, x1, y0, y1 = lo[s], hi[s], c[s], c[s]
        else:
            x0, x1, y0, y1 = c[s], c[s], lo[s], hi[s]
        # A segment lying exactly on a bucket line belongs to the buckets on both sides.
        eps = 1e-9
        bc0 = max(int(np.floor((x0 - xmin - eps) / bucket_size)), 0)
        bc1 = min(int(np.floor((x1 - xmin + eps) / bucket_size)), bcols - 1)
        br0 = max(int(np.floor((y0 - ymin - eps) / bucket_size)), 0)
        br1 = min(int(np.floor((y1 - ymin + eps) / bucket_size)), brows - 1)
        for br in range(br0, br1 + 1):
            for bc in range(bc0, bc1 + 1):
                members[br * bcols + bc].append(s)
    counts = np.array([len(m) for m in members], dtype=np.int64)
    start = np.zeros(brows * bcols + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    items = np.fromiter((s for m in members for s in m), dtype=np.int64, count=int(start[-1]))
    return WallGeometry(
        kind=kind,
        c=c,
        lo=lo,
        hi=hi,
        bucket_origin=np.array([xmin, ymin], dtype=np.float64),
        bucket_size=bucket_size,
        bucket_shape=(brows, bcols),
        bucket_start=start,
        bucket_items=items,
    )
