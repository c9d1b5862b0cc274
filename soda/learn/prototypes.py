"""The learned perceptual prototypes, drawn as in the thesis (Fig. 4.1-4.2, 4.5).

A GNG unit's weight vector ``w_i`` has the shape of a scan (180 ranges in metres), so it can
be drawn as one: a *prototype*. Two forms, side by side (Fig. 4.1 (a), (b)):

- **egocentric** (polar): the robot at the origin heading up the y axis; beam ``b`` points
  at ``phi_b = -90 + b * 180 / 179`` degrees from the heading (beam 0 to the right, beam 179
  to the left, the laser's layout), so its end point is
  ``x = w_ib cos(b pi / 179)``, ``y = w_ib sin(b pi / 179)`` (y ahead, x to the right);
- **sensor-centric**: range ``w_ib`` against beam index ``b``.

Rows follow the GNG's topology (Fig. 4.2): each row shows a unit, then its neighbours
(nearest prototype first). Rows are visited breadth-first from the lowest id, so adjacent
rows are related; a row is omitted when all its units already appeared, so every unit
appears at least once (the thesis: "some rows are omitted to save space, but every learned
feature appears at least once"). Every panel carries the unit's stable id.

``prototype_rows`` is pure; ``plot_prototypes`` imports matplotlib lazily (Agg canvas, no
pyplot state) and draws every panel into one axes per form, which stays fast with
hundreds of panels.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

import numpy as np

from soda.learn.gng import HomeostaticGNG

# Panel geometry, in "cell" units (one cell = one small panel incl. its margin; plumbing).
_CW, _CH = 2.2, 1.3  # cell width, height
_PW, _PH = 2.0, 1.0  # drawing area inside a cell (2:1, like a half disc of 8 m)


def prototype_rows(gng: HomeostaticGNG, max_neighbours: int = 8) -> list[tuple[int, ...]]:
    """Rows of stable ids: ``(unit, neighbour, ...)``, neighbours nearest first.

    At most ``max_neighbours`` neighbours per row (the nearest); units cut from a row still
    appear in their own row or another. Breadth-first from the lowest id of each connected
    component; a row whose units all appeared earlier is omitted.
    """
    if max_neighbours < 0:
        raise ValueError(f"max_neighbours must be >= 0, got {max_neighbours}")
    ids = [int(u) for u in gng.unit_ids]
    w = {u: gng.weight(u) for u in ids}
    nbrs = {}
    for u in ids:
        nb = sorted(gng.neighbours(u), key=lambda v: (float(np.sum((w[v] - w[u]) ** 2)), v))
        nbrs[u] = tuple(nb)
    rows: list[tuple[int, ...]] = []
    shown: set[int] = set()
    visited: set[int] = set()
    for root in sorted(ids):
        if root in visited:
            continue
        queue = deque([root])
        visited.add(root)
        while queue:
            u = queue.popleft()
            row = (u, *nbrs[u][:max_neighbours])
            if not shown.issuperset(row):
                rows.append(row)
                shown.update(row)
            for v in nbrs[u]:
                if v not in visited:
                    visited.add(v)
                    queue.append(v)
    return rows


def plot_prototypes(
    gng: HomeostaticGNG,
    out_path: str | Path,
    *,
    title: str | None = None,
    max_range: float = 8.0,
    max_neighbours: int = 8,
    dpi: int = 90,
) -> Path:
    """Write the prototype figure (PNG) of ``gng``; returns the path.

    ``max_range`` (metres) fixes the scale of every panel, so panels compare directly.
    Rows are split into several side-by-side column groups when there are many of them.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.figure import Figure

    rows = prototype_rows(gng, max_neighbours)
    ncols = 1 + max((len(r) - 1 for r in rows), default=0)
    n_rows = len(rows)
    # Column groups: aim for a figure about as tall as it is wide.
    group_w = 2 * ncols * _CW + 0.8  # two forms side by side, a gap between them
    n_groups = max(1, round(math.sqrt(n_rows * _CH / group_w)))
    per_group = math.ceil(n_rows / n_groups)
    inch = 0.5  # inches per cell-unit
    head = 1.6  # title, subtitle and column headings, cell units
    fig_w = (n_groups * group_w + (n_groups - 1) * 0.8) * inch
    fig_h = (per_group * _CH + head) * inch
    fig = Figure(figsize=(fig_w, fig_h), dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, fig_w / inch)
    ax.set_ylim(-per_group * _CH, head)
    ax.set_axis_off()

    phi = np.arange(gng.dim) * (math.pi / (gng.dim - 1))  # beam angle from +x (right)
    cos_p, sin_p = np.cos(phi), np.sin(phi)
    beams = np.arange(gng.dim)
    s = _PH / max_range  # metres -> cell units
    frames, head_frames, fills, outlines, curves, guides = [], [], [], [], [], []

    def frame(x0: float, y0: float) -> np.ndarray:
        return np.array([[x0, y0], [x0 + _PW, y0], [x0 + _PW, y0 + _PH], [x0, y0 + _PH], [x0, y0]])

    for k, row in enumerate(rows):
        g, r = divmod(k, per_group)
        gx = g * (group_w + 0.8)
        y0 = -(r + 1) * _CH + 0.08
        for c, uid in enumerate(row):
            w = np.clip(gng.weight(uid), 0.0, max_range) * s
            # egocentric: half disc, robot at the bottom centre heading up
            x0 = gx + c * _CW + (_CW - _PW) / 2
            cx = x0 + _PW / 2
            pts = np.column_stack([cx + w * cos_p, y0 + w * sin_p])
            fills.append(np.vstack([[cx, y0], pts]))
            outlines.append(pts)
            (head_frames if c == 0 else frames).append(frame(x0, y0))
            guides.append(np.array([[cx - 0.04, y0], [cx, y0 + 0.1], [cx + 0.04, y0]]))  # robot
            ax.text(
                x0,
                y0 + _PH + 0.03,
                str(uid),
                fontsize=6.5,
                va="bottom",
                ha="left",
                fontweight="bold" if c == 0 else "normal",
                color="#222",
            )
            # sensor-centric: range against beam index
            x1 = gx + (ncols + c) * _CW + 0.8 + (_CW - _PW) / 2
            curves.append(np.column_stack([x1 + beams * (_PW / (gng.dim - 1)), y0 + w]))
            (head_frames if c == 0 else frames).append(frame(x1, y0))
            ax.text(
                x1,
                y0 + _PH + 0.03,
                str(uid),
                fontsize=6.5,
                va="bottom",
                ha="left",
                fontweight="bold" if c == 0 else "normal",
                color="#222",
            )

    ax.add_collection(PolyCollection(fills, facecolors="#cfe0f3", edgecolors="none"))
    ax.add_collection(LineCollection(outlines, colors="#1f4e8c", linewidths=0.7))
    ax.add_collection(LineCollection(curves, colors="#8c2d1f", linewidths=0.7))
    ax.add_collection(LineCollection(frames, colors="#bbbbbb", linewidths=0.5))
    ax.add_collection(LineCollection(head_frames, colors="#333333", linewidths=1.0))
    ax.add_collection(PolyCollection(guides, facecolors="#333333", edgecolors="none"))
    for g in range(n_groups):
        gx = g * (group_w + 0.8)
        ax.text(
            gx + 0.1,
            0.2,
            "egocentric: robot at bottom centre, heading up; beam 0 right",
            fontsize=8,
            va="bottom",
            ha="left",
        )
        ax.text(
            gx + ncols * _CW + 0.9,
            0.2,
            f"sensor-centric: range 0-{max_range:g} m vs beam 0-{gng.dim - 1}",
            fontsize=8,
            va="bottom",
            ha="left",
        )
    if title is None:
        title = f"{gng.n_units} prototypes, {gng.n_edges} edges"
    ax.text(0.1, head - 0.12, title, fontsize=10, va="top", ha="left", fontweight="bold")
    ax.text(
        0.1,
        head - 0.62,
        "each row: a unit (bold frame), then its GNG neighbours, nearest "
        "first; labels are stable unit ids",
        fontsize=8,
        va="top",
        ha="left",
    )
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    return out
