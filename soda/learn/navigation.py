"""The SODA navigation agent: Sarsa(lambda) over A1 = TF then HC, over TF alone, or over A0
(Sec. 3.1 step 5, Ch. 6).

State (Sec. 6.1, 6.3), read after every decision from the stall bit of the last primitive
step, the eight-point compass (``soda.sim.sensors``) and the winner of the current scan:

    s = <stall, compass, winner>                              T-Maze        (Sec. 6.1)
    s = <stall, compass, x-bin, y-bin, winner>                ACES, 10 m    (Sec. 6.3)

Actions. A0: the four primitive actions. A1 (Sec. 3.1 step 5): in a state whose winner is
j, action i runs the option TF_ij and then HC_k on whichever unit k wins when TF ends,
composed once in ``soda.learn.high_level``: ``|A1| = |A0| = 4`` actions in every state.
TF (the ablation of Sec. 6.2): the same without the HC step. A1-oracle: A1 with the
sampling climber as the HC step (it ends at a local maximum; the settling experiment of
``docs/reproduction.md``). The options start untrained and keep learning (their own
Sarsa(lambda), Sec. 5.1-5.2) while navigation learns. The HC step stops by the net-progress
k-Markov test (``HCParams.stop``; eq. 3.12's |delta f| is ``stop="abs"``).

The agent is driven in three ways, all over the same code: ``run_episode`` (experiments),
``episode_steps`` (a stepper of one episode, one primitive step per ``next()``: the lab's
runs), and ``decide`` / ``act`` (one decision at a time: the teaching demo's policy).

Reward per primitive step (Sec. 6.1, ``soda.sim.env.NavRewards``; exclusive outcomes):

    r_t = 0 if ||(x_t, y_t) - goal|| <= 0.5 m,  else -6 if stall_t,  else -1

An A1 or TF action that ran ``tau`` primitive steps is one SMDP step of the navigation
learner (eq. 2.9-2.10, ``sarsa.smdp_return``), with ``gamma = 1``:

    rho = sum_{i=0}^{tau-1} gamma^i r_{t+i+1},      Q(s,a) += alpha e [rho + gamma^tau Q(s',a') - Q(s,a)]

Navigation Sarsa(lambda) (Sec. 6.1): ``alpha 0.1, gamma 1.0, lambda 0.9``, Q = 0 initially,
replacing traces, epsilon-greedy with ``eps(t) = 0.01 + (0.1 - 0.01) 2^(-t / 100000)``.

**Decision (the epsilon clock):** ``t`` counts *primitive* steps for every agent, the thesis's
"half-life of 100,000 (primitive) steps". A0 agents select once per primitive step, so the
learner's own clock (``SarsaLambda.steps``) is that count; A1 and TF agents set the learner's
clock to the agent's primitive-step count ``clock`` before every decision (``select`` with
``advance_clock=False``) and add the option's ``tau`` afterwards.

Episodes (Sec. 6.1, 6.3): from the start pose until the goal or the time-out (10,000
primitive steps in the T-Maze, 30,000 in ACES), then back to the start pose. The goal test
runs after *every primitive step*, also inside an option. **Decision (the goal cut-off):** an
option in progress when the robot reaches the goal (or the episode's step budget runs out)
is cut off at once: the steps it took count, its last step's reward is the goal's 0, the
navigation learner makes the terminal backup; the cut option's own learner gets no backup
for that last step (it is interrupted, not terminated: its traces are cleared when it next
starts). **Decision (the time-out):** a time-out is a truncation, not a terminal state: the
last backup bootstraps from ``Q(s', a')`` with ``a'`` greedy, like the options' safety caps.

Transition entropy (Sec. 6.2): with ``n(s, a, s')`` the number of decisions that took ``a``
in ``s`` and next decided in ``s'`` (counted over the whole run),

    H(s, a) = - sum_{s'} P(s'|s,a) log2 P(s'|s,a),   P(s'|s,a) = n(s,a,s') / sum_{s''} n(s,a,s'')
    transition_entropy = mean over the (s, a) pairs seen of H(s, a)           (bits)

(a terminal transition counts with ``s'`` the state at the goal; a pair seen once has entropy
0 and counts in the mean, as in the thesis's "averaged over all pairs").

Speed (plumbing, see ``docs/benchmarks.md``): ``run_episode`` runs every A0, A1 and TF
episode in one compiled call (``soda.learn.nav_kernels``: the simulator, the percept, every
learner's Sarsa(lambda) on arrays, and their random draws from their own ``numpy``
Generators), bit for bit the readable steppers of ``episode_steps``: ``a0_episode_steps``
over ``SarsaLambda`` for A0, the options' steppers through ``GoalWatch`` (a view of the
world that applies the goal test and the step budget after every step and says when to cut
the action off) for A1 and TF; the tests pin each pair together. The compiled tables are
mirrored into the Python learners lazily (``_DenseTable``, ``nav_kernels.CompiledActions``):
whoever reads ``navigation_learner``, ``actions``, ``tf`` or ``hc`` sees them up to date,
and may change them.

Funnelling statistics of the finished actions (``soda.learn.action_stats``: end-point spread,
null actions, ping-pong, HC winner changes) are counted as the agent runs.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
from collections.abc import Callable, Generator, Hashable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import types
from numba.typed import Dict as NumbaDict

from soda.learn.action_stats import ActionStats
from soda.learn.features import FeatureMap, check_fits_laser
from soda.learn.gng import HomeostaticGNG
from soda.learn.high_level import (
    HC_LEARNED,
    HC_SAMPLING,
    ActionOutcome,
    ActionProgress,
    HighLevelActions,
)
from soda.learn.hill_climbing import HCOptions, HCParams
from soda.learn.nav_kernels import (
    N_COMPASS,
    WATCH_SIZE,
    CompiledActions,
    a0_episode,
    options_episode,
)
from soda.learn.options import Percept, as_percept, drive, learner_seed
from soda.learn.sarsa import SarsaLambda, SarsaParams, smdp_return
from soda.learn.trajectory_following import TFOptions, TFParams
from soda.sim.env import NavTask
from soda.sim.grid import OccupancyGrid
from soda.sim.motor import A0
from soda.sim.sensors import compass as compass_sector
from soda.sim.world import BatchWorld

CONDITION_A0 = "A0"
"""Primitive actions (the baseline of Sec. 6.1)."""
CONDITION_A1 = "A1"
"""SODA's high-level actions: TF_ij, then HC on the new winner (Sec. 3.1 step 5)."""
CONDITION_TF = "TF"
"""The ablation of Sec. 6.2: TF_ij alone, no HC step."""
CONDITION_A1_ORACLE = "A1-oracle"
"""A1 with the sampling climber as the HC step (it provably ends at a local maximum of f_k;
``soda.learn.high_level.HC_SAMPLING``): the settling experiment, not the thesis's."""
CONDITIONS = (CONDITION_A0, CONDITION_A1, CONDITION_TF, CONDITION_A1_ORACLE)
COMPILED_CONDITIONS = (CONDITION_A0, CONDITION_A1, CONDITION_TF)
"""Conditions whose ``run_episode`` is one compiled call (``soda.learn.nav_kernels``)."""
HC_METHOD_OF = {CONDITION_A1: HC_LEARNED, CONDITION_TF: None, CONDITION_A1_ORACLE: HC_SAMPLING}
"""The HC step of each options condition (``HighLevelActions``)."""


@dataclass(frozen=True)
class NavParams:
    """The navigation learner's Sarsa(lambda) parameters (Sec. 6.1)."""

    alpha: float = 0.1
    """Step size (dimensionless). Sec. 6.1: 0.1."""
    gamma: float = 1.0
    """Discount per primitive step (dimensionless). Sec. 6.1: 1.0."""
    lambda_: float = 0.9
    """Trace decay (dimensionless). Sec. 6.1: 0.9."""
    epsilon0: float = 0.1
    """Initial exploration rate (probability). Sec. 6.1: 0.1."""
    epsilon_inf: float = 0.01
    """Asymptotic exploration rate (probability). Sec. 6.1: 0.01."""
    half_life: float = 100_000.0
    """Half-life of epsilon in *primitive* steps (Sec. 6.1: 100,000; see the module docstring)."""
    q_init: float = 0.0
    """Initial Q (reward units). Sec. 6.1: 0 ("initialized optimistically to 0")."""
    trace_threshold: float = 1e-4
    """Traces below this are dropped (not a thesis parameter; ``SarsaParams``). Must be > 0."""

    def __post_init__(self) -> None:
        if not self.trace_threshold > 0:
            raise ValueError("NavParams.trace_threshold must be > 0 (it bounds the live traces)")
        self.sarsa_params()

    def sarsa_params(self) -> SarsaParams:
        return SarsaParams(
            alpha=self.alpha,
            gamma=self.gamma,
            lambda_=self.lambda_,
            epsilon0=self.epsilon0,
            epsilon_inf=self.epsilon_inf,
            half_life=self.half_life,
            q_init=self.q_init,
            trace_threshold=self.trace_threshold,
        )


# --------------------------------------------------------------------------------------------
# The pure pieces
# --------------------------------------------------------------------------------------------


def nav_state(
    stall: bool | int, compass: int, winner: int, xy_bin: tuple[int, int] | None = None
) -> tuple[int, ...]:
    """The state tuple: ``(stall, compass, winner)`` or ``(stall, compass, x-bin, y-bin,
    winner)`` when ``xy_bin`` is given (Sec. 6.1, 6.3); all ints, hashed by the learner."""
    if xy_bin is None:
        return (int(bool(stall)), int(compass), int(winner))
    return (int(bool(stall)), int(compass), int(xy_bin[0]), int(xy_bin[1]), int(winner))


@dataclass(frozen=True)
class StateCoding:
    """How a pose, a stall bit and a winner become the navigation state (``nav_state``):
    the compass sector of the heading and, on a task with position bins (Sec. 6.3), the bin
    of ``(x, y)`` counted from the map's lower-left corner, clipped to the map's bins."""

    xmin: float
    ymin: float
    bin: float | None
    """Bin size in metres; None: no position bins."""
    nbx: int = 1
    nby: int = 1

    @classmethod
    def of(cls, task: NavTask, grid: OccupancyGrid) -> StateCoding:
        xmin, _, ymin, _ = grid.extent
        if task.xy_bin is None:
            return cls(float(xmin), float(ymin), None)
        nbx, nby = task.xy_bin_counts
        return cls(float(xmin), float(ymin), float(task.xy_bin), int(nbx), int(nby))

    def state(self, pose: Sequence[float], stall: bool, winner: int) -> tuple[int, ...]:
        """The state tuple of the robot at ``pose`` (x, y, theta)."""
        xy = None
        if self.bin is not None:
            bx = min(max(math.floor((pose[0] - self.xmin) / self.bin), 0), self.nbx - 1)
            by = min(max(math.floor((pose[1] - self.ymin) / self.bin), 0), self.nby - 1)
            xy = (bx, by)
        return nav_state(stall, int(compass_sector(float(pose[2]))), winner, xy)

    def places(self) -> list[tuple[int, ...]]:
        """Every ``(compass[, x-bin, y-bin])``: a state without its stall bit and winner."""
        if self.bin is None:
            return [(c,) for c in range(N_COMPASS)]
        return [
            (c, bx, by)
            for c in range(N_COMPASS)
            for bx in range(self.nbx)
            for by in range(self.nby)
        ]

    def kernel_tuple(self) -> tuple[float, float, float, int, int]:
        """``(xmin, ymin, bin or 0, nbx, nby)``: what the compiled episode codes states with."""
        return (self.xmin, self.ymin, self.bin or 0.0, self.nbx, self.nby)


def step_reward(reached: bool, stall: bool, task: NavTask) -> float:
    """Reward of one primitive step (Sec. 6.1): goal 0, else stall -6, else -1."""
    r = task.rewards
    return float(r.goal if reached else (r.stall if stall else r.step))


def pair_entropies(
    counts: Mapping[tuple[Any, int, Any], int],
    project: Callable[[Any], Any] | None = None,
    miller_madow: bool = False,
) -> dict[tuple[Any, int], float]:
    """``{(s, a): H(s, a)}`` in bits from ``{(s, a, s'): n}`` (see the module docstring).

    ``project`` maps every ``s'`` to a coarser outcome first (e.g. its winner alone), so
    the entropy is that of the projected ``P(proj(s')|s, a)``. ``miller_madow`` adds the
    Miller-Madow bias correction ``(m - 1) / (2 N ln 2)`` bits, with ``m`` the outcomes seen
    and ``N`` the count of the pair (the plug-in estimate is biased low for small N).
    """
    by_pair: dict[tuple[Any, int], dict[Any, int]] = {}
    for (s, a, s2), n in counts.items():
        if n > 0:
            out = by_pair.setdefault((s, a), {})
            key = s2 if project is None else project(s2)
            out[key] = out.get(key, 0) + int(n)
    result = {}
    for pair, outcomes in by_pair.items():
        ns = np.fromiter(outcomes.values(), dtype=np.float64)
        total = ns.sum()
        p = ns / total
        h = float(-(p * np.log2(p)).sum()) + 0.0  # + 0.0: -0.0 -> 0.0
        if miller_madow:
            h += (len(ns) - 1) / (2.0 * total * math.log(2.0))
        result[pair] = h
    return result


def transition_entropy(
    counts: Mapping[tuple[Any, int, Any], int],
    project: Callable[[Any], Any] | None = None,
    miller_madow: bool = False,
) -> float:
    """Sec. 6.2: the mean over (s, a) pairs of the entropy in bits of the empirical
    ``P(s'|s, a)``, from ``{(s, a, s'): count}``; NaN when nothing was counted. ``project``
    and ``miller_madow`` as ``pair_entropies``."""
    h = pair_entropies(counts, project, miller_madow)
    return float(np.mean(list(h.values()))) if h else math.nan


ENTROPY_PARTS = {
    "winner": lambda s2: s2[-1],
    "stall_winner": lambda s2: (s2[0], s2[-1]),
    "full": None,
}
"""The decomposition of the transition entropy (E6.2): the outcome ``s'`` seen as its winner
alone, as (stall, winner), and whole (stall, compass[, bins], winner)."""


def entropy_decomposition(
    counts: Mapping[tuple[Any, int, Any], int],
) -> dict[str, dict[str, float]]:
    """``{part: {"plugin": bits, "miller_madow": bits}}`` for every part of ``ENTROPY_PARTS``."""
    return {
        part: {
            "plugin": transition_entropy(counts, proj),
            "miller_madow": transition_entropy(counts, proj, miller_madow=True),
        }
        for part, proj in ENTROPY_PARTS.items()
    }


# --------------------------------------------------------------------------------------------
# What an episode did
# --------------------------------------------------------------------------------------------


@dataclass
class EpisodeTrace:
    """Poses and decisions of one recorded episode (Fig. 6.3, 6.4)."""

    poses: np.ndarray
    """(T + 1, 3) [x m, y m, theta rad]: the start pose, then the pose after every step."""
    decision_steps: np.ndarray
    """(D,) int64 index into ``poses`` where each decision (A1/TF action, or A0 step) began."""
    decision_winners: np.ndarray
    """(D,) int64 winner (stable GNG id) of the state each decision was taken in."""
    decision_actions: np.ndarray
    """(D,) int64 the action chosen (index i of A0, or of the A1/TF actions)."""
    hc_steps: np.ndarray
    """(D,) int64 index into ``poses`` where the HC step of each A1 action began (-1: none,
    cut off before HC, or not an A1 agent)."""

    def to_json(self) -> dict[str, Any]:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> EpisodeTrace:
        return cls(
            poses=np.asarray(d["poses"], dtype=np.float64).reshape(-1, 3),
            decision_steps=np.asarray(d["decision_steps"], dtype=np.int64),
            decision_winners=np.asarray(d["decision_winners"], dtype=np.int64),
            decision_actions=np.asarray(d["decision_actions"], dtype=np.int64),
            hc_steps=np.asarray(d["hc_steps"], dtype=np.int64),
        )


@contextlib.contextmanager
def staged_folder(folder: str | Path) -> Iterator[Path]:
    """A fresh ``FOLDER.tmp`` to write a checkpoint into; when the block ends without an
    error it replaces ``folder``, so a run stopped while saving keeps its previous one."""
    folder = Path(folder)
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    yield tmp
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)


class DecisionLog:
    """The decisions of one recorded episode (plumbing): ``add`` each as it starts, ``trace``
    at the end (None when the watch kept no trail)."""

    def __init__(self) -> None:
        self.starts: list[int] = []
        self.winners: list[int] = []
        self.actions: list[int] = []
        self.hc: list[int] = []

    def add(self, start: int, winner: int, action: int, hc_start: int = -1) -> None:
        """A decision that began at step ``start``; ``hc_start`` steps into it HC began."""
        self.starts.append(int(start))
        self.winners.append(int(winner))
        self.actions.append(int(action))
        self.hc.append(-1 if hc_start < 0 else int(start + hc_start))

    def trace(self, watch: GoalWatch) -> EpisodeTrace | None:
        if watch.trail is None:
            return None
        return EpisodeTrace(
            poses=np.array(watch.trail),
            decision_steps=np.array(self.starts, np.int64),
            decision_winners=np.array(self.winners, np.int64),
            decision_actions=np.array(self.actions, np.int64),
            hc_steps=np.array(self.hc, np.int64),
        )


@dataclass
class Episode:
    """One navigation episode's metrics (one formula each, ``EPISODE_DEFINITIONS``)."""

    steps: int
    decisions: int
    reward: float
    success: bool
    stalls: int
    trace: EpisodeTrace | None = None


EPISODE_DEFINITIONS = {
    "steps": "primitive steps of the episode (the goal step included; time-out: the limit)",
    "decisions": "actions the navigation learner chose: A1/TF actions, or A0 steps",
    "reward": "sum of the per-step rewards (0 goal, -6 stall, -1 otherwise; Sec. 6.1)",
    "success": "1 if the robot centre came within the goal radius before the time-out",
    "stalls": "primitive steps whose move was blocked (stall bit 1)",
}


# --------------------------------------------------------------------------------------------
# The goal test inside options (plumbing)
# --------------------------------------------------------------------------------------------


class GoalWatch:
    """The world as an option sees it, plus the navigation task after every primitive step.

    ``step`` forwards to the world, then charges the step's reward, records the pose (when
    recording) and sets ``cut`` when the goal is reached or ``budget`` steps are spent: the
    driver then closes the action's stepper (``cut_off``). Everything else (``poses``,
    ``ranges``, ``motor``, ...) is the world's.
    """

    def __init__(self, world: BatchWorld, task: NavTask, budget: int, record: bool) -> None:
        self._world = world
        self.n_robots = world.n_robots
        self.motor = world.motor
        self._gx, self._gy = task.goal
        self._radius = task.goal_radius
        r = task.rewards
        self._r = (float(r.goal), float(r.step), float(r.stall))
        self.budget = int(budget)
        self.n_steps = 0
        self.n_stalls = 0
        self.reached = False
        self.cut = False
        self.rewards: list[float] = []  # of the action in progress
        self.command: np.ndarray | None = None
        """The commands of the last step (``NavigationAgent.primitive_of`` names its A0 action)."""
        self.trail: list[np.ndarray] | None = [world.poses[0].copy()] if record else None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def step(self, commands: np.ndarray) -> Any:
        res = self._world.step(commands)
        self.command = commands
        self.n_steps += 1
        p = res.poses
        x, y = p[0, :2].tolist()
        reached = math.hypot(x - self._gx, y - self._gy) <= self._radius
        r_goal, r_step, r_stall = self._r
        if res.stall[0]:
            self.n_stalls += 1
            self.rewards.append(r_goal if reached else r_stall)
        else:
            self.rewards.append(r_goal if reached else r_step)
        if self.trail is not None:
            self.trail.append(p[0].copy())
        if reached:
            self.reached = True
        self.cut = reached or self.n_steps >= self.budget
        return res


def cut_off(steps: Generator[Any, None, Any], watch: GoalWatch) -> Generator[Any, None, Any]:
    """Forward a stepper until it returns (its value) or the watch says cut (None): then it
    is closed right after the step that reached the goal or spent the budget (**Decision,
    the goal cut-off**, module docstring)."""
    try:
        while True:
            res = next(steps)
            yield res
            if watch.cut:
                return None
    except StopIteration as stop:
        return stop.value
    finally:
        steps.close()


@dataclass
class Decision:
    """One decision of the navigation learner and what its action did (one SMDP step)."""

    state: tuple[int, ...]
    action: int
    next_state: tuple[int, ...]
    rewards: list[float]
    """The primitive steps' rewards (tau = len)."""
    reached: bool
    """The goal was reached during the action."""
    outcome: ActionOutcome | None
    """The A1/TF action's parts (None for A0, or when the action was cut off)."""
    progress: ActionProgress | None
    """Where a cut-off A1/TF action stood (its TF result, where HC began)."""

    @property
    def steps(self) -> int:
        return len(self.rewards)


@dataclass(frozen=True)
class RecordedDecision:
    """One decision of a recorded episode, rebuilt (``NavigationAgent.recorded_decisions``)."""

    state: tuple[int, ...]
    action: int
    rewards: list[float]
    next_state: tuple[int, ...] | None
    """None for the episode's last decision (cut by the goal or the time-out)."""
    reached: bool
    """The goal was reached during it (the last decision of a successful episode)."""


def decisions_to_json(decisions: Sequence[RecordedDecision]) -> dict[str, list[Any]]:
    """A recorded episode's decisions as JSON columns (``decisions_from_json`` reads them)."""
    return {
        "states": [list(d.state) for d in decisions],
        "actions": [int(d.action) for d in decisions],
        "rewards": [[float(r) for r in d.rewards] for d in decisions],
        "next_states": [None if d.next_state is None else list(d.next_state) for d in decisions],
        "reached": [bool(d.reached) for d in decisions],
    }


def decisions_from_json(doc: Mapping[str, Sequence[Any]]) -> list[RecordedDecision]:
    """The decisions ``decisions_to_json`` wrote, equal to the originals."""
    cols = ("states", "actions", "rewards", "next_states", "reached")
    n = len(doc["states"])
    if any(len(doc[c]) != n for c in cols):
        raise ValueError(f"recorded decisions: columns {cols} must have one entry each")
    return [
        RecordedDecision(
            tuple(int(v) for v in st),
            int(a),
            [float(r) for r in rs],
            None if s2 is None else tuple(int(v) for v in s2),
            bool(ok),
        )
        for st, a, rs, s2, ok in zip(*(doc[c] for c in cols))
    ]


# --------------------------------------------------------------------------------------------
# The agent (a thin stateful shell)
# --------------------------------------------------------------------------------------------


def agent_seeds(seed: int) -> dict[str, int]:
    """The seeds of an agent's parts, all derived from its one seed."""
    return {
        "world": learner_seed(seed, 0),
        "navigation": learner_seed(seed, 1),
        "tf": learner_seed(seed, 2),
        "hc": learner_seed(seed, 3),
    }


class NavigationAgent:
    """One navigation agent: a world, the frozen features, a navigation learner and (A1, TF)
    the options, learning together from the first episode.

    Args:
        grid: the map.
        task: start, goal, goal radius, time-out, position bins (``soda.sim.env.resolve_task``).
        features: the GNG (snapshotted) or its ``Percept``.
        condition: ``"A0"``, ``"A1"`` or ``"TF"``.
        seed: the agent's seed; the world's noise, the learners' draws follow from it alone.
        params, tf_params, hc_params: learners' parameters (thesis defaults).

    Attributes:
        clock: primitive steps taken over all episodes (the epsilon clock).
        episodes: episodes finished.
        world: the ``BatchWorld`` (one robot).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        task: NavTask,
        features: Percept | FeatureMap | HomeostaticGNG,
        condition: str,
        seed: int,
        params: NavParams | None = None,
        tf_params: TFParams | None = None,
        hc_params: HCParams | None = None,
    ) -> None:
        if condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
        self.condition = condition
        self.grid = grid
        self.task = task
        self.seed = int(seed)
        self.params = params if params is not None else NavParams()
        self.percept = as_percept(features)
        fm = self.percept.features
        self._units = (
            fm.weights,
            fm.unit_distances,
            fm.unit_segments,
            np.empty(fm.n_segments),
            np.zeros(1, np.int64),
        )
        seeds = agent_seeds(self.seed)
        self.world = BatchWorld(grid, 1, seeds["world"])
        check_fits_laser(fm.dim, self.world.laser.n_beams)
        self._vel = self.world.motor.velocities(A0)[:, None, :]  # (4, 1, 2) v m/s, w rad/s
        self.learner = SarsaLambda(len(A0), self.params.sarsa_params(), seed=seeds["navigation"])
        self._actions: HighLevelActions | None = None
        if condition != CONDITION_A0:
            self._actions = HighLevelActions(
                self.percept,
                HC_METHOD_OF[condition],
                tf_params,
                hc_params,
                seeds["tf"],
                seeds["hc"],
            )
        self.stats = ActionStats()
        self.current: ActionProgress | None = None
        """The A1/TF action in progress, or the last one (its option, TF result, HC start);
        None after a compiled episode."""
        self.clock = 0
        self.episodes = 0
        self._transitions: dict[tuple[Hashable, int, Hashable], int] = {}
        self.coding = StateCoding.of(task, grid)
        self._coding = self.coding.kernel_tuple()
        self._dense = _DenseTable(self)
        self._compiled: CompiledActions | None = None

    @property
    def actions(self) -> HighLevelActions | None:
        """The A1/TF actions and their options (None for A0), brought up to date with the
        compiled episodes first; the caller may change them."""
        if self._compiled is not None:
            self._compiled.to_python()
        return self._actions

    @property
    def tf(self) -> TFOptions | None:
        """The options TF_ij (A1, TF, A1-oracle), else None."""
        actions = self.actions
        return actions.tf if actions is not None else None

    @property
    def hc(self) -> HCOptions | None:
        """The learned options HC_k (A1), else None."""
        actions = self.actions
        return actions.hc if actions is not None else None

    # -- state --------------------------------------------------------------------------

    def state(self) -> tuple[int, ...]:
        """The current state tuple (see ``nav_state``)."""
        w = self.world
        return self.state_at(w.poses[0], bool(w.stall[0]), self.percept.winner(w.ranges[0]))

    def state_at(self, pose: Sequence[float], stall: bool, winner: int) -> tuple[int, ...]:
        """The state tuple of the robot at ``pose`` (x, y, theta) with this stall bit and
        winner: what ``state`` reads off the world, and what a recorded decision was taken
        in (``recorded_decisions``)."""
        return self.coding.state(pose, stall, winner)

    def recorded_decisions(self, trace: EpisodeTrace, success: bool) -> list[RecordedDecision]:
        """The decisions of a recorded episode of this agent's task as the learner saw them:
        each one's state, action, primitive rewards and next state, rebuilt from the trace.
        A step stalled exactly when its pose equals the one before (the simulator reverts a
        blocked move whole); the goal is reached at the last step of a ``success``ful
        episode only (the goal test ends it); the last decision's ``next_state`` is None
        (the goal or the time-out cut it)."""
        poses = np.asarray(trace.poses, np.float64)
        stalled = np.zeros(len(poses), bool)
        stalled[1:] = np.all(poses[1:] == poses[:-1], axis=1)
        starts = [int(v) for v in trace.decision_steps]
        winners = [int(v) for v in trace.decision_winners]
        last_step = len(poses) - 1
        out = []
        for k, s in enumerate(starts):
            stop = starts[k + 1] if k + 1 < len(starts) else last_step
            rewards = [
                step_reward(success and j == last_step, bool(stalled[j]), self.task)
                for j in range(s + 1, stop + 1)
            ]
            nxt = (
                self.state_at(poses[stop], bool(stalled[stop]), winners[k + 1])
                if k + 1 < len(starts)
                else None
            )
            state = self.state_at(poses[s], bool(stalled[s]), winners[k])
            reached = success and nxt is None
            out.append(
                RecordedDecision(state, int(trace.decision_actions[k]), rewards, nxt, reached)
            )
        return out

    @property
    def navigation_learner(self) -> SarsaLambda:
        """The navigation ``SarsaLambda``, brought up to date with the compiled episodes
        first; the caller may change it."""
        self._dense.to_python(stale=True)
        return self.learner

    def n_states(self) -> int:
        """Visited states in the navigation Q-table (Sec. 6.4: T-Maze 500-600, ACES 4000-5000)."""
        if self._dense.dirty:
            return int(self._dense.n_order[0])
        return self.learner.n_states()

    def transition_counts(self) -> dict[tuple[Hashable, int, Hashable], int]:
        """``{(s, a, s'): n}`` over every decision so far (Sec. 6.2)."""
        self._dense.to_python()
        return dict(self._transitions)

    def transition_entropy(self) -> float:
        return transition_entropy(self.transition_counts())

    # -- episodes -----------------------------------------------------------------------

    def run_episode(self, record: bool = False, *, reference: bool = False) -> Episode:
        """One episode from the start pose; learns. ``record`` keeps poses and decisions.

        A0, A1 and TF episodes run in one compiled call (``soda.learn.nav_kernels``);
        ``reference=True`` runs the readable Python stepper instead (``episode_steps``): the
        same result, slower. The oracle A1 always runs the stepper.
        """
        if not reference and self.condition in COMPILED_CONDITIONS:
            self.start_episode()
            if self.condition == CONDITION_A0:
                ep = self._a0_compiled(record)
            else:
                ep = self._options_compiled(record)
            self.episodes += 1
            return ep
        return drive(self.episode_steps(record))

    def episode_steps(self, record: bool = False) -> Generator[Any, None, Episode]:
        """One learning episode as a stepper: one primitive step per ``next()``, the
        ``Episode`` returned at the end (A0: the readable loop, ``a0_episode_reference``;
        A1, TF: the options' steppers). The compiled episodes of ``run_episode`` are pinned
        to these."""
        self._dense.to_python(stale=True)
        self.start_episode()
        if self.condition == CONDITION_A0:
            ep = yield from a0_episode_steps(self, record)
        else:
            ep = yield from self._options_episode_steps(record)
        self.episodes += 1
        return ep

    def start_episode(self) -> None:
        """Back to the start pose, traces cleared (the first half of ``run_episode``)."""
        self.world.reset(np.array([self.task.start]))
        self.learner.start_episode()

    def decide(self, state: tuple[int, ...] | None = None, *, greedy: bool = False) -> int:
        """The navigation learner's choice in ``state`` (default: the current one): epsilon-
        greedy at the agent's primitive-step clock, or greedy. Does not advance the clock."""
        sarsa = self.navigation_learner
        sarsa.steps = self.clock
        return sarsa.select(
            self.state() if state is None else state, greedy=greedy, advance_clock=False
        )

    def greedy_episode(self, record: bool = True) -> Episode:
        """One episode of the learned policy with nothing learned: from the start pose, the
        greedy decision (``decide(greedy=True)``) in every state, each action run with its
        options frozen (``act_steps(learn=False)``), until the goal or the time-out. The
        learners, the clock and the statistics are left as they were (only the world's noise
        counter moves on; an unseen state still gets its initial Q row)."""
        self.world.reset(np.array([self.task.start]))
        task = self.task
        watch = GoalWatch(self.world, task, task.max_steps, record)
        log = DecisionLog()
        total = 0.0
        while True:
            s = self.state()
            a = self.decide(s, greedy=True)
            start = watch.n_steps
            d = drive(self.act_steps(a, watch, learn=False, state=s))
            total += sum(d.rewards)
            log.add(start, s[-1], a, -1 if d.progress is None else d.progress.hc_start)
            if watch.reached or watch.n_steps >= task.max_steps:
                break
        trace = log.trace(watch)
        return Episode(watch.n_steps, len(log.starts), total, watch.reached, watch.n_stalls, trace)

    def act(
        self, a: int, *, learn: bool = False, budget: int | None = None, record: bool = False
    ) -> tuple[Decision, GoalWatch]:
        """Run action ``a`` (A1/TF action, or one A0 step) from the current state to its end
        or the goal, under ``budget`` primitive steps (default the task's time-out). The
        options learn only if ``learn``; the navigation learner never does here (the episode
        loop does that). Returns the decision and the watch (its ``trail`` if ``record``)."""
        watch = GoalWatch(self.world, self.task, budget or self.task.max_steps, record)
        return drive(self.act_steps(a, watch, learn=learn)), watch

    def act_steps(
        self,
        a: int,
        watch: GoalWatch,
        *,
        learn: bool = True,
        state: tuple[int, ...] | None = None,
    ) -> Generator[Any, None, Decision]:
        """``act`` as a stepper over a given watch (its ``rewards`` are reset first);
        ``state``: the current state when the caller already has it."""
        s = self.state() if state is None else state
        watch.rewards = []
        outcome = prog = None
        actions = self.actions
        if actions is None:
            yield watch.step(self._vel[a])
        else:
            prog = self.current = ActionProgress()
            outcome = yield from cut_off(actions.steps(watch, a, learn=learn, progress=prog), watch)
        s2 = self.state()
        if outcome is not None and learn:
            tf = outcome.tf
            end = tuple(self.world.poses[0, :2].tolist())
            tf_end = tuple(tf.end_pose[:2].tolist())
            hc = None if outcome.hc is None else (outcome.hc.feature, outcome.hc.final_winner)
            self.stats.add(int(s[-1]), a, int(s[1]), int(s2[-1]), end, tf_end, hc)
        elif learn:
            self.stats.end_episode()
        return Decision(s, int(a), s2, watch.rewards, watch.reached, outcome, prog)

    def primitive_steps(self, a: int, watch: GoalWatch) -> Generator[Any, None, None]:
        """One primitive action ``a`` of A0 over ``watch`` (its ``rewards`` reset first), whatever
        this agent's condition: what an A0 agent's decision does, for callers that act below
        the A1 actions (``a2``'s options over A0)."""
        watch.rewards = []
        yield watch.step(self._vel[a])

    def primitive_of(self, commands: np.ndarray) -> int:
        """The A0 action a step's ``commands`` (1, 2) stand for: ``argmax_i a_i . u`` over the
        primitive motor vectors ``a_i``, ``u`` the commands' motor vector (**Decision**: a TF
        option's corrected action ``a_i + c_tf a_k`` counts as its progress action ``a_i``)."""
        u = np.asarray(commands, np.float64).reshape(-1)[:2] / self._vel[:, 0, :].max(axis=0)
        return int(np.argmax(A0 @ u))

    def _options_episode_steps(self, record: bool) -> Generator[Any, None, Episode]:
        """An A1 or TF episode: decisions are options, each one SMDP step (eq. 2.9-2.10)."""
        sarsa, task = self.learner, self.task
        gamma = self.params.gamma
        watch = GoalWatch(self.world, task, task.max_steps, record)
        log = DecisionLog()
        s = self.state()
        a = self.decide(s)
        decisions = 0
        total = 0.0
        self.stats.end_episode()
        while True:
            start = watch.n_steps
            d = yield from self.act_steps(a, watch, learn=True, state=s)
            log.add(start, s[-1], a, -1 if d.progress is None else d.progress.hc_start)
            decisions += 1
            total += sum(d.rewards)
            rho, discount = smdp_return(d.rewards, gamma)
            self.clock += d.steps
            s2 = d.next_state
            key = (s, a, s2)
            self._transitions[key] = self._transitions.get(key, 0) + 1
            if watch.reached:
                sarsa.update(s, a, rho, s2, None)
                break
            if watch.n_steps >= task.max_steps:  # time-out: a truncation
                a2 = sarsa.select(s2, greedy=True, advance_clock=False)
                sarsa.update(s, a, rho, s2, a2, discount=discount)
                break
            a2 = self.decide(s2)
            sarsa.update(s, a, rho, s2, a2, discount=discount)
            s, a = s2, a2
        sarsa.steps = self.clock
        return Episode(
            watch.n_steps, decisions, total, watch.reached, watch.n_stalls, log.trace(watch)
        )

    def _options_compiled(self, record: bool) -> Episode:
        """An A1 or TF episode in one compiled call (``nav_kernels._options_episode``), the
        world reset; ``_options_episode_steps`` is its specification."""
        assert self._actions is not None
        compiled = self._compiled
        if compiled is None:
            compiled = self._compiled = CompiledActions(self._actions, self.world.motor)
        t = self.task
        n = t.max_steps + 1 if record else 0
        wv = np.zeros(WATCH_SIZE)
        log = np.full((max(n - 1, 0), 4), -1, np.int64)
        stats = np.empty((t.max_steps, 11))
        tf, hc = compiled.args(t.max_steps)
        nav = self._nav_args()
        per = compiled.percept_args()
        trail = np.zeros((n, 3))
        wd, task = self._world_args(), self._task_args()
        use_hc, window = compiled.use_hc, compiled.window
        n_dec = options_episode(nav, wd, task, per, tf, hc, use_hc, window, wv, trail, log, stats)
        self.clock = int(nav[8][0])
        self.learner.steps = self.clock
        self._dense.dirty = True
        compiled.dirty()
        self.current = None
        self.stats.end_episode()
        self.stats.add_rows(stats[:n_dec], compiled.use_hc)
        steps = int(wv[0])
        trace = None
        if record:
            trace = EpisodeTrace(
                poses=trail[: steps + 1].copy(),
                decision_steps=log[:n_dec, 0].copy(),
                decision_winners=log[:n_dec, 1].copy(),
                decision_actions=log[:n_dec, 2].copy(),
                hc_steps=log[:n_dec, 3].copy(),
            )
        return Episode(steps, int(n_dec), float(wv[6]), bool(wv[2]), int(wv[1]), trace)

    def _a0_compiled(self, record: bool) -> Episode:
        ag = self._a0_args(record)
        return self._a0_result(ag, *a0_episode(ag))

    def _a0_args(self, record: bool) -> tuple:
        """The compiled A0 episode's arguments (``_a0_first``), traces cleared (plumbing)."""
        n = self.task.max_steps + 1 if record else 0
        return (
            self._world_args(),
            self._vel,
            self._task_args(),
            self._nav_args(),
            np.zeros((n, 3)),
            np.full(n, -1, np.int64),
            np.full(n, -1, np.int64),
        )

    def _world_args(self) -> tuple:
        """The world's arrays as the compiled episodes take them (``step_batch``'s, less the
        commands)."""
        w = self.world
        return (
            w.poses,
            w.steps,
            w.robot_ids,
            w.seed,
            w.motor_noise,
            w.laser_noise,
            w._robot_args,
            w._laser_args,
            *w._grid_args,
            w._geo,
            w.ranges,
            w.stall,
        )

    def _task_args(self) -> tuple:
        """``(goal x, goal y, radius, max_steps, r_goal, r_step, r_stall)``."""
        t = self.task
        r = t.rewards
        return (
            float(t.goal[0]),
            float(t.goal[1]),
            float(t.goal_radius),
            float(t.max_steps),
            float(r.goal),
            float(r.step),
            float(r.stall),
        )

    def _nav_args(self) -> tuple:
        """The navigation learner as the compiled episodes take it, synced from the Python
        learner first if that is newer, traces cleared: ``(units, ids, coding, q, seen,
        order, n_order, rng, clock, learn, tk, tu, hm, sc, trans)``."""
        d = self._dense
        d.from_python()
        d.hm[:] = 0  # a truncated episode leaves traces; every episode starts without
        d.sc[0] = 1.0
        p = self.params
        return (
            self._units,
            self.percept.ids,
            self._coding,
            d.q,
            d.seen,
            d.order,
            d.n_order,
            self.learner._rng,
            np.array([self.clock], np.int64),
            (
                p.alpha,
                p.gamma,
                p.lambda_,
                p.epsilon0,
                p.epsilon_inf,
                float(p.half_life),
                p.trace_threshold,
            ),
            d.tk,
            d.tu,
            d.hm,
            d.sc,
            d.trans,
        )

    def _a0_result(
        self, ag: tuple, steps: int, total: float, success: bool, stalls: int
    ) -> Episode:
        """Book a finished compiled A0 episode (``ag`` from ``_a0_args``) into the agent."""
        d = self._dense
        self.clock = int(ag[3][8][0])
        self.learner.steps = self.clock
        d.dirty = True
        trace = None
        rec_p, rec_w, rec_a = ag[4:]
        if rec_p.shape[0] > 0:
            k = int(steps)
            trace = EpisodeTrace(
                poses=rec_p[: k + 1].copy(),
                decision_steps=np.arange(k, dtype=np.int64),
                decision_winners=rec_w[:k].copy(),
                decision_actions=rec_a[:k].copy(),
                hc_steps=np.full(k, -1, np.int64),
            )
        return Episode(int(steps), int(steps), float(total), bool(success), int(stalls), trace)

    # -- checkpoints (plumbing) ---------------------------------------------------------

    def save(self, folder: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
        """Write everything the agent learned and the counters it needs to go on exactly:
        ``navigation.{npz,json}`` (``SarsaLambda.save``), ``options/tf_I_J`` and ``options/hc_I``
        (each option's learner), ``agent.json`` (clock, episodes, world counters,
        transitions), and ``extra`` (file name -> JSON document, e.g. the caller's episode
        log). Written to ``FOLDER.tmp`` first, then moved into place, so a run stopped
        while saving keeps its previous checkpoint."""
        with staged_folder(folder) as tmp:
            self._write(tmp, extra)
        return Path(folder)

    def _write(self, tmp: Path, extra: Mapping[str, Any] | None) -> None:
        # Read-only syncs: a checkpoint changes nothing, so the compiled tables stay in use
        # (marked stale, the next episode rebuilt them all from Python: 0.35 s a checkpoint
        # for a TF agent at full scale, docs/benchmarks.md, "E6.2 at the thesis's size").
        (tmp / "options").mkdir()
        self._dense.to_python()
        self.learner.save(tmp / "navigation")
        if self._compiled is not None:
            self._compiled.to_python(stale=False)
        actions = self._actions
        tf = actions.tf if actions is not None else None
        hc = actions.hc if actions is not None else None
        opts: dict[str, int] = {}
        if tf is not None:
            for (i, j), opt in tf.items():
                opt.learner.save(tmp / "options" / f"tf_{i}_{j}")
                opts[f"tf_{i}_{j}"] = opt.episodes
        if hc is not None:
            for i, opt in hc.items():
                opt.learner.save(tmp / "options" / f"hc_{i}")
                opts[f"hc_{i}"] = opt.episodes
        doc = {
            "format": "soda-navigation-agent",
            "format_version": 1,
            "condition": self.condition,
            "seed": self.seed,
            "clock": self.clock,
            "episodes": self.episodes,
            "world_seed": int(self.world.seed),
            "world_steps": int(self.world.steps[0]),
            "options": opts,
            "transitions": [
                [list(s), int(a), list(s2), int(n)]
                for (s, a, s2), n in self.transition_counts().items()
            ],
            "action_stats": self.stats.to_json(),
        }
        (tmp / "agent.json").write_text(json.dumps(doc) + "\n")
        for name, extra_doc in (extra or {}).items():
            (tmp / name).write_text(json.dumps(extra_doc) + "\n")

    def restore(self, folder: str | Path) -> None:
        """Load what ``save`` wrote into this (freshly built, same-arguments) agent."""
        folder = Path(folder)
        doc = json.loads((folder / "agent.json").read_text())
        if doc.get("format") != "soda-navigation-agent" or doc.get("condition") != self.condition:
            raise ValueError(f"{folder}: not a checkpoint of a {self.condition} navigation agent")
        if doc["seed"] != self.seed:
            raise ValueError(f"{folder}: checkpoint of seed {doc['seed']}, agent has {self.seed}")
        self.learner = SarsaLambda.load(folder / "navigation")
        self.clock = int(doc["clock"])
        self.episodes = int(doc["episodes"])
        self.world.seed = int(doc["world_seed"])
        self.world.steps[0] = int(doc["world_steps"])
        self._load_options(folder, doc)
        if "action_stats" in doc:
            self.stats = ActionStats.from_json(doc["action_stats"])
        self._transitions = {
            (tuple(s), int(a), tuple(s2)): int(n) for s, a, s2, n in doc["transitions"]
        }
        self._dense = _DenseTable(self)

    def restore_options(self, folder: str | Path) -> int:
        """Load only the learned options (TF_ij, HC_k) of a checkpoint ``save`` wrote, e.g.
        a navigation run's agent, into this agent (the navigation learner and the counters
        stay as they are); the options must be over the same features. Returns how many
        options were loaded. A TF agent takes the TF options of an A1 checkpoint too (its
        HC options are skipped)."""
        folder = Path(folder)
        try:
            doc = json.loads((folder / "agent.json").read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"{folder}: not an agent checkpoint ({exc})") from None
        if doc.get("format") != "soda-navigation-agent" or self.tf is None:
            raise ValueError(
                f"{folder}: not a checkpoint of options an {self.condition} agent can use"
            )
        return self._load_options(folder, doc)

    def _load_options(self, folder: Path, doc: Mapping[str, Any]) -> int:
        loaded = 0
        for name, episodes in doc["options"].items():
            kind, *key = name.split("_")
            if kind == "tf":
                assert self.tf is not None
                opt = self.tf.option(int(key[0]), int(key[1]))
            elif self.hc is not None:
                opt = self.hc.option(int(key[0]))
            else:
                continue
            opt.learner = SarsaLambda.load(folder / "options" / name)
            opt.episodes = int(episodes)
            loaded += 1
        return loaded


def a0_episode_reference(agent: NavigationAgent, record: bool = False) -> Episode:
    """``a0_episode_steps`` run to its end (the world must have been reset)."""
    return drive(a0_episode_steps(agent, record))


def a0_episode_steps(agent: NavigationAgent, record: bool = False) -> Generator[Any, None, Episode]:
    """One A0 episode, written plainly over ``SarsaLambda`` (the specification of
    ``_a0_episode``; the world must have been reset), one primitive step per ``next()``.
    Per primitive step::

        apply a_t; r = reward(goal, stall); s' = state; count (s, a, s')
        goal:      Q(s,a) += alpha e delta with target r; end
        time-out:  a' = greedy(s'); target r + gamma Q(s',a'); end   (truncation)
        else:      a' = eps-greedy(s'); target r + gamma Q(s',a'); s, a = s', a'
    """
    agent._dense.to_python(stale=True)
    sarsa, task, world = agent.learner, agent.task, agent.world
    counts = agent._transitions
    sarsa.steps = agent.clock
    s = agent.state()
    a = sarsa.select(s)
    poses = [world.poses[0].copy()] if record else None
    winners, actions = [s[-1]], [a]
    total, stalls, success, t = 0.0, 0, False, 0
    for t in range(1, task.max_steps + 1):
        yield world.step(agent._vel[a])
        reached = bool(
            math.hypot(world.poses[0, 0] - task.goal[0], world.poses[0, 1] - task.goal[1])
            <= task.goal_radius
        )
        stall = bool(world.stall[0])
        r = step_reward(reached, stall, task)
        total += r
        stalls += stall
        s2 = agent.state()
        counts[(s, a, s2)] = counts.get((s, a, s2), 0) + 1
        if poses is not None:
            poses.append(world.poses[0].copy())
        if reached:
            sarsa.update(s, a, r, s2, None)
            success = True
            break
        if t == task.max_steps:
            a2 = sarsa.select(s2, greedy=True, advance_clock=False)
            sarsa.update(s, a, r, s2, a2)
            break
        a2 = sarsa.select(s2)
        sarsa.update(s, a, r, s2, a2)
        winners.append(s2[-1])
        actions.append(a2)
        s, a = s2, a2
    agent.clock = sarsa.steps
    trace = None
    if poses is not None:
        trace = EpisodeTrace(
            poses=np.array(poses),
            decision_steps=np.arange(t, dtype=np.int64),
            decision_winners=np.array(winners[:t], np.int64),
            decision_actions=np.array(actions[:t], np.int64),
            hc_steps=np.full(t, -1, np.int64),
        )
    return Episode(t, t, total, success, stalls, trace)


class _DenseTable:
    """The navigation table and transition counts in the compiled kernels' form (plumbing).

    Row ``code`` of ``q`` (n_codes, 4) is the state with that dense code (``_state_code``);
    ``seen`` and ``order`` replay the ``SarsaLambda``'s rows in order of first visit, so
    ``to_python`` / ``from_python`` convert exactly to and from the agent's ``learner`` and
    ``_transitions`` (they use ``SarsaLambda``'s storage, which the equivalence tests pin).
    ``dirty``: the dense copy is newer; ``stale``: older.
    """

    def __init__(self, agent: NavigationAgent) -> None:
        self.agent = agent
        _, _, _, nbx, nby = agent._coding
        self.n_units = int(agent.percept.features.n_units)
        self.n_codes = 2 * N_COMPASS * nbx * nby * self.n_units
        n_a = agent.learner.n_actions
        self.q = np.full((self.n_codes, n_a), agent.params.q_init)
        self.seen = np.zeros(self.n_codes, np.bool_)
        self.order = np.zeros(self.n_codes, np.int64)
        self.n_order = np.zeros(1, np.int64)
        self.tk = np.zeros(self.n_codes * n_a + 1, np.int64)
        self.tu = np.zeros(self.n_codes * n_a + 1)
        self.hm = np.zeros(2, np.int64)
        self.sc = np.ones(1)
        self.trans = NumbaDict.empty(key_type=types.int64, value_type=types.int64)
        self._row = {int(u): k for k, u in enumerate(agent.percept.ids.tolist())}
        self.dirty = False
        self.stale = True
        self.from_python()

    def encode(self, state: tuple[int, ...]) -> int:
        _, _, _, nbx, nby = self.agent._coding
        stall, c = state[0], state[1]
        bx, by = (state[2], state[3]) if len(state) == 5 else (0, 0)
        return (((stall * N_COMPASS + c) * nbx + bx) * nby + by) * self.n_units + self._row[
            state[-1]
        ]

    def decode(self, code: int) -> tuple[int, ...]:
        _, _, bin_m, nbx, nby = self.agent._coding
        code, wrow = divmod(int(code), self.n_units)
        code, by = divmod(code, nby)
        code, bx = divmod(code, nbx)
        stall, c = divmod(code, N_COMPASS)
        winner = int(self.agent.percept.ids[wrow])
        return nav_state(stall, c, winner, (bx, by) if bin_m > 0 else None)

    def from_python(self) -> None:
        """Rebuild from the agent's learner and transitions if they are newer."""
        if not self.stale:
            return
        sarsa = self.agent.learner
        self.q[:] = sarsa.params.q_init
        self.seen[:] = False
        self.n_order[0] = 0
        for state, row in sarsa._index.items():
            code = self.encode(state)  # type: ignore[arg-type]
            self.q[code] = sarsa._q[row]
            self.seen[code] = True
            self.order[self.n_order[0]] = code
            self.n_order[0] += 1
        self.hm[:] = 0
        self.sc[0] = 1.0
        self.set_transitions(self.agent._transitions)
        self.stale = False

    def to_python(self, *, stale: bool = False) -> None:
        """Bring the agent's learner and transitions up to this copy if it is newer;
        ``stale``: the caller may change them, so rebuild from them before the next kernel."""
        if self.dirty:
            agent = self.agent
            sarsa = agent.learner
            for code in self.order[: self.n_order[0]].tolist():
                state = self.decode(code)
                row = sarsa._index.get(state)
                if row is None:
                    row = sarsa._add_row(state)
                sarsa._q[row] = self.q[code]
            sarsa.steps = agent.clock
            agent._transitions = self.transitions()
            self.dirty = False
        if stale:
            self.stale = True

    def transitions(self) -> dict[tuple[Hashable, int, Hashable], int]:
        n_a = self.q.shape[1]
        out = {}
        for key, n in self.trans.items():
            sa, c2 = divmod(int(key), self.n_codes)
            c, a = divmod(sa, n_a)
            out[(self.decode(c), a, self.decode(c2))] = int(n)
        return out

    def set_transitions(self, counts: Mapping[tuple[Any, int, Any], int]) -> None:
        n_a = self.q.shape[1]
        self.trans.clear()
        for (s, a, s2), n in counts.items():
            self.trans[(self.encode(s) * n_a + int(a)) * self.n_codes + self.encode(s2)] = int(n)


@dataclass
class EpisodeLog:
    """Per-episode metrics of a run as columns (what experiments store); see
    ``EPISODE_DEFINITIONS``."""

    steps: list[int] = field(default_factory=list)
    decisions: list[int] = field(default_factory=list)
    reward: list[float] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    stalls: list[int] = field(default_factory=list)

    def append(self, ep: Episode) -> None:
        self.steps.append(ep.steps)
        self.decisions.append(ep.decisions)
        self.reward.append(ep.reward)
        self.success.append(ep.success)
        self.stalls.append(ep.stalls)

    def __len__(self) -> int:
        return len(self.steps)

    def to_json(self) -> dict[str, list[Any]]:
        return {
            "steps": [int(v) for v in self.steps],
            "decisions": [int(v) for v in self.decisions],
            "reward": [float(v) for v in self.reward],
            "success": [bool(v) for v in self.success],
            "stalls": [int(v) for v in self.stalls],
        }

    @classmethod
    def from_json(cls, d: Mapping[str, list[Any]]) -> EpisodeLog:
        return cls(
            list(d["steps"]),
            list(d["decisions"]),
            list(d["reward"]),
            list(d["success"]),
            list(d["stalls"]),
        )
