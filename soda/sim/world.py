"""Batched worlds: K independent robots on one map, stepped in one compiled call.

One primitive step of robot k (all of Sec. 4.1):

1. motor noise (eq. 4.1-4.2) on the commanded (v, w), keyed on (seed, robot, step, MOTOR);
2. Stage's move, reverted whole on collision with the stall bit set (``robot``);
3. the 180-beam scan at the resulting pose (``laser``), exact for the grid;
4. range noise (two Gaussian-and-rounding stages), keyed on (seed, robot, step, LASER).

Every random number is a pure function of its key (``rng``), so robot k's trajectory and
scans are bit-identical whatever the number of robots in the batch and their order; only
the robot's id, the seed and its own step count matter.

``BatchWorld`` is the thin stateful shell (poses, step counters, ids) around the pure
kernel ``step_batch``; everything that learns or watches the robot builds on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, types
from numba.experimental import structref

from soda.sim.borrowed import borrowed
from soda.sim.geometry import WallGeometry, default_scan_kernel, wall_geometry
from soda.sim.grid import OccupancyGrid
from soda.sim.laser import LaserParams, add_range_noise, cast_scan
from soda.sim.motor import MotorBasis
from soda.sim.rng import STREAM_LASER, STREAM_MOTOR, normal, stream_key
from soda.sim.robot import RobotParams, disc_overlaps, noisy_velocity, stage_move
from soda.sim.sensors import compass, xy_bins


@njit(cache=True, inline="always")
def sense(pose, step, robot_id, seed, laser_noise, laser, cells, res, gx0, gy0, geo, out):
    """Steps 3-4 for one robot: the exact scan at ``pose`` and its noise, into ``out``."""
    cos_b, sin_b, max_range, sigma, quantum = laser
    cast_scan(pose[0], pose[1], pose[2], cos_b, sin_b, max_range, cells, res, gx0, gy0, geo, out)
    if laser_noise:
        key = stream_key(seed, robot_id, step, STREAM_LASER)
        scratch = geo[2][2]  # the scan's beam buffer, free again once the scan is done
        add_range_noise(out, max_range, sigma, quantum, key, scratch.reshape(scratch.size))


@njit(cache=True)
def step_batch(
    poses,
    steps,
    robot_ids,
    seed,
    commands,
    motor_noise,
    laser_noise,
    robot,
    laser,
    cells,
    res,
    gx0,
    gy0,
    geo,
    ranges_out,
    stall_out,
):
    """One primitive step of every robot, in place. See the module docstring.

    poses (K, 3) [x, y, theta]; steps (K,) int64 per-robot step counters (incremented);
    robot_ids (K,) int64; commands (K, 2) [v m/s, w rad/s]; robot = (radius, dt, k_vv, k_vw,
    k_wv, k_ww); laser = (cos_b, sin_b, max_range, sigma, quantum); ranges_out (K, beams).
    """
    radius, dt, k_vv, k_vw, k_wv, k_ww = robot
    for k in range(poses.shape[0]):
        x = poses[k, 0]
        y = poses[k, 1]
        th = poses[k, 2]
        v = commands[k, 0]
        w = commands[k, 1]
        if motor_noise:
            key = stream_key(seed, robot_ids[k], steps[k], STREAM_MOTOR)
            v, w = noisy_velocity(v, w, normal(key, 0), normal(key, 1), k_vv, k_vw, k_wv, k_ww)
        nx, ny, nth = stage_move(x, y, th, v, w, dt)
        if disc_overlaps(nx, ny, radius, cells, res, gx0, gy0):
            stall_out[k] = True
        else:
            stall_out[k] = False
            poses[k, 0] = nx
            poses[k, 1] = ny
            poses[k, 2] = nth
        sense(
            poses[k],
            steps[k],
            robot_ids[k],
            seed,
            laser_noise,
            laser,
            cells,
            res,
            gx0,
            gy0,
            geo,
            ranges_out[k],
        )
        steps[k] += 1


@structref.register
class _KernelArgsType(types.StructRef):
    """numba's type of ``_KernelArgs``."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


class _KernelArgs(structref.StructRefProxy):
    """A world's arrays and layouts that ``step_batch`` reads and writes, as one object
    (plumbing: numba's dispatcher then unboxes one argument per call from Python instead of
    some 25 arrays in nested tuples, which cost about as much as the step itself)."""


structref.define_proxy(_KernelArgs, _KernelArgsType, ["args"])


@njit(cache=True)
def _step_packed(packed, seed, commands, motor_noise, laser_noise):
    """``step_batch`` on the arrays of ``packed`` (a ``_KernelArgs``)."""
    a = packed.args
    step_batch(
        a[0],
        a[1],
        a[2],
        seed,
        commands,
        motor_noise,
        laser_noise,
        a[3],
        a[4],
        a[5],
        a[6],
        a[7],
        a[8],
        a[9],
        a[10],
        a[11],
    )


@njit(cache=True)
def scan_batch(
    poses, steps, robot_ids, seed, laser_noise, laser, cells, res, gx0, gy0, geo, ranges_out
):
    """Scans at given poses without moving (reset observations, probes); noise keyed like a step."""
    for k in range(poses.shape[0]):
        sense(
            poses[k],
            steps[k],
            robot_ids[k],
            seed,
            laser_noise,
            laser,
            cells,
            res,
            gx0,
            gy0,
            geo,
            ranges_out[k],
        )


@njit(cache=True)
def overlaps_batch(xy, radius, cells, res, gx0, gy0, out):
    for k in range(xy.shape[0]):
        out[k] = disc_overlaps(xy[k, 0], xy[k, 1], radius, cells, res, gx0, gy0)


@dataclass
class StepResult:
    """What K robots sensed after one step; arrays are views valid until the next step."""

    ranges: np.ndarray  # (K, n_beams) metres
    stall: np.ndarray  # (K,) bool: the commanded move was blocked and reverted
    poses: np.ndarray  # (K, 3) x m, y m, theta rad in (-pi, pi]


class BatchWorld:
    """K robots on one map. ``step`` advances all of them by one primitive step.

    Args:
        grid: the map.
        n_robots: K.
        seed: the world's seed; robot k's noise depends only on (seed, robot id, its step).
        robot, laser: body and sensor parameters (thesis defaults).
        motor: the abstract motor interface for ``step_motor``; default from the map's meta.
        motor_noise, laser_noise: switch the two noise sources (both on in the thesis).
        robot_ids: (K,) ids; default 0..K-1. Robots with the same id and seed are replicas.
        scan: the exact scan kernel, ``"segments"`` (segments first) or ``"buckets"``
            (the beam-by-beam bucket walk, the measured baseline); both give bit-identical
            ranges. Default: the faster one for the map (``default_scan_kernel``).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        n_robots: int = 1,
        seed: int = 0,
        *,
        robot: RobotParams | None = None,
        laser: LaserParams | None = None,
        motor: MotorBasis | None = None,
        motor_noise: bool = True,
        laser_noise: bool = True,
        robot_ids: np.ndarray | None = None,
        geometry: WallGeometry | None = None,
        scan: str | None = None,
    ) -> None:
        if n_robots < 1:
            raise ValueError(f"n_robots must be at least 1, got {n_robots}")
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        self.grid = grid
        self.seed = int(seed)
        self.robot = robot or RobotParams()
        self.laser = laser or LaserParams()
        self.motor = motor or MotorBasis.for_map(grid.meta)
        self.motor_noise = bool(motor_noise)
        self.laser_noise = bool(laser_noise)
        self.geometry = geometry if geometry is not None else wall_geometry(grid)
        angles = self.laser.beam_angles()
        self._laser_args = (
            np.cos(angles),
            np.sin(angles),
            float(self.laser.max_range),
            float(self.laser.noise_sigma),
            float(self.laser.noise_quantum),
        )
        r = self.robot
        self._robot_args = (
            float(r.radius),
            float(r.dt),
            float(r.k_vv),
            float(r.k_vw),
            float(r.k_wv),
            float(r.k_ww),
        )
        self.scan_kernel = scan if scan is not None else default_scan_kernel(self.geometry)
        self._geo = self.geometry.kernel_args(self.laser, self.scan_kernel)
        self._grid_args = (grid.cells, grid.resolution, grid.origin[0], grid.origin[1])
        self.n_robots = int(n_robots)
        ids = np.arange(n_robots) if robot_ids is None else np.asarray(robot_ids)
        if ids.shape != (n_robots,):
            raise ValueError(f"robot_ids must have shape ({n_robots},), got {ids.shape}")
        self.robot_ids = ids.astype(np.int64)
        # The state arrays are updated in place by the kernels, never rebound.
        self.poses = np.zeros((n_robots, 3))
        self.steps = np.zeros(n_robots, dtype=np.int64)
        self.ranges = np.zeros((n_robots, self.laser.n_beams))
        self.stall = np.zeros(n_robots, dtype=np.bool_)
        # ``step``'s arguments, built on its first call (numba compiles the constructor
        # once per process: about 0.5 s, docs/benchmarks.md).
        self._packed: _KernelArgs | None = None

    # -- state -------------------------------------------------------------------------
    def overlaps(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) centres -> (N,) whether a robot disc there would overlap a wall."""
        xy = np.ascontiguousarray(np.atleast_2d(xy), dtype=np.float64)
        out = np.zeros(xy.shape[0], dtype=np.bool_)
        overlaps_batch(xy, self.robot.radius, *self._grid_args, out)
        return out

    def reset(self, poses: np.ndarray, steps: np.ndarray | int | None = None) -> StepResult:
        """Place the robots at ``poses`` (K, 3) [x, y, theta_rad] and scan; refuses walls.

        ``steps`` sets the robots' step counters (which key their noise); by default they
        keep running, so a new episode never replays an earlier one's noise. The reset scan
        consumes one counter value, so the first step's noise differs from the scan's.
        """
        poses = np.array(poses, dtype=np.float64).reshape(self.n_robots, 3)
        bad = np.flatnonzero(self.overlaps(poses[:, :2]))
        if bad.size:
            x, y = poses[bad[0], :2]
            raise ValueError(
                f"start pose ({x:.3f}, {y:.3f}) of robot {int(bad[0])} overlaps a wall or leaves the map"
            )
        self.poses[:] = poses
        if steps is not None:
            self.steps[:] = steps
        self.stall[:] = False
        scan_batch(
            self.poses,
            self.steps,
            self.robot_ids,
            self.seed,
            self.laser_noise,
            self._laser_args,
            *self._grid_args,
            self._geo,
            self.ranges,
        )
        self.steps += 1
        return StepResult(self.ranges, self.stall, self.poses)

    def step(self, commands: np.ndarray) -> StepResult:
        """One step with physical commands (K, 2) [v m/s, w rad/s]."""
        commands = np.ascontiguousarray(commands, dtype=np.float64).reshape(self.n_robots, 2)
        packed = self._packed
        if packed is None:
            packed = self._packed = _KernelArgs(
                (
                    self.poses,
                    self.steps,
                    self.robot_ids,
                    self._robot_args,
                    self._laser_args,
                    *self._grid_args,
                    self._geo,
                    self.ranges,
                    self.stall,
                )
            )
        _step_packed(packed, self.seed, commands, self.motor_noise, self.laser_noise)
        return StepResult(self.ranges, self.stall, self.poses)

    def rollout(self, velocities: np.ndarray, record: bool = False) -> np.ndarray | None:
        """Many steps in one compiled call: velocities (T, K, 2) [v m/s, w rad/s].

        Returns the (T, K, n_beams) float32 scans when ``record``, else None; the world's
        ``ranges``, ``stall`` and ``poses`` hold the last step's values.
        """
        velocities = np.ascontiguousarray(velocities, dtype=np.float64)
        if velocities.ndim != 3 or velocities.shape[1:] != (self.n_robots, 2):
            raise ValueError(
                f"velocities must have shape (T, {self.n_robots}, 2), got {velocities.shape}"
            )
        n = velocities.shape[0]
        out = np.zeros(
            (n, self.n_robots, self.laser.n_beams) if record else (0, 0, 0), dtype=np.float32
        )
        rollout_batch(
            self.poses,
            self.steps,
            self.robot_ids,
            self.seed,
            velocities,
            self.motor_noise,
            self.laser_noise,
            self._robot_args,
            self._laser_args,
            *self._grid_args,
            self._geo,
            self.ranges,
            self.stall,
            out,
        )
        return out if record else None

    def step_motor(self, u: np.ndarray) -> StepResult:
        """One step with motor vectors (K, 2) in units of the motor basis (e.g. rows of A0)."""
        return self.step(self.motor.velocities(u))

    # -- sensors for the navigation learner (Ch. 6) ------------------------------------
    def compass(self) -> np.ndarray:
        return compass(self.poses[:, 2])

    def xy_bins(self, bin_size: float = 10.0) -> np.ndarray:
        xmin, _, ymin, _ = self.grid.extent
        return xy_bins(self.poses[:, :2], (xmin, ymin), bin_size)

    # -- single-pose helpers -----------------------------------------------------------
    def scan_at(
        self, pose: tuple[float, float, float], *, noise: bool = False, step: int = 0
    ) -> np.ndarray:
        """The scan a robot (id 0) would read at ``pose`` (theta in radians)."""
        p = np.array([pose], dtype=np.float64)
        out = np.zeros((1, self.laser.n_beams))
        scan_batch(
            p,
            np.array([step], dtype=np.int64),
            self.robot_ids[:1],
            self.seed,
            noise,
            self._laser_args,
            *self._grid_args,
            self._geo,
            out,
        )
        return out[0]


@njit(cache=True)
def rollout_batch(
    poses,
    steps,
    robot_ids,
    seed,
    velocities,
    motor_noise,
    laser_noise,
    robot,
    laser,
    cells,
    res,
    gx0,
    gy0,
    geo,
    ranges_out,
    stall_out,
    record,
):
    """``T = velocities.shape[0]`` steps in one call; velocities (T, K, 2) [v, w].

    When ``record`` has shape (T, K, n_beams) every step's scan is copied into it (for
    feature learning in chunks); pass a (0, 0, 0) array to keep only the last scan.
    """
    keep = record.shape[0] == velocities.shape[0]
    # Uncounted views for the loop (``borrowed``; 2-3 % faster here, docs/benchmarks.md).
    poses, steps, robot_ids, velocities, laser, cells, geo, ranges_out, stall_out = borrowed(
        (poses, steps, robot_ids, velocities, laser, cells, geo, ranges_out, stall_out)
    )
    for t in range(velocities.shape[0]):
        step_batch(
            poses,
            steps,
            robot_ids,
            seed,
            velocities[t],
            motor_noise,
            laser_noise,
            robot,
            laser,
            cells,
            res,
            gx0,
            gy0,
            geo,
            ranges_out,
            stall_out,
        )
        if keep:
            _copy_scans(record, t, ranges_out)


@njit(cache=True)
def _copy_scans(record, t, ranges):
    # Kept out of rollout_batch's loop: inlined there, it made every step 4x slower
    # (measured 22 us vs 5.4 us per step on the T-Maze), presumably by defeating LLVM's
    # optimisation of the inlined step through possible aliasing.
    for k in range(ranges.shape[0]):
        for b in range(ranges.shape[1]):
            record[t, k, b] = ranges[k, b]
