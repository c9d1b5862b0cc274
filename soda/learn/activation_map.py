"""Activation maps: one unit's feature drawn on the floor, and the winner map (Sec. 3.1-3.2).

For a pose ``p = (x, y, theta)`` let ``y(p)`` be the noise-free 180-beam scan a robot would
read there (``soda.sim.laser``, exact for the grid). Over a lattice of floor points
``(x_c, y_c)`` (spacing ``s``; only points where the robot's disc fits, i.e. the poses the
robot can stand at) and a set of headings ``Theta = {theta_1, ..., theta_H}``:

    f_u(x_c, y_c, theta) = exp(-||w_u - y(x_c, y_c, theta)||^2 / sigma^2)        (3.1, 3.2)
    A_u(x_c, y_c)        = max_{theta in Theta} f_u(x_c, y_c, theta)            the map drawn
    theta*_u(x_c, y_c)   = argmax_{theta in Theta} f_u(x_c, y_c, theta)          best heading
    W_u(x_c, y_c)        = argmax_k f_k(y(x_c, y_c, theta*_u))                   winner map

With one heading (``Theta = {theta}``) ``A_u`` is unit u's activation for a robot facing
``theta`` everywhere and ``W_u`` is the plain winner map at that heading: the floor coloured by
*perceptual neighbourhood* (Sec. 3.2: the set of inputs whose winner is k). With several
headings, ``W_u`` is the winner at the heading that shows u best, so the two maps agree on
where u wins. A *distinctive state* of u (Sec. 3.4) is a local maximum of ``f_u`` over poses;
the peaks of ``A_u`` are where hill-climbing on u can end.

``ActivationField`` holds the scans of every lattice pose at every heading and their
winners (the expensive part: one cast per pose, ``BatchWorld.reset`` over all of them at
once, the library's own noise-free laser); ``field.for_unit(u)`` is then one distance per
scan. The scans are stored as float32 (metres; the error, < 1 um at 8 m, is far below the
laser's millimetre quantum) to keep a T-Maze field at 0.1 m x 16 headings near 18 MB;
distances are summed in float64. Measured on the T-Maze (a shared 2-core machine, 0.1 m,
16 headings: 1,586 free points, 25,376 scans, a 20-unit GNG): building the field 0.26 s
(0.6 s with the first numba cache load), one unit's map then 0.02 s.

No web code here: the lab's demo endpoints (``soda_lab.api.demo``) call these functions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from soda.learn.features import FeatureMap, feature_map
from soda.learn.gng import HomeostaticGNG
from soda.sim.geometry import WallGeometry, wall_geometry
from soda.sim.grid import OccupancyGrid
from soda.sim.laser import LaserParams
from soda.sim.robot import RobotParams
from soda.sim.world import BatchWorld

DEFAULT_HEADINGS = 16
"""Headings of a "max over headings" map: every 22.5 degrees (the A0 turn is 2 degrees, so
a climb can reach a peak between two sampled headings; the map is a picture, not the test)."""


@dataclass(frozen=True, eq=False)
class PoseLattice:
    """Floor points every ``spacing`` metres where the robot's disc fits.

    Point ``(row, col)`` is at ``(x0 + col * spacing, y0 + row * spacing)``; ``x0, y0`` sit
    half a spacing inside the map's lower-left corner, so the lattice is centred on cells of
    size ``spacing`` tiling the map (rows from the bottom, as ``OccupancyGrid``).
    """

    x0: float
    y0: float
    spacing: float
    """Metres between neighbouring points."""
    free: np.ndarray
    """(ny, nx) bool: the robot's disc at that point overlaps no wall and stays on the map."""

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.free.shape[0]), int(self.free.shape[1])

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    def free_xy(self) -> np.ndarray:
        """(n_free, 2) [x, y] metres of the free points, row-major (the order of every
        per-point array of an ``ActivationField``)."""
        rows, cols = np.nonzero(self.free)
        return np.stack([self.x0 + cols * self.spacing, self.y0 + rows * self.spacing], axis=1)


def pose_lattice(
    grid: OccupancyGrid, spacing: float, radius: float = RobotParams().radius
) -> PoseLattice:
    """The lattice of ``spacing`` metres over ``grid``, keeping the points where a disc of
    ``radius`` metres fits (``BatchWorld.overlaps``: the simulator's own collision test)."""
    if not (math.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing must be a positive number of metres, got {spacing}")
    xmin, xmax, ymin, ymax = grid.extent
    nx = max(1, int(math.floor((xmax - xmin) / spacing)))
    ny = max(1, int(math.floor((ymax - ymin) / spacing)))
    x0 = xmin + spacing / 2
    y0 = ymin + spacing / 2
    xs = x0 + np.arange(nx) * spacing
    ys = y0 + np.arange(ny) * spacing
    gx, gy = np.meshgrid(xs, ys)
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    world = BatchWorld(grid, 1, robot=RobotParams(radius=radius))
    blocked = world.overlaps(xy).reshape(ny, nx)
    return PoseLattice(float(x0), float(y0), float(spacing), ~blocked)


def headings_rad(headings: int | Sequence[float]) -> np.ndarray:
    """``n`` evenly spaced headings ``2 pi k / n`` (radians), or the given ones (radians)."""
    if isinstance(headings, int | np.integer):
        if headings < 1:
            raise ValueError(f"need at least one heading, got {headings}")
        return 2 * np.pi * np.arange(int(headings)) / int(headings)
    out = np.asarray(headings, dtype=np.float64).ravel()
    if out.size < 1 or not np.isfinite(out).all():
        raise ValueError("headings must be one or more finite angles in radians")
    return out


def noise_free_scans(
    grid: OccupancyGrid,
    poses: np.ndarray,
    *,
    laser: LaserParams | None = None,
    geometry: WallGeometry | None = None,
    radius: float = RobotParams().radius,
) -> np.ndarray:
    """(N, n_beams) float64 noise-free scans at ``poses`` (N, 3) [x m, y m, theta rad].

    One ``BatchWorld`` of N robots with the laser noise off, reset at the poses: every scan
    is cast by the simulator's own compiled kernel in one call. Raises ``ValueError`` if a
    pose's disc overlaps a wall (``BatchWorld.reset``).
    """
    poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (N, 3), got {poses.shape}")
    world = BatchWorld(
        grid,
        poses.shape[0],
        laser=laser,
        robot=RobotParams(radius=radius),
        motor_noise=False,
        laser_noise=False,
        geometry=geometry if geometry is not None else wall_geometry(grid),
    )
    world.reset(poses)
    return world.ranges.copy()


@dataclass(frozen=True, eq=False)
class ActivationMap:
    """One unit's map over a lattice (see the module docstring for the formulas)."""

    unit: int
    """Stable GNG id u."""
    lattice: PoseLattice
    headings: np.ndarray
    """(H,) radians: the headings maximised over."""
    activation: np.ndarray
    """(ny, nx) float64 ``A_u`` in [0, 1]; NaN where the robot does not fit."""
    best_heading: np.ndarray
    """(ny, nx) float64 ``theta*_u`` radians; NaN where the robot does not fit."""
    winners: np.ndarray
    """(ny, nx) int64 ``W_u``: the winner's stable id at ``theta*_u``; -1 where the robot
    does not fit."""

    @property
    def peak(self) -> tuple[float, float, float, float]:
        """(x m, y m, theta rad, A_u) of the lattice point with the largest activation."""
        k = int(np.nanargmax(self.activation))
        row, col = np.unravel_index(k, self.activation.shape)
        la = self.lattice
        return (
            la.x0 + col * la.spacing,
            la.y0 + row * la.spacing,
            float(self.best_heading[row, col]),
            float(self.activation[row, col]),
        )


@dataclass(frozen=True, eq=False)
class ActivationField:
    """Scans and winners of every free lattice point at every heading, for one feature map.

    Build with ``activation_field``; ``for_unit`` makes one unit's ``ActivationMap``.
    """

    features: FeatureMap
    lattice: PoseLattice
    headings: np.ndarray
    """(H,) radians."""
    scans: np.ndarray
    """(n_free, H, n_beams) float32 noise-free scans, metres."""
    winners: np.ndarray
    """(n_free, H) int64 stable id of ``argmax_k f_k`` of each scan (eq. 3.1; by distance,
    ties to the smaller id as ``features.winner``)."""

    @property
    def nbytes(self) -> int:
        return int(self.scans.nbytes + self.winners.nbytes)

    def unit_activations(self, unit: int) -> np.ndarray:
        """(n_free, H) float64 ``f_u`` of every stored scan (eq. 3.1). KeyError: no such unit."""
        fm = self.features
        w = fm.weights[fm.index_of(int(unit))]
        inv_s2 = 1.0 / (fm.sigma * fm.sigma)
        n, h, b = self.scans.shape
        out = np.empty((n, h))
        flat = self.scans.reshape(n * h, b)
        chunk = 8192  # bounds the float64 temporary (plumbing)
        for s in range(0, n * h, chunk):
            d = flat[s : s + chunk].astype(np.float64) - w
            out.reshape(-1)[s : s + chunk] = np.exp(-np.einsum("ij,ij->i", d, d) * inv_s2)
        return out

    def for_unit(self, unit: int) -> ActivationMap:
        """Unit u's ``A_u``, ``theta*_u`` and ``W_u`` over the lattice (module docstring)."""
        f = self.unit_activations(unit)  # (n_free, H)
        best = np.argmax(f, axis=1)  # first maximum: the lowest heading index on ties
        idx = np.arange(f.shape[0])
        la = self.lattice
        act = np.full(la.shape, np.nan)
        head = np.full(la.shape, np.nan)
        win = np.full(la.shape, -1, dtype=np.int64)
        act[la.free] = f[idx, best]
        head[la.free] = self.headings[best]
        win[la.free] = self.winners[idx, best]
        return ActivationMap(int(unit), la, self.headings.copy(), act, head, win)


def activation_field(
    grid: OccupancyGrid,
    features: FeatureMap | HomeostaticGNG,
    headings: int | Sequence[float] = DEFAULT_HEADINGS,
    spacing: float = 0.1,
    *,
    radius: float = RobotParams().radius,
    laser: LaserParams | None = None,
    max_scans: int | None = None,
) -> ActivationField:
    """Cast the noise-free scan of every free lattice point (``pose_lattice``) at every
    heading and find each scan's winner.

    ``max_scans`` refuses (``ValueError``) lattices with more than that many scans before
    casting any (n_free x H; a T-Maze at 0.1 m x 16 headings is 25,376).
    """
    fm = feature_map(features)
    if not (np.isfinite(fm.sigma) and fm.sigma > 0):
        raise ValueError(f"the feature map's sigma is {fm.sigma}: eq. 3.1 needs edges")
    th = headings_rad(headings)
    la = pose_lattice(grid, spacing, radius)
    n = la.n_free
    if n == 0:
        raise ValueError(f"no point of the {spacing} m lattice has room for the robot")
    if max_scans is not None and n * th.size > max_scans:
        raise ValueError(
            f"{n} free points x {th.size} headings = {n * th.size} scans, more than "
            f"{max_scans}: use a larger spacing or fewer headings"
        )
    xy = la.free_xy()
    poses = np.empty((n, th.size, 3))
    poses[:, :, 0] = xy[:, None, 0]
    poses[:, :, 1] = xy[:, None, 1]
    poses[:, :, 2] = th[None, :]
    geo = wall_geometry(grid)
    scans = noise_free_scans(grid, poses.reshape(-1, 3), laser=laser, geometry=geo, radius=radius)
    if scans.shape[1] != fm.dim:
        raise ValueError(f"the laser has {scans.shape[1]} beams, the prototypes {fm.dim}")
    winners = fm.perceptual_neighbourhood(scans).reshape(n, th.size)
    return ActivationField(
        fm, la, th, scans.astype(np.float32).reshape(n, th.size, -1), winners.astype(np.int64)
    )


def activation_map(
    grid: OccupancyGrid,
    features: FeatureMap | HomeostaticGNG,
    unit: int,
    headings: int | Sequence[float] = DEFAULT_HEADINGS,
    spacing: float = 0.1,
    *,
    radius: float = RobotParams().radius,
    laser: LaserParams | None = None,
) -> ActivationMap:
    """Unit ``unit``'s map in one call: ``activation_field(...).for_unit(unit)``."""
    return activation_field(grid, features, headings, spacing, radius=radius, laser=laser).for_unit(
        unit
    )
