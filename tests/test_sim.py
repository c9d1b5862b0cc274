"""Simulator correctness: geometry beam by beam, walls, noise statistics, determinism."""

from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soda.sim import reference
from soda.sim.geometry import wall_geometry
from soda.sim.grid import OCCUPIED, OccupancyGrid
from soda.sim.laser import LaserParams
from soda.sim.motor import A0, MotorBasis
from soda.sim.robot import RobotParams
from soda.sim.sensors import compass, xy_bins
from soda.sim.world import BatchWorld


def square_room(side: float = 4.0, wall: float = 0.2, res: float = 0.05) -> OccupancyGrid:
    """A side x side free square centred on (0, 0), walls ``wall`` thick."""
    n_wall = round(wall / res)
    n = round(side / res) + 2 * n_wall
    cells = np.full((n, n), OCCUPIED, dtype=np.uint8)
    cells[n_wall:-n_wall, n_wall:-n_wall] = 0
    half = side / 2 + wall
    return OccupancyGrid(cells, res, (-half, -half), {"name": "square"})


def random_rooms(seed: int, res: float = 0.1, size: int = 60) -> OccupancyGrid:
    """A walled box with random rectangular obstacles."""
    rng = np.random.default_rng(seed)
    cells = np.zeros((size, size), dtype=np.uint8)
    cells[:2], cells[-2:], cells[:, :2], cells[:, -2:] = OCCUPIED, OCCUPIED, OCCUPIED, OCCUPIED
    for _ in range(8):
        r, c = rng.integers(2, size - 8, 2)
        h, w = rng.integers(1, 8, 2)
        cells[r : r + h, c : c + w] = OCCUPIED
    return OccupancyGrid(cells, res, (-1.0, -2.0))


def free_poses(world: BatchWorld, rng: np.random.Generator, n: int) -> np.ndarray:
    xmin, xmax, ymin, ymax = world.grid.extent
    out = []
    while len(out) < n:
        p = np.array(
            [rng.uniform(xmin, xmax), rng.uniform(ymin, ymax), rng.uniform(-math.pi, math.pi)]
        )
        if not world.overlaps(p[None, :2])[0]:
            out.append(p)
    return np.array(out)


# -- geometry, beam by beam ------------------------------------------------------------


@pytest.mark.parametrize("theta", [0.0, 0.3, math.pi / 2, -2.0])
def test_square_room_ranges_match_geometry_beam_by_beam(theta):
    world = BatchWorld(square_room(), laser_noise=False, motor_noise=False)
    ranges = world.scan_at((0.0, 0.0, theta))
    a = theta + LaserParams().beam_angles()
    expected = 2.0 / np.maximum(np.abs(np.cos(a)), np.abs(np.sin(a)))
    np.testing.assert_allclose(ranges, expected, rtol=0, atol=1e-9)


def test_off_centre_pose_and_max_range():
    # A long corridor: looking along it the beam runs out of range (8 m) and reads max range.
    res = 0.05
    cells = np.full((44, 400), OCCUPIED, dtype=np.uint8)
    cells[4:40, 4:396] = 0  # free: x in [0.2, 19.8], y in [0.2, 2.0]
    world = BatchWorld(OccupancyGrid(cells, res), laser_noise=False, motor_noise=False)
    r = world.scan_at((1.0, 0.7, 0.0))
    angles = LaserParams().beam_angles()
    assert r[0] == pytest.approx(0.5)  # straight right (-90 deg): wall at y = 0.2
    assert r[179] == pytest.approx(1.3)  # straight left: wall at y = 2.0
    ahead = np.abs(angles) < math.atan2(0.5, 8.0) * 0.9  # nearer wall: 0.5 m right
    assert np.all(r[ahead] == 8.0)


def test_beam_convention_right_to_left():
    angles = LaserParams().beam_angles()
    assert angles[0] == pytest.approx(-math.pi / 2)
    assert angles[179] == pytest.approx(math.pi / 2)
    assert np.allclose(np.diff(angles), math.pi / 179)
    # A wall only on the robot's left is seen by the high-numbered beams.
    res = 0.05
    cells = np.zeros((100, 100), dtype=np.uint8)
    cells[:, :2] = cells[:, -2:] = cells[:2] = OCCUPIED
    cells[60:, :] = OCCUPIED  # wall at y = 3.0 (north)
    world = BatchWorld(OccupancyGrid(cells, res), laser_noise=False, motor_noise=False)
    r = world.scan_at((2.5, 2.0, 0.0))  # facing east: north is to the left
    assert r[179] == pytest.approx(1.0)
    assert r[0] > 1.5


# -- walls are walls -------------------------------------------------------------------


def _points_along(pose, angle, dist, res):
    n = max(int(dist / (res / 8)), 1)
    t = np.linspace(0.0, dist, n, endpoint=False)
    return pose[0] + t * math.cos(angle), pose[1] + t * math.sin(angle)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_no_beam_passes_through_an_occupied_cell(seed):
    grid = random_rooms(seed)
    world = BatchWorld(grid, laser_noise=False, motor_noise=False)
    rng = np.random.default_rng(seed)
    pose = free_poses(world, rng, 1)[0]
    ranges = world.scan_at(tuple(pose))
    angles = pose[2] + world.laser.beam_angles()
    occ = grid.occupied
    for b in range(0, 180, 3):
        xs, ys = _points_along(pose, angles[b], ranges[b] - 1e-9, grid.resolution)
        rows = np.floor((ys - grid.origin[1]) / grid.resolution).astype(int)
        cols = np.floor((xs - grid.origin[0]) / grid.resolution).astype(int)
        assert not occ[rows, cols].any(), f"beam {b} passes through a wall"
        if ranges[b] < world.laser.max_range:
            # Just past the reading is a wall: the beam stopped at the first occupied cell.
            end = ranges[b] + 1e-6
            row, col = grid.world_to_cell(
                pose[0] + end * math.cos(angles[b]), pose[1] + end * math.sin(angles[b])
            )
            assert occ[row, col]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), actions=st.lists(st.integers(0, 3), min_size=50, max_size=400))
def test_disc_never_overlaps_a_wall(seed, actions):
    grid = random_rooms(seed)
    # Big motor units make collisions frequent.
    world = BatchWorld(grid, seed=seed, motor=MotorBasis(drive_mps=1.0, turn_dps=90.0))
    world.reset(free_poses(world, np.random.default_rng(seed), 1))
    for a in actions:
        before = world.poses.copy()
        res = world.step_motor(A0[[a]])
        x, y, _ = res.poses[0]
        assert not reference.disc_overlaps(grid, x, y, world.robot.radius)
        if res.stall[0]:
            assert np.array_equal(res.poses, before), "a stalled step must revert the whole pose"


def test_driving_into_a_wall_stalls_and_stays_put():
    world = BatchWorld(square_room(), motor_noise=False, laser_noise=False)
    world.reset([[1.7, 0.0, 0.0]])  # 0.1 m from the east wall's contact point
    stalls = [bool(world.step_motor(A0[[0]]).stall[0]) for _ in range(10)]
    assert stalls[:4] == [False] * 4 and all(stalls[4:])
    assert world.poses[0, 0] == pytest.approx(1.8)  # touching: 2.0 - radius
    assert not world.step_motor(A0[[1]]).stall[0]  # backing off is free


# -- motor noise (eq. 4.1-4.2) ---------------------------------------------------------


@pytest.mark.parametrize("command", [(0.25, 0.0), (0.0, math.radians(20)), (0.5, 0.3)])
def test_motor_noise_statistics_match_eq_4_1_4_2(command):
    k = 20_000
    v, w = command
    p = RobotParams()
    world = BatchWorld(square_room(side=8.0), n_robots=k, seed=7, laser_noise=False)
    world.reset(np.zeros((k, 3)))
    world.step(np.tile(command, (k, 1)))
    dist = world.poses[:, 0] / p.dt  # heading 0: x displacement = v' dt
    rot = world.poses[:, 2] / p.dt
    sv = p.k_vv * abs(v) + p.k_vw * abs(w)
    sw = p.k_wv * abs(v) + p.k_ww * abs(w)
    tol = 4 / math.sqrt(k)  # ~4 standard errors
    assert np.mean(dist) == pytest.approx(v, abs=tol * max(sv, 1e-12) + 1e-12)
    assert np.mean(rot) == pytest.approx(w, abs=tol * max(sw, 1e-12) + 1e-12)
    assert np.std(dist) == pytest.approx(sv, rel=0.05, abs=1e-12)
    assert np.std(rot) == pytest.approx(sw, rel=0.05, abs=1e-12)


def test_motor_noise_statistics_over_many_steps_of_one_robot():
    """One robot, 20,000 steps: per-step displacement along the old heading is v' dt."""
    p = RobotParams()
    world = BatchWorld(square_room(side=8.0), seed=9, laser_noise=False)
    world.reset([[0.0, 0.0, 0.0]])
    v, w = 0.25, math.radians(20)
    vs, ws = [], []
    for t in range(20_000):
        before = world.poses[0].copy()
        # Alternate forward and backward so the robot stays in the middle of the room.
        sign = 1.0 if t % 2 == 0 else -1.0
        world.step(np.array([[sign * v, w]]))
        d = world.poses[0, :2] - before[:2]
        vs.append(sign * (d[0] * math.cos(before[2]) + d[1] * math.sin(before[2])) / p.dt)
        ws.append(math.remainder(world.poses[0, 2] - before[2], 2 * math.pi) / p.dt)
    sv = p.k_vv * v + p.k_vw * w
    sw = p.k_wv * v + p.k_ww * w
    assert not world.stall.any()
    assert np.mean(vs) == pytest.approx(v, abs=4 * sv / math.sqrt(len(vs)))
    assert np.mean(ws) == pytest.approx(w, abs=4 * sw / math.sqrt(len(ws)))
    assert np.std(vs) == pytest.approx(sv, rel=0.04)
    assert np.std(ws) == pytest.approx(sw, rel=0.04)


def test_range_noise_is_two_rounded_gaussian_stages_and_spares_max_range():
    res = 0.05
    cells = np.full((44, 400), OCCUPIED, dtype=np.uint8)
    cells[4:40, 4:396] = 0
    world = BatchWorld(OccupancyGrid(cells, res), n_robots=4000, seed=3, motor_noise=False)
    world.reset(np.tile([1.0, 0.7, 0.0], (4000, 1)))
    right, ahead = world.ranges[:, 0], world.ranges[:, 90]
    assert np.all(ahead == 8.0)  # max-range readings carry no noise
    assert np.allclose(right * 1000, np.round(right * 1000))  # millimetres
    assert np.mean(right) == pytest.approx(0.5, abs=0.001)
    # Two independent 10 mm stages plus rounding: sqrt(2) * 10 mm, a little more.
    assert np.std(right) == pytest.approx(0.010 * math.sqrt(2), rel=0.08)


# -- determinism -----------------------------------------------------------------------


def _walk(world: BatchWorld, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    poses, scans = [], []
    for a in actions:
        r = world.step_motor(A0[a])
        poses.append(r.poses.copy())
        scans.append(r.ranges.copy())
    return np.array(poses), np.array(scans)


def test_same_seed_same_trajectory_bit_for_bit_whatever_the_batch():
    grid = random_rooms(5)
    rng = np.random.default_rng(1)
    start = free_poses(BatchWorld(grid), rng, 3)
    actions = rng.integers(0, 4, (150, 3))
    batched = BatchWorld(grid, n_robots=3, seed=11)
    batched.reset(start)
    poses_b, scans_b = _walk(batched, actions)
    # Each robot alone, with its own id, in reverse order.
    for k in (2, 1, 0):
        solo = BatchWorld(grid, n_robots=1, seed=11, robot_ids=np.array([k]))
        solo.reset(start[[k]])
        poses_s, scans_s = _walk(solo, actions[:, [k]])
        assert np.array_equal(poses_s[:, 0], poses_b[:, k])
        assert np.array_equal(scans_s[:, 0], scans_b[:, k])
    # A different seed gives a different trajectory.
    other = BatchWorld(grid, n_robots=3, seed=12)
    other.reset(start)
    assert not np.array_equal(_walk(other, actions)[0], poses_b)


def test_rollout_equals_step_by_step():
    grid = random_rooms(2)
    rng = np.random.default_rng(0)
    start = free_poses(BatchWorld(grid), rng, 2)
    actions = rng.integers(0, 4, (100, 2))
    a, b = BatchWorld(grid, 2, seed=4), BatchWorld(grid, 2, seed=4)
    a.reset(start)
    b.reset(start)
    _, scans = _walk(a, actions)
    record = b.rollout(b.motor.velocities(A0[actions]), record=True)
    assert np.array_equal(a.poses, b.poses)
    assert np.array_equal(scans.astype(np.float32), record)


def test_step_reads_the_seed_and_the_noise_switches_of_the_moment():
    """``step`` passes the world's seed and noise switches on every call (a checkpoint
    restores the seed by assignment): a world given a new seed steps like one built with it."""
    grid = random_rooms(2)
    rng = np.random.default_rng(1)
    start = free_poses(BatchWorld(grid), rng, 1)
    a = BatchWorld(grid, seed=4)
    a.reset(start)
    a.step(a.motor.velocities(A0[[0]]))
    a.seed, a.laser_noise = 7, False
    b = BatchWorld(grid, seed=7, laser_noise=False)
    b.reset(a.poses.copy())
    b.steps[:] = a.steps
    for act in rng.integers(0, 4, 30):
        ra = a.step(a.motor.velocities(A0[[act]]))
        rb = b.step(b.motor.velocities(A0[[act]]))
        assert np.array_equal(ra.poses, rb.poses) and np.array_equal(ra.ranges, rb.ranges)
    assert np.array_equal(a.ranges[0], a.scan_at(tuple(a.poses[0])))  # no range noise now


def test_compiled_step_matches_numpy_reference():
    grid = random_rooms(9)
    world = BatchWorld(grid, seed=21)
    rng = np.random.default_rng(3)
    world.reset(free_poses(world, rng, 1))
    pose = world.poses[0].copy()
    for a in rng.integers(0, 4, 300):
        command = tuple(world.motor.velocities(A0[a]))
        pose, ranges, stall = reference.step(
            world.geometry, grid, pose, command, seed=21, robot_id=0, step_index=int(world.steps[0])
        )
        res = world.step(np.array([command]))
        np.testing.assert_allclose(res.poses[0], pose, atol=1e-12)
        np.testing.assert_allclose(res.ranges[0], ranges, atol=1.0000001e-3)
        assert bool(res.stall[0]) == stall


# -- independent oracle: pymunk ---------------------------------------------------------


def test_ranges_agree_with_pymunk_segment_queries():
    """pymunk (Chipmunk2D) queries against one box per occupied cell: no shared code."""
    grid = random_rooms(17, res=0.1, size=50)
    space = pymunk.Space()
    ox, oy = grid.origin
    res = grid.resolution
    for row, col in np.argwhere(grid.occupied):
        x0, y0 = ox + col * res, oy + row * res
        space.add(
            pymunk.Poly.create_box_bb(space.static_body, pymunk.BB(x0, y0, x0 + res, y0 + res))
        )
    world = BatchWorld(grid, laser_noise=False, motor_noise=False)
    rng = np.random.default_rng(0)
    max_range = world.laser.max_range
    for pose in free_poses(world, rng, 20):
        ranges = world.scan_at(tuple(pose))
        for b, a in enumerate(pose[2] + world.laser.beam_angles()):
            end = (pose[0] + max_range * math.cos(a), pose[1] + max_range * math.sin(a))
            hit = space.segment_query_first(tuple(pose[:2]), end, 0.0, pymunk.ShapeFilter())
            expected = max_range if hit is None else hit.alpha * max_range
            assert ranges[b] == pytest.approx(expected, abs=1e-6), f"beam {b} at {pose}"


# -- extra sensors, motor interface ------------------------------------------------------


def test_compass_sectors():
    deg = np.radians([0, 22, 23, 90, 180, -180, -90, -23, -22, 135])
    assert compass(deg).tolist() == [0, 0, 1, 2, 4, 4, 6, 7, 0, 3]


def test_compass_scalar_path_equals_the_array_path():
    edges = np.arange(-8, 9) * (np.pi / 8)  # every sector boundary, and around it
    theta = np.concatenate(
        [
            edges,
            np.nextafter(edges, 9),
            np.nextafter(edges, -9),
            np.random.default_rng(0).uniform(-np.pi, np.pi, 500),
        ]
    )
    scalar = [compass(float(t)) for t in theta] + [compass(t) for t in theta]  # float, np.float64
    assert all(isinstance(c, np.int64) for c in scalar)
    assert scalar == compass(theta).tolist() * 2


def test_xy_bins():
    xy = np.array([[0.0, 0.0], [9.99, 10.0], [35.0, 4.0]])
    assert xy_bins(xy, (0.0, 0.0), 10.0).tolist() == [[0, 0], [0, 1], [3, 0]]
    with pytest.raises(ValueError, match="bin size"):
        xy_bins(xy, (0.0, 0.0), 0.0)


def test_primitive_actions_tables_4_1_and_4_2():
    tmaze = MotorBasis.for_map({"motor": {"drive_mps": 0.25, "turn_dps": 20.0}})
    aces = MotorBasis.for_map({"motor": {"drive_mps": 0.5, "turn_dps": 20.0}})
    dt = RobotParams().dt
    np.testing.assert_allclose(
        tmaze.velocities(A0) * dt,
        [[0.025, 0], [-0.025, 0], [0, math.radians(2)], [0, -math.radians(2)]],
    )
    np.testing.assert_allclose(aces.velocities(A0)[:2, 0] * dt, [0.05, -0.05])


def test_reset_refuses_a_pose_in_a_wall():
    world = BatchWorld(square_room())
    with pytest.raises(ValueError, match="overlaps a wall"):
        world.reset([[1.95, 0.0, 0.0]])


def test_boundary_segments_of_a_clean_room_are_merged():
    geometry = wall_geometry(square_room())
    # Four inner faces plus four outer faces of the wall ring.
    assert geometry.n_segments == 8
