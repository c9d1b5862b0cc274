"""The two exact scan kernels give bit-identical ranges: segments first vs the bucket walk."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_sim import free_poses, random_rooms

from soda.sim.geometry import (
    BUCKET_WALK,
    SEGMENTS_FIRST,
    SEGMENTS_FIRST_MAX_SEGMENTS,
    default_scan_kernel,
    wall_geometry,
)
from soda.sim.laser import SPAN_PAD, LaserParams, fast_atan2
from soda.sim.mapio import load_map
from soda.sim.motor import A0
from soda.sim.poses import default_start
from soda.sim.world import BatchWorld


def _pair(grid, **kwargs):
    return tuple(
        BatchWorld(grid, laser_noise=False, motor_noise=False, scan=kernel, **kwargs)
        for kernel in (SEGMENTS_FIRST, BUCKET_WALK)
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    bucket=st.sampled_from([None, 0.3, 1.0, 2.5]),
    fov=st.sampled_from([math.pi, 2 * math.pi, 1.0, 4.0]),
    n_beams=st.sampled_from([180, 7, 361]),
    snap=st.booleans(),
)
def test_segments_first_equals_the_bucket_walk_bit_for_bit(seed, bucket, fov, n_beams, snap):
    grid = random_rooms(seed, size=80)
    geometry = wall_geometry(grid, bucket_size=bucket)
    laser = LaserParams(n_beams=n_beams, fov=fov, max_range=8.0 if seed % 2 else 2.0)
    new, old = _pair(grid, geometry=geometry, laser=laser)
    rng = np.random.default_rng(seed)
    poses = free_poses(new, rng, 20)
    if snap:  # centres on cell edges and headings along the axes: the degenerate cases
        res = grid.resolution
        poses[:, :2] = grid.origin + np.round((poses[:, :2] - grid.origin) / res) * res
        poses[::2, 2] = rng.integers(-2, 3, poses[::2].shape[0]) * (math.pi / 2)
    for pose in poses:
        a, b = new.scan_at(tuple(pose)), old.scan_at(tuple(pose))
        assert np.array_equal(a, b), f"pose {pose}: beams {np.flatnonzero(a != b)}"


def test_segments_first_equals_the_bucket_walk_on_walls_inside_and_off_the_map():
    grid = random_rooms(3)
    new, old = _pair(grid)
    xmin, xmax, ymin, ymax = grid.extent
    occupied = np.argwhere(grid.occupied)[0]
    inside_wall = grid.origin + (occupied[::-1] + 0.5) * grid.resolution
    poses = [(*inside_wall, 0.3), (xmax + 1.0, ymin + 1.0, 0.0), (xmin - 5.0, ymax, 2.0)]
    # On a wall's face and a hair off it: the segments-first kernel's "near" path.
    g = new.geometry
    for s in range(0, g.n_segments, 3):
        mid = 0.5 * (g.lo[s] + g.hi[s])
        for off in (0.0, 1e-5, -1e-5, 5e-4):
            xy = (mid, g.c[s] + off) if g.kind[s] == 0 else (g.c[s] + off, mid)
            poses += [(*xy, 0.7), (*xy, -2.2)]
    near = 0
    for pose in poses:
        a, b = new.scan_at(pose), old.scan_at(pose)
        assert np.array_equal(a, b), f"pose {pose}: beams {np.flatnonzero(a != b)}"
        near += bool(((a > 0) & (a < 1e-3)).any())
    assert near > 0  # some poses did see a wall closer than NEAR


@pytest.mark.parametrize("spec", ["tmaze", "aces4"])
def test_off_map_poses_read_alike(spec):
    """The walk sees nothing from beyond its bucket grid (map plus a slack bucket); the
    segments-first kernel's coarser piece grid reaches farther and must not see more."""
    new, old = _pair(load_map(spec))
    xmin, xmax, ymin, ymax = new.grid.extent
    for x in np.linspace(xmin - 3.0, xmax + 5.0, 23):
        for y in (ymin - 0.5, 0.5 * (ymin + ymax), ymax + 0.7, ymax + 4.1):
            for theta in (0.0, 2.0, -2.5):
                pose = (float(x), float(y), theta)
                assert np.array_equal(new.scan_at(pose), old.scan_at(pose)), pose


@pytest.mark.parametrize("spec", ["tmaze", "aces4"])
def test_noisy_walks_are_identical_under_both_kernels(spec):
    grid = load_map(spec)
    worlds = [BatchWorld(grid, 3, seed=5, scan=k) for k in (SEGMENTS_FIRST, BUCKET_WALK)]
    rng = np.random.default_rng(1)
    velocities = worlds[0].motor.velocities(A0[rng.integers(0, 4, (400, 3))])
    starts = np.array([default_start(grid)] * 3)
    records = []
    for w in worlds:
        w.reset(starts)
        records.append(w.rollout(velocities, record=True))
    assert np.array_equal(worlds[0].poses, worlds[1].poses)
    assert np.array_equal(records[0], records[1])
    assert (records[0] < worlds[0].laser.max_range).any()


def test_fast_atan2_is_within_a_fiftieth_of_the_span_pad():
    angles = np.linspace(-math.pi, math.pi, 200_001)
    worst = 0.0
    for r in (1e-3, 1.0, 1e3):
        for a in angles:
            y, x = r * math.sin(a), r * math.cos(a)
            err = abs(fast_atan2(y, x) - math.atan2(y, x))
            worst = max(worst, min(err, abs(err - 2 * math.pi)))
    assert worst < SPAN_PAD / 50


def test_scan_kernel_is_checked_and_picked_per_map():
    grid = load_map("tmaze")
    with pytest.raises(ValueError, match="unknown scan kernel 'rays'"):
        BatchWorld(grid, scan="rays")
    assert BatchWorld(grid).scan_kernel == SEGMENTS_FIRST
    geometry = wall_geometry(grid)
    assert default_scan_kernel(geometry) == SEGMENTS_FIRST
    assert geometry.n_segments <= SEGMENTS_FIRST_MAX_SEGMENTS
