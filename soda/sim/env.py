"""Gymnasium environments for the Ch. 6 navigation task, one robot or K robots in one kernel.

One primitive step of the navigation task (Sec. 6.1, 6.3; spec section 6):

    d_t   = || (x_t, y_t) - goal ||                             (robot centre to goal, metres)
    r_t   = 0     if d_t <= goal_radius                         (goal reached: terminated)
          = -6    elif stall_t                                  (the move was blocked)
          = -1    otherwise                                     (an ordinary step)
    truncated_t = not terminated_t and t >= max_steps           (time-out: 10,000 / 30,000)

"0 for reaching the goal, -1 for taking a step, -6 for stalling" (Sec. 6.1) lists three
outcomes of a step; we read them as exclusive, so a stalled step earns -6 in all, not
-1 - 6 = -7 (decision, recorded here and in :class:`NavRewards`).

The physics, noise and sensors are those of :class:`~soda.sim.world.BatchWorld`; this
module only adds the task (start, goal, rewards, time-out) and Gymnasium's API on top:
:class:`SodaNavEnv` (one robot) and :class:`SodaNavVectorEnv` (K robots stepped by one
compiled call, autoreset on the next step). ``register_envs`` (run at import) registers
``soda/TMaze-v0`` and ``soda/ACES4-v0``.

Noise and seeds: every random number of robot k is a pure function of (world seed, robot id,
the robot's own step counter). ``reset(seed=s)`` sets the world seed to ``s`` and the counter
to 0, so the same seed gives the same episode bit for bit; an unseeded ``reset()`` keeps
the counter running, so the next episode meets fresh noise. Each observation (a reset's
scan as much as a step's) consumes one counter value, which is why robot k of a vector env
reproduces a single env with ``robot_id=k`` exactly, across resets too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

# Re-exported: the ids are registered by ``import soda`` (``soda.registration``).
from soda.registration import ENV_IDS, register_envs  # noqa: F401
from soda.sim.grid import OCCUPIED, UNKNOWN, OccupancyGrid
from soda.sim.laser import LaserParams
from soda.sim.mapio import load_map
from soda.sim.motor import A0
from soda.sim.poses import default_start, sample_free_poses
from soda.sim.robot import RobotParams, wrap_angle
from soda.sim.sensors import compass as compass_sector
from soda.sim.world import BatchWorld, scan_batch

DEFAULT_GOAL_RADIUS_M = 0.5
"""Sec. 6.1: reached when the robot's centroid passes within 500 mm of the target point."""
DEFAULT_MAX_STEPS = 10_000
"""Sec. 6.1: T-Maze episodes time out after 10,000 primitive steps. A map whose metadata
records ``timeout_steps`` has its own (``maps/aces4.yaml``: 30,000, Sec. 6.3)."""
ACES_XY_BIN_M = 10.0
"""Sec. 6.3: "the x and y positions were tiled into ten-meter bins"."""
RENDER_MAX_SIDE_PX = 800
"""Longest side of an ``rgb_array`` frame at most; larger maps are subsampled."""
RENDER_MIN_SIDE_PX = 400
"""Smaller maps are magnified by a whole factor towards this longest side."""


# -- the task: pure data and pure functions ------------------------------------------------


@dataclass(frozen=True)
class NavRewards:
    """The navigation reward (Sec. 6.1), per primitive step."""

    goal: float = 0.0
    """Reward of the step that brings the robot centre within the goal radius."""
    step: float = -1.0
    """Reward of an ordinary primitive step."""
    stall: float = -6.0
    """Reward of a step whose move was blocked (the stall bit is 1). It replaces ``step``:
    "-1 for taking a step, -6 for stalling" (Sec. 6.1) lists exclusive outcomes, so a stall
    costs -6 in all (decision; -7 would be the additive reading)."""


@dataclass(frozen=True)
class NavTask:
    """Where an episode starts and ends (Sec. 6.1, 6.3). Build one with :func:`resolve_task`."""

    start: tuple[float, float, float]
    """Start pose: x m, y m, theta rad in (-pi, pi]. Every episode starts here (Sec. 6.1)."""
    goal: tuple[float, float]
    """Goal point, metres."""
    goal_radius: float = DEFAULT_GOAL_RADIUS_M
    """Reached when the robot centre is within this many metres of ``goal`` (Sec. 6.1)."""
    max_steps: int = DEFAULT_MAX_STEPS
    """Time-out in primitive steps (Sec. 6.1: 10,000; Sec. 6.3: 30,000)."""
    xy_bin: float | None = None
    """Size in metres of the coarse position bins (Sec. 6.3: 10 m), or None for none."""
    xy_bin_counts: tuple[int, int] = (1, 1)
    """Number of x and y bins covering the map (only meaningful when ``xy_bin`` is set)."""
    rewards: NavRewards = field(default_factory=NavRewards)


def goal_distance(xy: np.ndarray, goal: Sequence[float]) -> np.ndarray:
    """(..., 2) robot centres -> (...) Euclidean distance to ``goal`` in metres."""
    return np.hypot(xy[..., 0] - goal[0], xy[..., 1] - goal[1])


def nav_reward(reached: np.ndarray, stall: np.ndarray, rewards: NavRewards) -> np.ndarray:
    """(K,) rewards of one primitive step from the goal test and the stall bit (Sec. 6.1)."""
    return np.where(reached, rewards.goal, np.where(stall, rewards.stall, rewards.step))


def resolve_task(
    grid: OccupancyGrid,
    *,
    start: str | Sequence[float] | None = None,
    goal: str | Sequence[float] | None = None,
    goal_radius: float | None = None,
    max_steps: int | None = None,
    xy_bin: float | Literal["map"] | None = "map",
    rewards: NavRewards | None = None,
    robot_radius: float = RobotParams.radius,
) -> NavTask:
    """The task on ``grid``: the arguments where given, the map's ``meta`` where not.

    See :class:`SodaNavEnv` for the meaning of each argument and its defaults.
    """
    meta = grid.meta
    starts = meta.get("starts") or {}
    targets = meta.get("targets") or {}
    tasks = meta.get("tasks") or []
    first_task = tasks[0] if tasks else (None, None)

    if start is None:
        start = first_task[0]
    if start is None:
        x, y, theta = default_start(grid)
    elif isinstance(start, str):
        if start not in starts:
            raise ValueError(
                f"map '{grid.name}' has no start named {start!r}; it has {sorted(starts)}"
            )
        x, y, theta_deg = (float(v) for v in starts[start])
        theta = math.radians(theta_deg)
    else:
        values = [float(v) for v in start]
        if len(values) not in (2, 3):
            raise ValueError(f"start must be a name or [x, y, theta_deg], got {start!r}")
        x, y = values[:2]
        theta = math.radians(values[2]) if len(values) == 3 else 0.0
    # Wrapped as the kernel wraps headings, so an autoreset (a zero-command step from the
    # start) and a reset scan from the very same floats.
    start_pose = (float(x), float(y), float(wrap_angle(theta)))

    radius = float(
        goal_radius if goal_radius is not None else meta.get("goal_radius_m", DEFAULT_GOAL_RADIUS_M)
    )
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"goal_radius must be a positive number of metres, got {radius}")

    if goal is None:
        goal = first_task[1]
    if goal is None:
        goal_xy = _default_goal(grid, start_pose, radius, robot_radius)
    elif isinstance(goal, str):
        if goal in targets:
            gx, gy = targets[goal][:2]
        elif goal in starts:
            gx, gy = starts[goal][:2]
        else:
            raise ValueError(
                f"map '{grid.name}' has no target named {goal!r}; it has {sorted(targets)}"
            )
        goal_xy = (float(gx), float(gy))
    else:
        values = [float(v) for v in goal]
        if len(values) != 2:
            raise ValueError(f"goal must be a name or [x, y], got {goal!r}")
        goal_xy = (values[0], values[1])

    if max_steps is None:
        max_steps = int(meta.get("timeout_steps", DEFAULT_MAX_STEPS))
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be at least 1, got {max_steps}")

    if isinstance(xy_bin, str):
        if xy_bin != "map":
            raise ValueError(f"xy_bin must be None, a size in metres or 'map', got {xy_bin!r}")
        xy_bin = meta.get("xy_bin_m")
    counts = (1, 1)
    if xy_bin is not None:
        xy_bin = float(xy_bin)
        if not (math.isfinite(xy_bin) and xy_bin > 0):
            raise ValueError(f"xy_bin must be a positive number of metres, got {xy_bin}")
        counts = (
            max(1, math.ceil(grid.width_m / xy_bin - 1e-9)),
            max(1, math.ceil(grid.height_m / xy_bin - 1e-9)),
        )
    return NavTask(
        start=start_pose,
        goal=goal_xy,
        goal_radius=radius,
        max_steps=int(max_steps),
        xy_bin=xy_bin,
        xy_bin_counts=counts,
        rewards=rewards or NavRewards(),
    )


def _default_goal(
    grid: OccupancyGrid, start: tuple[float, float, float], radius: float, robot_radius: float
) -> tuple[float, float]:
    """A map without tasks: its first target out of reach of the start, else the farthest of
    256 free points drawn with a fixed seed (so the default is the same every time)."""
    for xy in (grid.meta.get("targets") or {}).values():
        if math.hypot(xy[0] - start[0], xy[1] - start[1]) > radius:
            return float(xy[0]), float(xy[1])
    pts = sample_free_poses(grid, 256, robot_radius, seed=0)[:, :2]
    far = pts[int(np.argmax(goal_distance(pts, start[:2])))]
    return float(far[0]), float(far[1])


def nav_observation_space(task: NavTask, max_range: float, n_beams: int) -> spaces.Dict:
    """The observation space of one robot (see :class:`SodaNavEnv`)."""
    obs: dict[str, spaces.Space] = {
        "ranges": spaces.Box(0.0, float(max_range), (n_beams,), np.float32),
        "stall": spaces.Discrete(2),
        "compass": spaces.Discrete(8),
    }
    if task.xy_bin is not None:
        obs["xy_bin"] = spaces.MultiDiscrete(np.array(task.xy_bin_counts, dtype=np.int64))
    return spaces.Dict(obs)


def nav_action_space(continuous: bool) -> spaces.Space:
    """Discrete(4): the rows of A0; or Box([-1, -1], [1, 1]): a motor vector [drive, turn]."""
    if continuous:
        return spaces.Box(-1.0, 1.0, (2,), np.float32)
    return spaces.Discrete(len(A0))


# -- plumbing shared by the two shells -------------------------------------------------------


def _grid_of(map: str | Path | OccupancyGrid) -> OccupancyGrid:
    return map if isinstance(map, OccupancyGrid) else load_map(map)


def _observe(world: BatchWorld, task: NavTask) -> dict[str, np.ndarray]:
    """Batched observations (fresh arrays) of every robot in ``world``."""
    obs = {
        "ranges": world.ranges.astype(np.float32),  # (K, beams); astype copies
        "stall": world.stall.astype(np.int64),  # (K,)
        "compass": world.compass().astype(np.int64),  # (K,)
    }
    if task.xy_bin is not None:
        bins = world.xy_bins(task.xy_bin)  # (K, 2)
        obs["xy_bin"] = np.clip(bins, 0, np.array(task.xy_bin_counts) - 1).astype(np.int64)
    return obs


def _check_start(world: BatchWorld, task: NavTask) -> None:
    """A clear error where the task's start pose puts the robot in a wall or off the map."""
    if world.overlaps(np.array(task.start[:2]))[0]:
        raise ValueError(f"start pose {task.start} overlaps a wall or leaves the map")


def _world_and_task(
    map: str | Path | OccupancyGrid,
    n_robots: int,
    robot_ids: np.ndarray,
    *,
    robot: RobotParams | None,
    laser: LaserParams | None,
    motor_noise: bool,
    laser_noise: bool,
    **task: Any,
) -> tuple[OccupancyGrid, BatchWorld, NavTask]:
    """The map, a world of ``n_robots`` robots on it (``robot_ids`` their ids, checked by
    ``BatchWorld``) and the navigation task (``resolve_task(**task)`` with the world's robot
    radius), its start pose checked: what both shells build first."""
    grid = _grid_of(map)
    world = BatchWorld(
        grid,
        n_robots,
        0,
        robot=robot,
        laser=laser,
        motor_noise=motor_noise,
        laser_noise=laser_noise,
        robot_ids=robot_ids,
    )
    nav_task = resolve_task(grid, **task, robot_radius=world.robot.radius)
    _check_start(world, nav_task)
    return grid, world, nav_task


def _motor_vectors(actions: np.ndarray, continuous: bool) -> np.ndarray:
    """(K,) A0 indices or (K, 2) motor vectors -> (K, 2) motor vectors."""
    if continuous:
        return np.clip(np.asarray(actions, dtype=np.float64).reshape(-1, 2), -1.0, 1.0)
    return A0[np.asarray(actions, dtype=np.int64).reshape(-1)]


def _new_seed(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))


RESET_OPTIONS = ("start", "goal")
"""``reset(options=...)`` keys: a new start and/or goal (goal-conditioned use)."""


def _retask(
    grid: OccupancyGrid, task: NavTask, options: dict[str, Any], world: BatchWorld
) -> NavTask:
    """``task`` with the ``start`` and ``goal`` of ``reset(options=...)`` (names or
    coordinates, as ``resolve_task`` takes them); the rest of the task is kept."""
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(f"reset options are {list(RESET_OPTIONS)}, got {unknown}")
    x, y, theta = task.start
    new = resolve_task(
        grid,
        start=options.get("start", [x, y, math.degrees(theta)]),
        goal=options.get("goal", task.goal),
        goal_radius=task.goal_radius,
        max_steps=task.max_steps,
        xy_bin=task.xy_bin,
        rewards=task.rewards,
        robot_radius=world.robot.radius,
    )
    _check_start(world, new)
    return new


def _render_frame(
    background: np.ndarray,
    px: float,
    grid: OccupancyGrid,
    task: NavTask,
    pose: np.ndarray,
    robot_radius: float,
) -> np.ndarray:
    """(H, W, 3) uint8 picture: the map (``background``, ``px`` metres per pixel, top row =
    largest y), the goal disc in red, the robot in blue with a yellow heading tick."""
    img = background.copy()
    h, w = img.shape[:2]
    ox, oy = grid.origin
    top = oy + grid.rows * grid.resolution

    def disc(cx: float, cy: float, r: float) -> tuple[np.ndarray, np.ndarray]:
        col, row = (cx - ox) / px, (top - cy) / px
        rp = max(r / px, 1.0)
        r0, r1 = max(int(row - rp), 0), min(int(row + rp) + 2, h)
        c0, c1 = max(int(col - rp), 0), min(int(col + rp) + 2, w)
        rr, cc = np.mgrid[r0:r1, c0:c1]
        inside = (rr + 0.5 - row) ** 2 + (cc + 0.5 - col) ** 2 <= rp * rp
        return rr[inside], cc[inside]

    rr, cc = disc(task.goal[0], task.goal[1], task.goal_radius)
    img[rr, cc] = (img[rr, cc] * 0.5 + np.array([255, 0, 0]) * 0.5).astype(np.uint8)
    x, y, theta = (float(v) for v in pose)
    rr, cc = disc(x, y, robot_radius)
    img[rr, cc] = (40, 90, 230)
    for t in np.linspace(0.0, robot_radius, 8):  # heading tick
        rr, cc = disc(x + t * math.cos(theta), y + t * math.sin(theta), 0.0)
        img[rr, cc] = (255, 255, 0)
    return img


def _render_background(grid: OccupancyGrid) -> tuple[np.ndarray, float]:
    """The map as (H, W, 3) uint8, top row = largest y, and its metres per pixel: small maps
    are magnified and large ones subsampled to between 400 and 800 px on the long side."""
    side = max(grid.rows, grid.cols)
    stride = max(1, math.ceil(side / RENDER_MAX_SIDE_PX))
    zoom = max(1, RENDER_MIN_SIDE_PX // side)
    img = np.full((*grid.cells.shape, 3), 255, dtype=np.uint8)
    img[grid.cells == OCCUPIED] = 0
    img[grid.cells == UNKNOWN] = 158
    img = img[::-1][::stride, ::stride]
    img = np.repeat(np.repeat(img, zoom, axis=0), zoom, axis=1)
    return np.ascontiguousarray(img), grid.resolution * stride / zoom


# -- one robot ------------------------------------------------------------------------------


class SodaNavEnv(gym.Env[dict[str, np.ndarray], np.ndarray | int]):
    """
    ## Description

    The navigation task of Provost (2007), Ch. 6: a disc robot (an RWI Magellan Pro, 0.4 m
    across, Sec. 4.1) with a 180-beam laser range-finder must drive from a start pose to a
    goal point on an occupancy-grid map, using the primitive actions A0 of the abstract
    motor interface (Tables 4.1, 4.2). Motion is noisy (eq. 4.1-4.2), so is the laser
    (two Gaussian-and-rounding stages, about +-10 mm per beam), and a move that would
    overlap a wall is reverted and sets the stall bit (Stage's behaviour). The T-Maze task
    (Sec. 6.1) takes about 300 primitive steps at best, the ACES task (Sec. 6.3) about 1200:
    these are the thesis's *high-diameter* tasks, which SODA's learned abstract actions
    A1 shorten.

    One step is 0.1 s of simulated time (10 commands per second, Sec. 4.1).

    ## Action Space

    With ``continuous_actions=False`` (the thesis's A0) the action is an integer in
    ``{0, 1, 2, 3}``, a row of ``soda.sim.motor.A0`` applied for one step:

    | Num | Action   | Motor vector u | T-Maze (u0 = 250 mm/s, u1 = 20 deg/s) | ACES (u0 = 500 mm/s) |
    |-----|----------|----------------|---------------------------------------|----------------------|
    | 0   | forward  | [+1, 0]        | +25 mm                                | +50 mm               |
    | 1   | backward | [-1, 0]        | -25 mm                                | -50 mm               |
    | 2   | left     | [0, +1]        | +2 deg (counter-clockwise)            | +2 deg               |
    | 3   | right    | [0, -1]        | -2 deg (clockwise)                    | -2 deg               |

    With ``continuous_actions=True`` the action is a ``float32`` array of shape ``(2,)``
    in ``[-1, 1]``: a motor vector ``[drive, turn]`` in units of the map's motor basis
    (``v = drive * u0`` m/s, ``w = turn * u1``), as trajectory-following options issue
    corrective actions (Sec. 3.3). Values outside ``[-1, 1]`` are clipped.

    ## Observation Space

    A ``dict`` with the robot's sensors (the navigation learner's extra sensors, Sec. 6.1
    and 6.3, are the stall bit, the compass and, where enabled, the position bins):

    | Key       | Space                    | Meaning                                              | Unit | Min | Max                  |
    |-----------|--------------------------|------------------------------------------------------|------|-----|----------------------|
    | `ranges`  | Box(180,) float32        | laser ranges, beam 0 to the robot's right, 90 ahead, 179 to its left, 1 deg apart (Sec. 4.1) | m | 0 | 8 (max range; no hit) |
    | `stall`   | Discrete(2)              | 1 when this step's move was blocked and reverted     | -    | 0   | 1                    |
    | `compass` | Discrete(8)              | heading sector of 45 deg: 0 = east (+x), 1 = north-east, ..., 7 = south-east (CCW) | - | 0 | 7 |
    | `xy_bin`  | MultiDiscrete([nx, ny])  | only when ``xy_bin`` is set: ``floor((x - x_min) / b)``, ``floor((y - y_min) / b)`` (Sec. 6.3) | - | 0 | nx - 1, ny - 1 |

    ``info`` holds ``pose`` (``float64`` array ``[x m, y m, theta rad]``, theta in
    ``(-pi, pi]``, counter-clockwise from +x), ``steps`` (primitive steps this episode),
    ``stall`` (bool), ``distance_to_goal`` (m, robot centre to goal point) and
    ``is_success`` (the goal was reached on this step).

    For an MLP policy, ``gymnasium.wrappers.FlattenObservation`` turns the dict into one
    ``Box`` (the keys in sorted order: one-hot compass, ranges, one-hot stall, bins), e.g. Stable-Baselines3's
    ``PPO("MlpPolicy", FlattenObservation(gym.make("soda/TMaze-v0")))``; SB3's
    ``MultiInputPolicy`` takes the dict as it is.

    ## Rewards

    Per primitive step (Sec. 6.1: "a reward of 0 for reaching the goal, -1 for taking a
    step, -6 for stalling"):

    - `0` for the step that brings the robot centre within ``goal_radius`` of the goal;
    - `-6` for a step that stalls (the stall reward *replaces* the step reward: the three
      outcomes are read as exclusive, so a stall costs -6, not -7);
    - `-1` for every other step.

    With ``gamma = 1`` (Sec. 6.1) the return is minus the episode's length, less 5 per stall.

    ## Starting State

    Every episode starts at the same pose, ``start`` (Sec. 6.1: "when the robot reached the
    goal or timed out, the robot was automatically returned to the starting point"); by
    default the start of the map's first task (T-Maze: top left facing east; ACES:
    the centre-right intersection facing west). Only the sensor and motor noise differ
    between episodes. The first observation has ``stall = 0``.

    ## Episode End

    1. Termination: the robot centre is within ``goal_radius`` (default 0.5 m, Sec. 6.1)
       of the goal point after a step. The step's reward is 0.
    2. Truncation: ``max_steps`` primitive steps (default 10,000, Sec. 6.1; ACES 30,000,
       Sec. 6.3) have passed without reaching the goal.

    Afterwards call ``reset()``, which returns the robot to the start pose. Stepping on
    without a reset keeps moving the robot but the episode's results are no longer defined.

    ## Arguments

    ```python
    >>> import gymnasium as gym
    >>> import soda  # registers the ids
    >>> env = gym.make("soda/TMaze-v0", goal="bottom")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs)
    ['compass', 'ranges', 'stall']

    ```

    | Parameter            | Type                              | Default              | Description |
    |----------------------|-----------------------------------|----------------------|-------------|
    | `map`                | **str, Path, OccupancyGrid**      | `"tmaze"`            | a built-in map name (``soda.sim.mapio.builtin_map_names()``), a map path for ``load_map``, or a grid |
    | `start`              | **str or [x, y, theta_deg]**      | first task's start   | a name in ``meta['starts']`` or a pose (m, m, degrees CCW from +x); with no tasks, the map's first start or its roomiest spot |
    | `goal`               | **str or [x, y]**                 | first task's goal    | a name in ``meta['targets']`` or a point (m); with no tasks, a fixed far free point |
    | `goal_radius`        | **float**                         | meta or 0.5          | metres; ``meta['goal_radius_m']`` when the map records it (Sec. 6.1: 500 mm) |
    | `max_steps`          | **int**                           | meta or 10,000       | time-out in primitive steps; ``meta['timeout_steps']`` when recorded (Sec. 6.1; ACES 30,000, Sec. 6.3) |
    | `xy_bin`             | **float, None or "map"**          | `"map"`              | bin size (m) of the ``xy_bin`` observation, None for no bins; ``"map"``: ``meta['xy_bin_m']`` if recorded (aces4: 10 m, Sec. 6.3) else None |
    | `motor_noise`        | **bool**                          | `True`               | eq. 4.1-4.2 noise on the commanded velocities |
    | `laser_noise`        | **bool**                          | `True`               | range noise (Sec. 4.1) |
    | `continuous_actions` | **bool**                          | `False`              | see Action Space |
    | `robot_id`           | **int**                           | `0`                  | the robot's noise stream: ``robot_id=k`` replays robot k of a ``SodaNavVectorEnv`` with the same seed |
    | `render_mode`        | **None or "rgb_array"**           | `None`               | ``"rgb_array"``: ``render()`` returns an (H, W, 3) uint8 top-down picture (at most 800 px a side) |
    | `robot`, `laser`     | **RobotParams, LaserParams**      | thesis values        | body and sensor (``soda.sim.robot``, ``soda.sim.laser``) |
    | `rewards`            | **NavRewards**                    | (0, -1, -6)          | goal, step and stall rewards (Sec. 6.1) |

    ``reset(seed=s)`` seeds the simulator's counter-based noise with ``s``: the same seed and
    actions give the same episode bit for bit. ``reset()`` without a seed continues the noise
    streams (a fresh episode, still reproducible from the last seed).
    ``reset(options={"start": S, "goal": G})`` (either key; names or coordinates as the
    arguments) changes the task from this episode on: goal-conditioned use, or a shorter
    task (``soda/TMaze-Short-v0`` is top_left -> junction with a 1,000-step time-out).

    ``gymnasium.make`` wraps the env in a ``TimeLimit`` of the spec's ``max_episode_steps``
    (the registered time-out, the same as ``max_steps``, so tools can read it); the env
    truncates itself at ``max_steps`` (``gym.make(id, max_steps=N)`` changes that).

    ## Vectorized environment

    ``SodaNavVectorEnv`` steps K robots in one compiled call:

    ```python
    >>> envs = gym.make_vec("soda/TMaze-v0", num_envs=3)
    >>> envs.num_envs
    3

    ```

    ## Version History

    * v0: Initial version (T-Maze, Sec. 6.1; ACES 4th-floor-like map, Sec. 6.3).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        map: str | Path | OccupancyGrid = "tmaze",
        start: str | Sequence[float] | None = None,
        goal: str | Sequence[float] | None = None,
        goal_radius: float | None = None,
        max_steps: int | None = None,
        xy_bin: float | Literal["map"] | None = "map",
        motor_noise: bool = True,
        laser_noise: bool = True,
        continuous_actions: bool = False,
        robot_id: int = 0,
        render_mode: str | None = None,
        robot: RobotParams | None = None,
        laser: LaserParams | None = None,
        rewards: NavRewards | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.grid, self.world, self.task = _world_and_task(
            map,
            1,
            np.array([int(robot_id)]),
            robot=robot,
            laser=laser,
            motor_noise=motor_noise,
            laser_noise=laser_noise,
            start=start,
            goal=goal,
            goal_radius=goal_radius,
            max_steps=max_steps,
            xy_bin=xy_bin,
            rewards=rewards,
        )
        self.continuous_actions = bool(continuous_actions)
        self.action_space = nav_action_space(self.continuous_actions)
        self.observation_space = nav_observation_space(
            self.task, self.world.laser.max_range, self.world.laser.n_beams
        )
        self._velocities = self.world.motor.velocities(A0)[:, None, :]  # (4, 1, 2) v, w
        self._n_actions = len(A0)
        self._elapsed = 0
        self._seeded = False
        self._background: tuple[np.ndarray, float] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            self.task = _retask(self.grid, self.task, options, self.world)
        if seed is not None or not self._seeded:
            self.world.seed = int(seed) if seed is not None else _new_seed(self.np_random)
            counter = 0
            self._seeded = True
        else:
            counter = int(self.world.steps[0])
        self.world.reset(np.array([self.task.start]), steps=counter)  # the scan consumes a count
        self._elapsed = 0
        return self._obs(), self._info(False)

    def step(
        self, action: np.ndarray | int
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self.continuous_actions:
            assert self.action_space.contains(action), f"{action!r} ({type(action)}) invalid"
            self.world.step_motor(_motor_vectors(np.asarray(action), True))
        else:
            a = int(action)
            if a != action or not 0 <= a < self._n_actions:
                raise ValueError(
                    f"action must be an integer in 0..{self._n_actions - 1}, got {action!r}"
                )
            self.world.step(self._velocities[a])  # the row of A0, in m/s and rad/s
        self._elapsed += 1
        pose = self.world.poses[0]
        task = self.task
        reached = math.hypot(pose[0] - task.goal[0], pose[1] - task.goal[1]) <= task.goal_radius
        r = task.rewards
        reward = r.goal if reached else (r.stall if self.world.stall[0] else r.step)
        truncated = not reached and self._elapsed >= task.max_steps
        return self._obs(), float(reward), reached, truncated, self._info(reached)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._background is None:
            self._background = _render_background(self.grid)
        background, px = self._background
        return _render_frame(
            background, px, self.grid, self.task, self.world.poses[0], self.world.robot.radius
        )

    def _obs(self) -> dict[str, np.ndarray]:
        w = self.world
        obs: dict[str, Any] = {
            "ranges": w.ranges[0].astype(np.float32),  # a fresh array each step
            "stall": np.int64(w.stall[0]),
            "compass": np.int64(compass_sector(w.poses[0, 2])),
        }
        if self.task.xy_bin is not None:
            obs["xy_bin"] = _observe(w, self.task)["xy_bin"][0]
        return obs

    def _info(self, reached: bool) -> dict[str, Any]:
        pose = self.world.poses[0].copy()
        return {
            "pose": pose,
            "steps": self._elapsed,
            "stall": bool(self.world.stall[0]),
            "distance_to_goal": math.hypot(
                pose[0] - self.task.goal[0], pose[1] - self.task.goal[1]
            ),
            "is_success": bool(reached),
        }


# -- K robots, one kernel ---------------------------------------------------------------------


class SodaNavVectorEnv(VectorEnv):
    """K copies of :class:`SodaNavEnv` stepped together by one ``BatchWorld`` call.

    All copies share the map and the task; robot ``k`` has noise stream ``robot_ids[k]``
    (default ``k``), so with the same seed and actions it reproduces
    ``SodaNavEnv(..., robot_id=robot_ids[k])`` bit for bit whatever K is, including across
    episodes (the single env's unseeded ``reset()`` matches the autoreset here).

    Autoreset (``autoreset_mode``): ``"NextStep"`` (the default,
    ``AutoresetMode.NEXT_STEP``): when robot k terminates or truncates at step t, the call
    of step t + 1 ignores its action, returns it to the start and gives its first
    observation of the new episode with reward 0, ``terminated`` and ``truncated`` False.
    ``"SameStep"`` (``AutoresetMode.SAME_STEP``, what SB3-style trainers expect): the call
    of step t already returns robot k's first observation of the new episode, its last one
    in ``info["final_obs"][k]`` and its last info in ``info["final_info"]`` (masks
    ``_final_obs``, ``_final_info``). In both modes robot k meets the same noise as the
    single env's unseeded ``reset()``. ``reset(seed=s)`` resets every robot, with world seed
    ``s``; ``reset(options={"start": ..., "goal": ...})`` changes the task of all of them.

    Arguments are those of :class:`SodaNavEnv` (``robot_id`` becomes ``robot_ids``) plus
    ``num_envs`` (K). Observations are the batched ``dict`` (``ranges`` (K, 180) float32,
    ``stall`` (K,), ``compass`` (K,), ``xy_bin`` (K, 2) int64); rewards (K,) float64;
    ``info`` holds ``pose`` (K, 3), ``steps``, ``stall``, ``distance_to_goal`` and
    ``is_success`` (K,),
    each with the usual all-True ``_key`` mask. ``render()`` returns one frame per robot.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        map: str | Path | OccupancyGrid = "tmaze",
        start: str | Sequence[float] | None = None,
        goal: str | Sequence[float] | None = None,
        goal_radius: float | None = None,
        max_steps: int | None = None,
        xy_bin: float | Literal["map"] | None = "map",
        motor_noise: bool = True,
        laser_noise: bool = True,
        continuous_actions: bool = False,
        robot_ids: Sequence[int] | np.ndarray | None = None,
        render_mode: str | None = None,
        robot: RobotParams | None = None,
        laser: LaserParams | None = None,
        rewards: NavRewards | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        modes = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
        mode = AutoresetMode(autoreset_mode)
        if mode not in modes:
            raise ValueError(
                f"autoreset_mode must be one of {[m.value for m in modes]}, got {mode}"
            )
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        if max_steps is None:
            max_steps = max_episode_steps  # gymnasium.make_vec passes the spec's time-out
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        ids = np.arange(self.num_envs) if robot_ids is None else np.asarray(robot_ids)
        self.grid, self.world, self.task = _world_and_task(
            map,
            self.num_envs,
            ids,
            robot=robot,
            laser=laser,
            motor_noise=motor_noise,
            laser_noise=laser_noise,
            start=start,
            goal=goal,
            goal_radius=goal_radius,
            max_steps=max_steps,
            xy_bin=xy_bin,
            rewards=rewards,
        )
        self.continuous_actions = bool(continuous_actions)
        self.single_action_space = nav_action_space(self.continuous_actions)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = nav_observation_space(
            self.task, self.world.laser.max_range, self.world.laser.n_beams
        )
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=np.int64)
        self._prev_done = np.zeros(self.num_envs, dtype=np.bool_)
        self._starts = np.tile(np.array(self.task.start), (self.num_envs, 1))
        self._seeded = False
        self._background: tuple[np.ndarray, float] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None and not isinstance(seed, int | np.integer):
            raise TypeError(
                "SodaNavVectorEnv takes one integer seed for its single world (robots differ "
                f"by robot id), got {seed!r}"
            )
        super().reset(seed=seed)
        if options:
            self.task = _retask(self.grid, self.task, options, self.world)
            self._starts = np.tile(np.array(self.task.start), (self.num_envs, 1))
        if seed is not None or not self._seeded:
            self.world.seed = int(seed) if seed is not None else _new_seed(self.np_random)
            counters: np.ndarray | int = 0
            self._seeded = True
        else:
            counters = self.world.steps.copy()
        self.world.reset(self._starts, steps=counters)  # as SodaNavEnv.reset
        self._elapsed[:] = 0
        self._prev_done[:] = False
        return _observe(self.world, self.task), self._info(np.zeros(self.num_envs, np.bool_))

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        assert self.action_space.contains(np.asarray(actions, dtype=self.action_space.dtype)), (
            f"{actions!r} ({type(actions)}) invalid"
        )
        u = _motor_vectors(actions, self.continuous_actions)
        # Autoreset inside the same kernel call: a zero command from the start pose moves
        # nothing (the noise scales with |v| and |w|) and scans with the robot's next
        # counter value, which is exactly what SodaNavEnv.reset computes.
        done = self._prev_done
        self.world.poses[done] = self._starts[done]
        u[done] = 0.0
        self._elapsed[done] = 0
        self.world.step_motor(u)
        self._elapsed[~done] += 1

        reached = goal_distance(self.world.poses[:, :2], self.task.goal) <= self.task.goal_radius
        rewards = nav_reward(reached, self.world.stall, self.task.rewards).astype(np.float64)
        terminated = reached & ~done
        truncated = ~terminated & ~done & (self._elapsed >= self.task.max_steps)
        rewards[done] = 0.0
        finished = terminated | truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._prev_done = finished
            obs = _observe(self.world, self.task)
            return obs, rewards, terminated, truncated, self._info(terminated)
        # SAME_STEP: the finished robots' last observation and info go to final_obs and
        # final_info; they restart at once (a scan from the start with their next counter,
        # as SodaNavEnv.reset), and obs holds their new episode's first observation.
        info = self._info(terminated)
        if not finished.any():
            return _observe(self.world, self.task), rewards, terminated, truncated, info
        final_obs = _observe(self.world, self.task)
        self._restart(np.flatnonzero(finished))
        obs = _observe(self.world, self.task)
        info["final_obs"] = np.array(
            [
                {k: v[i] for k, v in final_obs.items()} if finished[i] else None
                for i in range(self.num_envs)
            ],
            dtype=object,
        )
        info["final_info"] = {k: v for k, v in info.items() if k != "final_obs"}
        info["_final_obs"] = finished.copy()
        info["_final_info"] = finished.copy()
        fresh = self._info(np.zeros(self.num_envs, np.bool_))
        for key in ("pose", "steps", "stall", "distance_to_goal"):
            info[key] = fresh[key]
        return obs, rewards, terminated, truncated, info

    def _restart(self, idx: np.ndarray) -> None:
        """Robots ``idx`` back at the start with a fresh scan, each with its next counter
        value (exactly ``BatchWorld.reset`` for those robots alone)."""
        w = self.world
        poses = self._starts[idx].copy()
        ranges = np.empty((idx.size, w.ranges.shape[1]))
        scan_batch(
            poses,
            w.steps[idx].copy(),
            w.robot_ids[idx].copy(),
            w.seed,
            w.laser_noise,
            w._laser_args,
            *w._grid_args,
            w._geo,
            ranges,
        )
        w.poses[idx] = poses
        w.ranges[idx] = ranges
        w.stall[idx] = False
        w.steps[idx] += 1
        self._elapsed[idx] = 0

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        if self._background is None:
            self._background = _render_background(self.grid)
        background, px = self._background
        return tuple(
            _render_frame(background, px, self.grid, self.task, pose, self.world.robot.radius)
            for pose in self.world.poses
        )

    def _info(self, reached: np.ndarray) -> dict[str, Any]:
        poses = self.world.poses.copy()
        info: dict[str, Any] = {
            "pose": poses,
            "steps": self._elapsed.copy(),
            "stall": self.world.stall.copy(),
            "distance_to_goal": goal_distance(poses[:, :2], self.task.goal),
            "is_success": reached.copy(),
        }
        mask = np.ones(self.num_envs, dtype=np.bool_)
        for key in list(info):
            info["_" + key] = mask.copy()
        return info
