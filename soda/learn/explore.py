"""Exploration: the random walk over A0 that trains the Homeostatic-GNG (Sec. 3.1 step 2, 4.2).

The robot wanders "by selecting randomly from its set of A0 actions" (Sec. 4.2: 500,000
steps in the T-Maze, about 14 simulated hours) and the GNG is trained "with the input
vector y received on each step". For step ``t = 1 .. T``::

    a_t ~ Uniform(A0)                                 (a0 forward, a1 back, a2 left, a3 right)
    y_t = scan after applying a_t for one 0.1 s step  (world.rollout: noise, stall, laser)
    gng.update(y_t)                                   (steps (iii)-(x) of ``gng``)

Decisions (the thesis is silent on them):

- The action of step ``t`` is ``floor(4 u)`` with ``u`` the counter-based uniform keyed on
  ``(seed, robot 0, t, STREAM_USER)`` (``soda.sim.rng``): a pure function of the seed and the
  step, so the walk does not depend on the chunk size and a run can be cut and resumed.
- The GNG's two initial units are the first two scans (PLASTK placed them uniformly at
  random in the input space; starting on the data avoids a wasted transient). Every scan,
  those two included, is then trained on, so ``gng.steps`` equals the steps walked.
- The robot starts at the map's first recorded start pose (T-Maze: top-left end, facing
  east), or at the roomiest free spot of a map without one; ``start="random"`` draws a
  collision-free pose from the seed instead.
- Automatic stop (Sec. 7.4: "resetting the timeout clock each time a new feature is
  added"): with ``stop_after = S``, exploration ends at the first step ``t`` with
  ``t - last_growth_step >= S`` (``last_growth_step`` = 0 before the first insertion), but
  not before step 2. The chunking makes the stop exact: no chunk runs past the earliest step
  at which the clock could expire.

**The walk over TF macros** (``walk="tf"``, ACES, Sec. 4.3: "a random walk over
trajectory-following options ... The GNG was trained on each primitive step while the TF
macros were running"). The robot repeats one primitive action ``a_i``, drawn uniformly when
the macro begins, until the winner changes (the TF termination, eq. 3.5) or it has stalled
``TFParams.stall_limit`` steps in a row or run ``TFParams.max_steps`` steps (Sec. 3.3's
caps); then it draws the next. **Decisions:** the macros are the open-loop TF macro of
Table 3.1, not learned TF policies (the thesis learned and then discarded TF policies during
this walk; its text calls what ran "the TF macros", and learning options on a network that
grows under them is left out); ``a_i`` is ``floor(4 u)`` with ``u`` keyed on the macro's
first step, as above; the winner of step ``t`` is the unit nearest ``y_t`` in the network
before it trains on ``y_t`` (while the network has fewer than two units there is no winner
and the macro goes on). The walk is stepped one primitive step at a time (the next action
depends on the network the last scan trained), so it costs a Python call per step.

Logged quantities (one formula each; ``explore.json`` repeats them under ``definitions``):

- ``quantisation_error``: mean over the scans ``y`` since the previous record (at most the
  last ``min(chunk, history_every)``, every ``error_stride``-th one from the oldest, to keep
  logging cheap; with the default ``chunk = history_every``: the last chunk's) of
  ``||y - w_s1(y)|| / ||y||``, with the network as it stands after training on them.
- ``growth_statistic``: ``mean_i(beta E_i)``, the homeostatic quantity that step (ix)
  compares with ``error_threshold`` (in steady state, the mean relative error per input over
  the last ~1/beta inputs divided by the number of units).
- ``coverage_error``: ``quantisation_error`` of the final network over scans sampled
  evenly along the whole walk (at most ``coverage_samples`` of them): how well the feature
  set covers everything the robot saw, not only where it was last.
- ``visited_fraction``: of the 1 m x 1 m bins holding a place where the robot fits and that
  is connected to the start, the fraction holding a pose of the trail (sampled every
  ``pose_every`` steps): how much of the map the walk reached.

Cost: the simulator (~7 us a step in the T-Maze) plus the GNG (O(units x 180) a step); both
run as compiled kernels over chunks of ``chunk`` steps, so Python overhead is per chunk.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numba import njit
from scipy import ndimage

from soda.learn.gng import GNGParams, HomeostaticGNG
from soda.learn.trajectory_following import TFParams
from soda.sim.grid import OccupancyGrid
from soda.sim.motor import A0
from soda.sim.poses import clearance_m, default_start, sample_free_poses
from soda.sim.rng import STREAM_USER, stream_key, uniform
from soda.sim.world import BatchWorld

WALKS = ("a0", "tf")
"""``ExploreConfig.walk``: over primitive actions, or over open-loop TF macros."""


def map_walk(grid: OccupancyGrid) -> str:
    """The walk the thesis explored this map with: its metadata's ``explore_walk`` (aces4:
    "tf", Sec. 4.3), else "a0" (Sec. 4.2). A map fact, kept with the map."""
    walk = grid.meta.get("explore_walk", "a0")
    if walk not in WALKS:
        raise ValueError(
            f"map {grid.name!r}: explore_walk {walk!r} must be one of {', '.join(WALKS)}"
        )
    return str(walk)


STOP_STEPS = "steps"
"""Stop reason: the requested number of steps was walked."""
STOP_NO_GROWTH = "no_growth"
"""Stop reason: no unit was added for ``stop_after`` steps (Sec. 7.4)."""

DEFINITIONS = {
    "quantisation_error": "mean over the scans y since the previous record (at most the last "
    "min(chunk, history_every), every error_stride-th from the oldest) of ||y - w_s1(y)|| / "
    "||y||, network after training on them (dimensionless)",
    "growth_statistic": "mean_i(beta * E_i), compared with error_threshold every lambda steps "
    "(dimensionless)",
    "coverage_error": "mean over scans sampled evenly along the whole walk of "
    "||y - w_s1(y)|| / ||y||, final network (dimensionless)",
    "units": "alive GNG units",
    "edges": "GNG edges",
    "units_added": "insertions by growth so far (initial two units not counted)",
    "units_deleted": "units removed for losing their last edge so far",
    "wall_s": "seconds since exploration started (simulator + GNG + logging)",
    "trail": "robot pose [x m, y m, theta rad] every pose_every steps (after that step)",
    "visited_fraction": "fraction of the 1 m bins reachable from the start (holding a cell "
    "where the robot fits) that hold a trail pose",
}


@dataclass(frozen=True)
class ExploreConfig:
    """One exploration run; defaults are the thesis's T-Maze set-up (Sec. 4.2)."""

    steps: int = 500_000
    """Primitive steps to walk (Sec. 4.2: 500,000 in the T-Maze, "about 14 simulated hours")."""
    seed: int = 0
    """Seeds the walk's actions and the world's motor and laser noise (separate streams)."""
    gng: GNGParams = field(default_factory=GNGParams)
    """Homeostatic-GNG parameters (Sec. 4.2 defaults, the same for T-Maze and ACES)."""
    stop_after: int | None = None
    """Stop once no unit was added for this many steps (Sec. 7.4); None walks all ``steps``."""
    start: str = "map"
    """"map": the map's first start pose (else its roomiest spot); "random": a free pose
    drawn from the seed."""
    chunk: int = 10_000
    """Steps simulated and trained per compiled call (plumbing: memory vs Python overhead)."""
    history_every: int = 10_000
    """Steps between two history records (units, edges, errors, wall time)."""
    pose_every: int = 500
    """Steps between two recorded robot poses (the walk's trail)."""
    error_stride: int = 10
    """The chunk's quantisation error is measured on every ``error_stride``-th scan (plumbing:
    measuring all of them cost more than training on them)."""
    coverage_samples: int = 10_000
    """At most this many scans, evenly spaced along the walk, kept for ``coverage_error``."""
    walk: str = "a0"
    """"a0": a uniformly random primitive action every step (Sec. 4.2, the T-Maze); "tf": a
    random walk over open-loop TF macros (Sec. 4.3, ACES; the module docstring)."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"ExploreConfig.{name} = {getattr(self, name)!r}: {why}")

        for name in (
            "steps",
            "chunk",
            "history_every",
            "pose_every",
            "error_stride",
            "coverage_samples",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise bad(name, "must be a positive integer")
        if self.steps < 2:
            raise bad("steps", "must be at least 2 (the first two scans start the GNG)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise bad("seed", "must be an integer")
        if self.seed < 0:
            raise bad("seed", "must be non-negative")
        if self.stop_after is not None and (
            isinstance(self.stop_after, bool)
            or not isinstance(self.stop_after, int | np.integer)
            or self.stop_after < 1
        ):
            raise bad("stop_after", "must be a positive integer or None")
        if self.start not in ("map", "random"):
            raise bad("start", "must be 'map' or 'random'")
        if self.walk not in WALKS:
            raise bad("walk", f"must be one of {', '.join(map(repr, WALKS))}")
        if not isinstance(self.gng, GNGParams):
            raise bad("gng", "must be a GNGParams")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TFMacro:
    """The TF macro in progress of a walk over macros (``action`` -1: none yet)."""

    action: int = -1
    unit: int | None = None
    """The winner where it began (None: no network yet)."""
    stalls: int = 0
    """Consecutive stalled steps."""
    length: int = 0
    """Primitive steps so far."""


@dataclass(frozen=True)
class ExploreProgress:
    """What a progress callback receives with every history record."""

    step: int
    total: int
    units: int
    edges: int
    quantisation_error: float
    growth_statistic: float
    wall_s: float


@dataclass
class ExploreResult:
    """A finished exploration: the trained network and what happened on the way."""

    gng: HomeostaticGNG
    config: ExploreConfig
    map_name: str
    steps: int
    """Steps actually walked (= ``gng.steps``)."""
    stopped_early: bool
    reason: str
    """``STOP_STEPS`` or ``STOP_NO_GROWTH``."""
    history: dict[str, list[float]]
    """Columns ``step, units, edges, units_added, units_deleted, quantisation_error,
    growth_statistic, wall_s``, one entry per record (see the module docstring)."""
    trail: np.ndarray
    """(M, 3) poses [x m, y m, theta rad] every ``pose_every`` steps (plus the start)."""
    coverage_error: float
    visited_fraction: float
    wall_s: float
    sim_s: float
    """Seconds in the simulator's compiled rollout."""
    gng_s: float
    """Seconds in ``gng.train``."""

    def summary(self) -> dict[str, Any]:
        """The scalars of the run (JSON-ready)."""
        g = self.gng
        return {
            "map": self.map_name,
            "seed": self.config.seed,
            "steps": self.steps,
            "steps_requested": self.config.steps,
            "stopped_early": self.stopped_early,
            "reason": self.reason,
            "stop_after": self.config.stop_after,
            "walk": self.config.walk,
            "units": g.n_units,
            "edges": g.n_edges,
            "units_added": g.units_added,
            "units_deleted": g.units_deleted,
            "last_growth_step": g.last_growth_step,
            "quantisation_error": self.history["quantisation_error"][-1],
            "growth_statistic": self.history["growth_statistic"][-1],
            "coverage_error": self.coverage_error,
            "visited_fraction": self.visited_fraction,
            "mean_edge_length_m": _finite_or_none(g.mean_edge_length),
            "wall_s": self.wall_s,
            "sim_s": self.sim_s,
            "gng_s": self.gng_s,
            "us_per_step": 1e6 * self.wall_s / self.steps,
        }


@njit(cache=True)
def random_actions(seed: int, robot: int, first_step: int, n: int, n_actions: int) -> np.ndarray:
    """(n,) int64 actions of steps ``first_step .. first_step + n - 1`` (0-based step index):
    ``floor(n_actions * u)``, u the first uniform of stream (seed, robot, step, STREAM_USER)."""
    out = np.empty(n, np.int64)
    for t in range(n):
        u = uniform(stream_key(seed, robot, first_step + t, STREAM_USER), 0)
        a = int(u * n_actions)
        out[t] = a if a < n_actions else n_actions - 1
    return out


class Explorer:
    """Sec. 4.2's exploration as a resumable object: the one implementation of the walk.

    ``advance(n)`` walks and trains up to ``n`` more steps (fewer at the end of the walk or
    at the no-growth stop), in compiled chunks of at most ``config.chunk`` steps cut at the
    next history record; ``explore()`` runs it to the end in one call, the lab's explore
    run in the chunks its worker chooses (single steps included). Whatever the cut, the
    walk, the network and the history are the same (the actions and the noise are pure
    functions of the seed and the step; a scan walked before the network exists waits in
    ``pending``). ``state()`` / ``restore()`` carry everything but the network across a
    checkpoint.

    The record's ``quantisation_error`` is taken over the scans since the previous record,
    at most the last ``min(chunk, history_every)`` of them (``window``), every
    ``error_stride``-th from the oldest: with the default ``chunk = history_every`` these are
    exactly the last chunk's scans.
    """

    def __init__(self, grid: OccupancyGrid, config: ExploreConfig | None = None) -> None:
        cfg = config if config is not None else ExploreConfig()
        self.grid = grid
        self.config = cfg
        self.world = BatchWorld(grid, seed=cfg.seed)
        if cfg.start == "map":
            pose = np.array([default_start(grid)])
        else:
            pose = sample_free_poses(grid, 1, self.world.robot.radius + 0.05, seed=cfg.seed)
        self.world.reset(pose)
        # Velocities of the four primitive actions (4, 2) [v m/s, w rad/s] in this map's basis.
        self.action_vel = self.world.motor.velocities(A0)
        self.stride = max(1, math.ceil(cfg.steps / cfg.coverage_samples))
        self.samples: list[np.ndarray] = []
        self.trail: list[np.ndarray] = [self.world.poses[0].copy()]
        self.history: dict[str, list[float]] = {k: [] for k in HISTORY_KEYS}
        self.gng: HomeostaticGNG | None = None
        dim = self.world.laser.n_beams
        self.pending = np.empty((0, dim))  # scans walked before the network exists (< 2)
        self._cap = min(cfg.chunk, cfg.history_every)
        self._window = np.empty((self._cap, dim))  # ring buffer of the latest scans
        self.window_n = 0  # scans in the window since the previous record
        self.steps = 0
        self.reason = STOP_STEPS
        self.stopped_early = False
        self.sim_s = self.gng_s = self.wall_s = 0.0
        self.macro = TFMacro()  # walk "tf": the macro in progress

    def done(self) -> bool:
        return self.steps >= self.config.steps or self.stopped_early

    def advance(self, n: int, progress: Callable[[ExploreProgress], None] | None = None) -> int:
        """Walk and train up to ``n`` more steps; returns how many were walked."""
        cfg = self.config
        t_start = self.steps
        t0 = time.perf_counter()
        while self.steps - t_start < n and not self.done():
            t = self.steps
            k = min(
                n - (t - t_start),
                cfg.chunk,
                cfg.steps - t,
                cfg.history_every - t % cfg.history_every,
            )
            if cfg.stop_after is not None:
                # Never run past the earliest step at which the no-growth clock could expire.
                last = self.gng.last_growth_step if self.gng is not None else 0
                k = max(1, min(k, last + cfg.stop_after - t))
            if cfg.walk == "tf":
                scans = self._walk_macros(t, k)
            else:
                t1 = time.perf_counter()
                scans = _walk(
                    self.world, self.action_vel, cfg.seed, t, k, cfg.pose_every, self.trail
                )
                t2 = time.perf_counter()
                self._train(scans)
                self.sim_s += t2 - t1
                self.gng_s += time.perf_counter() - t2
            self.steps = t + k
            self._keep(scans, t)
            expired = (
                self.steps < cfg.steps
                and self.gng is not None
                and _expired(self.gng, cfg.stop_after, self.steps)
            )
            if self.steps % cfg.history_every == 0 or self.steps == cfg.steps or expired:
                self.wall_s += time.perf_counter() - t0
                t0 = time.perf_counter()
                self._record(progress)
            if expired:
                self.stopped_early, self.reason = True, STOP_NO_GROWTH
        self.wall_s += time.perf_counter() - t0
        return self.steps - t_start

    def run(self, progress: Callable[[ExploreProgress], None] | None = None) -> ExploreResult:
        """Walk to the end and return the result."""
        self.advance(self.config.steps - self.steps, progress)
        return self.result()

    def result(self) -> ExploreResult:
        assert self.gng is not None, "no scan has been trained on yet"
        gng = self.gng
        coverage = gng.quantisation_error(np.concatenate(self.samples), relative=True)
        trail = np.array(self.trail)
        return ExploreResult(
            gng=gng,
            config=self.config,
            map_name=self.grid.name,
            steps=self.steps,
            stopped_early=self.stopped_early,
            reason=self.reason,
            history=self.history,
            trail=trail,
            coverage_error=coverage,
            visited_fraction=visited_fraction(self.grid, trail, self.world.robot.radius),
            wall_s=self.wall_s,
            sim_s=self.sim_s,
            gng_s=self.gng_s,
        )

    def window(self) -> np.ndarray:
        """The scans the next record's quantisation error is taken over (oldest first)."""
        m = min(self.window_n, self._cap)
        end = self.window_n % self._cap
        return self._window[np.arange(end - m, end) % self._cap]

    def _walk_macros(self, first: int, n: int) -> np.ndarray:
        """Steps ``first + 1 .. first + n`` of the walk over TF macros, each scan trained on
        as it comes (the module docstring): (n, beams) scans."""
        cfg, w, m = self.config, self.world, self.macro
        tf = TFParams()
        out = np.empty((n, w.laser.n_beams), np.float64)
        for k in range(n):
            t = first + k
            if m.action < 0:  # a new macro: its action, and the winner where it begins
                m.action = int(random_actions(cfg.seed, 0, t, 1, len(self.action_vel))[0])
                m.unit = self._winner(w.ranges[0])
                m.stalls = m.length = 0
            t1 = time.perf_counter()
            w.step(self.action_vel[m.action][None, :])
            t2 = time.perf_counter()
            y = w.ranges[0].copy()
            out[k] = y
            j = self._winner(y)
            self._train(y[None, :])
            self.sim_s += t2 - t1
            self.gng_s += time.perf_counter() - t2
            m.length += 1
            m.stalls = m.stalls + 1 if w.stall[0] else 0
            changed = j is not None and m.unit is not None and j != m.unit
            stalled = tf.stall_limit is not None and m.stalls >= tf.stall_limit
            if changed or stalled or m.length >= tf.max_steps:
                m.action = -1
            if (t + 1) % cfg.pose_every == 0:
                self.trail.append(w.poses[0].copy())
        return out

    def _winner(self, y: np.ndarray) -> int | None:
        """The unit nearest ``y`` in the network as it stands (None before it exists)."""
        return None if self.gng is None else self.gng.winner(y)

    def _train(self, scans: np.ndarray) -> None:
        if self.gng is None:
            buf = np.concatenate([self.pending, scans])
            if len(buf) < 2:  # the first two scans start the network
                self.pending = buf
                return
            self.gng = HomeostaticGNG(
                buf.shape[1], self.config.gng, seed=self.config.seed, init_weights=buf[:2]
            )
            self.pending = buf[:0]
            scans = buf
        self.gng.train(scans)

    def _keep(self, scans: np.ndarray, first: int) -> None:
        for row in scans[-self._cap :]:
            self._window[self.window_n % self._cap] = row
            self.window_n += 1
        # Coverage samples: the scans of steps stride, 2 stride, ... (1-based).
        off = (-(first + 1)) % self.stride
        if off < len(scans):
            self.samples.append(scans[off :: self.stride].astype(np.float32))

    def _record(self, progress: Callable[[ExploreProgress], None] | None) -> None:
        gng = self.gng
        if gng is None:
            return
        win = self.window()
        self.window_n = 0
        q = gng.quantisation_error(win[:: self.config.error_stride], relative=True)
        h = self.history
        h["step"].append(self.steps)
        h["units"].append(gng.n_units)
        h["edges"].append(gng.n_edges)
        h["units_added"].append(gng.units_added)
        h["units_deleted"].append(gng.units_deleted)
        h["quantisation_error"].append(q)
        h["growth_statistic"].append(float(np.mean(gng.params.beta * gng.errors)))
        h["wall_s"].append(self.wall_s)
        if progress is not None:
            progress(
                ExploreProgress(
                    self.steps,
                    self.config.steps,
                    gng.n_units,
                    gng.n_edges,
                    q,
                    h["growth_statistic"][-1],
                    self.wall_s,
                )
            )

    # -- checkpoints (plumbing) ---------------------------------------------------------

    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, JSON) of everything but the network, for ``restore``."""
        w = self.world
        samples = (
            np.concatenate(self.samples)
            if self.samples
            else np.empty((0, w.laser.n_beams), np.float32)
        )
        arrays = {
            "poses": w.poses.copy(),
            "world_steps": w.steps.copy(),
            "ranges": w.ranges.copy(),
            "stall": w.stall.copy(),
            "trail": np.array(self.trail).reshape(-1, 3),
            "pending": self.pending,
            "window": self.window(),
            "samples": samples,
        }
        doc = {
            "steps": self.steps,
            "window_n": self.window_n,
            "history": self.history,
            "stopped_early": self.stopped_early,
            "reason": self.reason,
            "sim_s": self.sim_s,
            "gng_s": self.gng_s,
            "wall_s": self.wall_s,
            "macro": asdict(self.macro),
        }
        return arrays, doc

    def restore(self, arrays: Any, doc: dict[str, Any], gng: HomeostaticGNG | None) -> None:
        """Put back what ``state`` gave (and the network saved beside it)."""
        w = self.world
        w.reset(arrays["poses"])
        # After reset: it may consume a counter value for its scan; the saved one is exact.
        w.steps[:] = arrays["world_steps"]
        w.ranges[:] = arrays["ranges"]
        w.stall[:] = arrays["stall"]
        self.trail[:] = list(np.asarray(arrays["trail"]).reshape(-1, 3))
        self.pending = np.array(arrays["pending"], dtype=np.float64)
        window = np.array(arrays["window"], dtype=np.float64)
        samples = np.array(arrays["samples"], dtype=np.float32)
        self.samples = [samples] if len(samples) else []
        self.steps = int(doc["steps"])
        self.window_n = int(doc["window_n"])
        end = self.window_n % self._cap
        for i, row in enumerate(window):
            self._window[(end - len(window) + i) % self._cap] = row
        self.history = {k: list(doc["history"][k]) for k in HISTORY_KEYS}
        self.stopped_early = bool(doc["stopped_early"])
        self.reason = doc["reason"]
        self.sim_s, self.gng_s, self.wall_s = doc["sim_s"], doc["gng_s"], doc["wall_s"]
        self.macro = TFMacro(**doc.get("macro", {}))
        self.gng = gng
        if gng is not None and gng.steps != self.steps:
            raise ValueError(f"the network has {gng.steps} steps, the exploration {self.steps}")


HISTORY_KEYS = (
    "step",
    "units",
    "edges",
    "units_added",
    "units_deleted",
    "quantisation_error",
    "growth_statistic",
    "wall_s",
)
"""The columns of ``ExploreResult.history`` (one entry per record)."""


def explore(
    grid: OccupancyGrid,
    config: ExploreConfig | None = None,
    progress: Callable[[ExploreProgress], None] | None = None,
) -> ExploreResult:
    """Random walk over A0 on ``grid``, training a Homeostatic-GNG on every step's scan
    (``Explorer`` run to its end).

    ``progress`` (optional) is called with every history record (every ``history_every``
    steps and at the end), e.g. to drive a progress bar.
    """
    return Explorer(grid, config).run(progress)


def visited_fraction(
    grid: OccupancyGrid, trail: np.ndarray, radius: float, bin_m: float = 1.0
) -> float:
    """Fraction of the ``bin_m`` square bins reachable from ``trail[0]`` that ``trail`` enters.

    A bin is reachable if it holds a cell whose centre clears every wall by ``radius`` and
    that is connected (4-neighbours) to the start's cell through such cells.
    """
    fits = clearance_m(grid) > radius
    labels, _ = ndimage.label(fits)
    r0, c0 = grid.world_to_cell(float(trail[0, 0]), float(trail[0, 1]))
    inside = 0 <= r0 < grid.rows and 0 <= c0 < grid.cols
    lab = labels[r0, c0] if inside else 0
    rows, cols = np.nonzero(labels == lab if lab > 0 else fits)
    ox, oy = grid.origin
    res = grid.resolution
    nx = int(np.ceil(grid.width_m / bin_m)) + 1

    def code(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.floor((y - oy) / bin_m).astype(np.int64) * nx + np.floor((x - ox) / bin_m).astype(
            np.int64
        )

    reachable = np.unique(code(ox + (cols + 0.5) * res, oy + (rows + 0.5) * res))
    visited = np.unique(code(trail[:, 0], trail[:, 1]))
    if reachable.size == 0:
        return float("nan")
    return float(np.isin(reachable, visited).sum() / reachable.size)


# -- plumbing ----------------------------------------------------------------------------------


def _walk(
    world: BatchWorld,
    action_vel: np.ndarray,
    seed: int,
    first_step: int,
    n: int,
    pose_every: int,
    trail: list[np.ndarray],
) -> np.ndarray:
    """Steps ``first_step + 1 .. first_step + n``: (n, beams) float64 scans; appends to
    ``trail`` the pose after every step that is a multiple of ``pose_every``."""
    vel = action_vel[random_actions(seed, 0, first_step, n, len(action_vel))][:, None, :]
    out = np.empty((n, world.laser.n_beams), np.float64)
    done = 0
    while done < n:
        # Cut the rollout at the next multiple of pose_every to read the pose there.
        k = min(n - done, pose_every - (first_step + done) % pose_every)
        out[done : done + k] = world.rollout(vel[done : done + k], record=True)[:, 0, :]
        done += k
        if (first_step + done) % pose_every == 0:
            trail.append(world.poses[0].copy())
    return out


def _expired(gng: HomeostaticGNG, stop_after: int | None, t: int) -> bool:
    return stop_after is not None and t - gng.last_growth_step >= stop_after


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None
