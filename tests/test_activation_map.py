"""Activation maps (``soda.learn.activation_map``): hand-checkable cases on the T-Maze.

The feature map is built by hand: its prototypes are the noise-free scans at three known
poses, so at those poses the matching unit's activation is exp(0) = 1 (eq. 3.1) and every
other value can be recomputed independently from ``BatchWorld.scan_at``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from soda.learn.activation_map import (
    activation_field,
    activation_map,
    headings_rad,
    noise_free_scans,
    pose_lattice,
)
from soda.learn.features import FeatureMap
from soda.sim.world import BatchWorld

# Lattice points of a 0.1 m lattice sit at 0.05 + 0.1 k: these poses are on it.
POSES = [(0.95, 4.95, 0.0), (4.95, 1.05, math.pi / 2), (4.95, 4.95, math.pi)]
SIGMA = 6.0  # metres; any positive value: the test's expectations are computed from it


@pytest.fixture(scope="module")
def fm(tmaze) -> FeatureMap:
    w = noise_free_scans(tmaze, np.array(POSES))
    return FeatureMap(w, np.array([10, 20, 30]), SIGMA)


def _f(fm: FeatureMap, y: np.ndarray) -> np.ndarray:
    """Eq. 3.1 by hand: exp(-||w_i - y||^2 / sigma^2) for every unit."""
    return np.exp(-((fm.weights - y) ** 2).sum(axis=1) / fm.sigma**2)


def test_lattice_keeps_the_poses_where_the_robot_fits(tmaze):
    la = pose_lattice(tmaze, 0.1)
    assert la.shape == (60, 100)
    xy = la.free_xy()
    world = BatchWorld(tmaze, 1)
    assert not world.overlaps(xy).any()
    rows, cols = np.nonzero(~la.free)
    blocked = np.stack([la.x0 + cols * la.spacing, la.y0 + rows * la.spacing], axis=1)
    assert world.overlaps(blocked).all()


def test_activation_is_one_where_the_prototype_was_taken(tmaze, fm):
    for uid, (x, y, th) in zip((10, 20, 30), POSES, strict=True):
        m = activation_map(tmaze, fm, uid, headings=[th], spacing=0.1)
        row, col = round((y - m.lattice.y0) / 0.1), round((x - m.lattice.x0) / 0.1)
        assert m.activation[row, col] == pytest.approx(1.0, abs=1e-9)
        assert m.winners[row, col] == uid
        # ... and it is the map's peak: nowhere else is the scan identical.
        assert m.peak[3] == pytest.approx(1.0, abs=1e-9)
        assert m.peak[:2] == pytest.approx((x, y), abs=1e-9)


def test_values_and_winners_match_a_scan_cast_by_hand(tmaze, fm):
    th = 0.7
    m = activation_map(tmaze, fm, 20, headings=[th], spacing=0.25)
    world = BatchWorld(tmaze, 1, laser_noise=False, motor_noise=False)
    rows, cols = np.nonzero(m.lattice.free)
    rng = np.random.default_rng(0)
    for k in rng.choice(rows.size, 40, replace=False):
        r, c = rows[k], cols[k]
        x, y = m.lattice.x0 + c * 0.25, m.lattice.y0 + r * 0.25
        f = _f(fm, world.scan_at((x, y, th)))
        assert m.activation[r, c] == pytest.approx(f[1], rel=1e-6, abs=1e-12)
        # The winner map is the argmax of the activations (distance ties: none here).
        assert m.winners[r, c] == fm.ids[int(np.argmax(f))]
    assert np.isnan(m.activation[~m.lattice.free]).all()
    assert (m.winners[~m.lattice.free] == -1).all()


def test_max_over_headings_is_at_least_every_single_heading(tmaze, fm):
    th = headings_rad(8)
    field = activation_field(tmaze, fm, th, spacing=0.2)
    for uid in (10, 20, 30):
        mx = field.for_unit(uid)
        for h in th:
            one = activation_map(tmaze, fm, uid, headings=[h], spacing=0.2)
            free = mx.lattice.free
            assert (mx.activation[free] >= one.activation[free] - 1e-12).all()
        # The best heading's scan gives exactly the maximum, and its winner is W_u.
        rows, cols = np.nonzero(mx.lattice.free)
        world = BatchWorld(tmaze, 1, laser_noise=False)
        for k in range(0, rows.size, max(1, rows.size // 15)):
            r, c = rows[k], cols[k]
            x, y = mx.lattice.x0 + c * 0.2, mx.lattice.y0 + r * 0.2
            f = _f(fm, world.scan_at((x, y, float(mx.best_heading[r, c]))))
            assert mx.activation[r, c] == pytest.approx(f[fm.index_of(uid)], rel=1e-6)
            assert mx.winners[r, c] == fm.ids[int(np.argmax(f))]


def test_refusals(tmaze, fm):
    with pytest.raises(ValueError, match="spacing"):
        pose_lattice(tmaze, 0.0)
    with pytest.raises(ValueError, match="more than 100"):
        activation_field(tmaze, fm, 16, spacing=0.1, max_scans=100)
    with pytest.raises(KeyError):
        activation_field(tmaze, fm, [0.0], spacing=0.5).for_unit(99)
    with pytest.raises(ValueError, match="sigma"):
        activation_field(tmaze, FeatureMap(fm.weights, fm.ids, float("nan")), [0.0], 0.5)
    with pytest.raises(ValueError, match="overlaps a wall"):
        noise_free_scans(tmaze, np.array([[0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="heading"):
        headings_rad(0)
