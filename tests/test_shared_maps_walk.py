"""Every real map in ../shared/maps: a robot random-walks 10,000 steps and never overlaps a wall."""

from __future__ import annotations

import numpy as np
import pytest
from realmaps import REAL_MAPS, shared_maps_dir

from soda.sim import reference
from soda.sim.mapio import load_map
from soda.sim.motor import A0, MotorBasis
from soda.sim.poses import sample_free_poses
from soda.sim.world import BatchWorld

STEPS = 10_000


@pytest.mark.parametrize(
    ("name", "kwargs"), [(m[0], m[1]) for m in REAL_MAPS], ids=[m[0] for m in REAL_MAPS]
)
def test_random_walk_never_overlaps_a_wall(name, kwargs):
    grid = load_map(shared_maps_dir() / name, **kwargs)
    # 10 cm steps and 9 degree turns: the walk covers metres and meets many walls.
    world = BatchWorld(grid, n_robots=2, seed=1, motor=MotorBasis(drive_mps=1.0, turn_dps=90.0))
    world.reset(sample_free_poses(grid, 2, world.robot.radius, seed=2))
    rng = np.random.default_rng(3)
    # Persistent actions (runs of 20 steps) drive the robots into walls rather than dithering.
    actions = np.repeat(rng.integers(0, 4, (STEPS // 20, 2)), 20, axis=0)
    stalls = 0
    for t in range(STEPS):
        result = world.step_motor(A0[actions[t]])
        stalls += int(result.stall.sum())
        for x, y, _ in result.poses:  # checked by the independent numpy implementation
            assert not reference.disc_overlaps(grid, x, y, world.robot.radius), (
                f"step {t}: ({x}, {y})"
            )
    assert world.steps.tolist() == [STEPS + 1] * 2  # the reset scan consumes one count
    assert stalls > 0, "the walk never met a wall: the test would prove nothing"
