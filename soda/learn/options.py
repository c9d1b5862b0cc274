"""What every TF and HC option shares: the per-step percept and the record of a run.

An option (Sec. 2.1.2) is ``<I, beta, R, A, pi>``: an initiation set, a termination function,
a pseudo-reward, an action set and a policy. SODA's options live inside one perceptual
neighbourhood (Sec. 3.2-3.4) and run primitive steps of 0.1 s against the simulator; after
every step ``t`` they need, from the scan ``y_t`` alone,

    winner(y_t)      = argmax_k f_k(y_t)                   initiation / TF termination (3.4-3.5)
    Top^n(y_t)       = <i_1, ..., i_n>                     the option's tabular state (Sec. 3.2)
    f_j(y_t)         = exp(-||w_j - y_t||^2 / sigma^2)     its pseudo-reward / k-Markov test (3.1)

``Percept`` answers all three with one compiled call over the prototypes of a frozen
``FeatureMap`` (the GNG does not learn while options train, Sec. 5.1-5.2): Top-n by squared
distance (same order and tie-break as ``features.top_n``; ``features.top_n_near`` visits
only the units the triangle inequality cannot rule out, and a scan equal to the last one
is answered from a memo), the winner as its first entry, and ``f_j`` of the option's own
feature only. Computing every ``f_k`` is never needed; the far
units' ``exp`` would underflow to 0 in 180-D anyway, but ``f_j`` is evaluated exactly.

``OptionResult`` is what one run of an option did (steps, poses, the feature trace,
pseudo-rewards, winners, why it stopped); ``trajectory_following`` and ``hill_climbing``
produce it, experiments and the lab read it.

**One option engine.** Every option and climber (TF_ij, the open-loop macro, HC_i, the
sampling and the linear-model climbers) is written once, as a *stepper*: a generator that
takes one primitive step per ``next()``, yields that step's ``StepResult`` and returns its
``OptionResult`` when it ends (``OptionSteps``). Whoever drives it decides how far to go:
``drive`` runs it to the end (the options' ``run``), the navigation agent stops it at the
goal (``close()`` at a yield: the step was taken, the option's learner makes no backup for
it), the lab runs a granted number of steps between two requests. A yield comes right after
``world.step`` and before the option looks at the new scan, so a stepper closed there has
done exactly what an option interrupted inside ``world.step`` would have done.

Stepping (plumbing): options call ``world.step(velocities)`` with the velocities of their
motor vectors computed once, ``MotorBasis.velocities(u)``, which is exactly what
``world.step_motor(u[None])`` does on every call; it saves the multiplication per step.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Generator, Hashable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np
from numba import njit

from soda.learn.features import FeatureMap, drift, top_n_near
from soda.learn.gng import HomeostaticGNG, sqdist
from soda.sim.world import BatchWorld

# Kinds of run (``OptionResult.kind``).
KIND_TF = "TF"
"""A learned trajectory-following option TF_ij (Sec. 3.3)."""
KIND_TF_MACRO = "TF_macro"
"""The open-loop TF macro: repeat a_i until the winner changes (Table 3.1, top)."""
KIND_HC = "HC"
"""A learned hill-climbing option HC_i (Sec. 3.4.2)."""
KIND_HC_SAMPLING = "HC_sampling"
"""Hill climbing by sampling the feature-action deltas (Table 3.2, eq. 3.8-3.9)."""
KIND_HC_MODEL = "HC_model"
"""Hill climbing on deltas predicted by the hand-coded linear model (Sec. 5.2.1)."""

# Termination causes (``OptionResult.cause``).
CAUSE_WINNER_CHANGED = "winner_changed"
"""TF: the winner is no longer the option's feature j (eq. 3.5)."""
CAUSE_K_MARKOV = "k_markov"
"""HC (learned, model): the k-Markov test fired: the window mean of delta f_i over the last
c_w steps < c_stop (net progress by default, |delta f_i| for eq. 3.12 as printed)."""
CAUSE_LEFT_NEIGHBOURHOOD = "left_neighbourhood"
"""HC with ``HCParams.end_on_exit``: the winner is no longer i (a variant, not the thesis's)."""
CAUSE_NO_IMPROVEMENT = "no_improvement"
"""HC sampling: every sampled delta G_ij <= 0 (eq. 3.9, as the text states it)."""
CAUSE_TIMEOUT = "timeout"
"""Safety cap on primitive steps reached (not in the thesis; see each option's params)."""
CAUSE_STALL_LIMIT = "stall_limit"
"""TF: this many consecutive stalled steps (pushing a wall; not in the thesis)."""
CAUSE_NOT_INITIATED = "not_initiated"
"""The start scan's winner is not the option's feature: the option did not run (0 steps)."""

TERMINAL_CAUSES = frozenset(
    {
        CAUSE_WINNER_CHANGED,
        CAUSE_K_MARKOV,
        CAUSE_NO_IMPROVEMENT,
        CAUSE_STALL_LIMIT,
        CAUSE_LEFT_NEIGHBOURHOOD,
    }
)
"""Causes that are the option's termination (its learner sees a terminal step); a timeout
is a truncation (the learner bootstraps from the last state)."""


@dataclass(eq=False)
class OptionResult:
    """What one run of an option (or of a baseline controller) did.

    Arrays over time index the scans ``y_0`` (the start scan) ... ``y_T`` with
    ``T = steps``; arrays over steps index the primitive steps ``1 .. T``.
    """

    kind: str
    """``KIND_*``: TF, TF_macro, HC, HC_sampling, HC_model."""
    feature: int
    """Stable GNG id of the option's feature: j of TF_ij, i of HC_i."""
    action: int | None
    """TF: index i of the progress action a_i in A0 (0 fwd, 1 back, 2 left, 3 right);
    None for HC."""
    steps: int
    """Primitive steps taken, T (for HC_sampling every sampling and undo step counts)."""
    cause: str
    """Why it stopped (``CAUSE_*``)."""
    start_pose: np.ndarray
    """(3,) [x m, y m, theta rad] before the first step."""
    end_pose: np.ndarray
    """(3,) pose after the last step."""
    trace: np.ndarray
    """(T + 1,) f_feature(y_t), eq. 3.1 (dimensionless, in [0, 1])."""
    winners: np.ndarray
    """(T + 1,) int64 winner id of y_t."""
    rewards: np.ndarray
    """(T,) the option's pseudo-reward for each step: TF eq. 3.6, HC eq. 3.15 (for the
    baselines: what the learned option would have received along the same path)."""
    actions: np.ndarray
    """(T,) int64 index of the motor vector applied at each step in the run's action set
    (TF: ``TrajectoryFollowing.actions``; HC and baselines: A0)."""
    stalls: np.ndarray
    """(T,) bool stall bit of each step (the navigation reward of Ch. 6 charges -6 per stall)."""
    poses: np.ndarray | None = None
    """(T + 1, 3) pose after each step (row 0 the start) when recorded, else None."""
    learned: bool = False
    """Whether the option's learner was updated during this run."""
    sampling_steps: int = 0
    """HC_sampling: steps spent trying actions and undoing them (the rest are moves)."""
    info: dict[str, float] = field(default_factory=dict)
    """Free-form extras (e.g. epsilon at the start of a learned run)."""

    @property
    def final_activation(self) -> float:
        """f_feature of the last scan, ``trace[-1]``."""
        return float(self.trace[-1])

    @property
    def max_activation(self) -> float:
        """Largest f_feature seen during the run (Fig. 5.5, bottom: "maximum feature value")."""
        return float(self.trace.max())

    @property
    def final_winner(self) -> int:
        """The winner when the option ended (an A1 action hill-climbs on it next)."""
        return int(self.winners[-1])

    @property
    def terminated(self) -> bool:
        """True if the option's own termination fired (not a timeout)."""
        return self.cause in TERMINAL_CAUSES

    @property
    def pseudo_return(self) -> float:
        """Undiscounted sum of the pseudo-rewards."""
        return float(self.rewards.sum())

    @property
    def path_length_m(self) -> float:
        """Distance travelled by the robot's centre, metres (needs recorded poses)."""
        if self.poses is None:
            raise ValueError("poses were not recorded (run with record_poses=True)")
        return float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())


OptionSteps = Generator[Any, None, OptionResult]
"""A resumable run of an option: yields each primitive step's ``StepResult``, returns the
``OptionResult`` (see the module docstring)."""


def drive(steps: Generator[Any, None, Any]) -> Any:
    """Run a stepper to its end and return what it returns."""
    try:
        while True:
            next(steps)
    except StopIteration as stop:
        return stop.value


def run_to_end(stepper: Callable[..., OptionSteps]) -> Callable[..., OptionResult]:
    """The function that runs ``stepper(...)`` to its end (``drive``), same arguments."""

    @functools.wraps(stepper)
    def run(*args: Any, **kwargs: Any) -> OptionResult:
        return drive(stepper(*args, **kwargs))

    run.__name__ = run.__qualname__ = stepper.__name__.removesuffix("_steps")
    run.__doc__ = f"``{stepper.__name__}`` run to its end (same arguments).\n\n{stepper.__doc__}"
    return run


# --------------------------------------------------------------------------------------------
# The per-step percept
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def observe(
    W: np.ndarray,
    ids: np.ndarray,
    near: tuple[
        np.ndarray,
        np.ndarray,
        tuple[np.ndarray, float],
        np.ndarray,
        np.ndarray,
        tuple[np.ndarray, np.ndarray],
    ],
    y: np.ndarray,
    jrow: int,
    inv_sigma2: float,
    top_ids: np.ndarray,
    memo_y: np.ndarray,
    memo_rows: np.ndarray,
    memo: np.ndarray,
) -> float:
    """Top-n ids of ``y`` into ``top_ids`` (n = its length) and ``f`` of row ``jrow``.

    ``top_ids[0]`` is the winner. Top-n is ``features.top_n_near``'s (exactly
    ``top_n_indices``'), seeded with the last scan's Top-n, with ``near = (D, order, seg,
    sy, dist, bounds)`` its pruning data and buffers (``Percept.near``; ``dist`` holds the
    memo's distances; ``bounds`` its drift bounds, which move from ``memo_y``, the scan of
    the last search, to ``y``). The memo (``memo_y`` the last scan, ``memo_rows`` its
    Top-``memo[0]`` rows) answers a scan equal to the last one, component for component,
    without a search (an option's start reads the scan its decision read). A search goes
    as deep as the memo already is, so a winner asked for before a Top-3 of the same scan
    (a decision's state, then its option's start) costs one search, not two.
    """
    n = top_ids.shape[0]
    depth = memo[0]
    hit = depth >= n
    if hit:
        for b in range(y.shape[0]):
            if y[b] != memo_y[b]:
                hit = False
                break
    if not hit:
        D, order, seg, sy, dist, bounds = near
        m = max(n, depth)
        moved = drift(y, memo_y)
        top_n_near(
            W, ids, D, order, seg, y, m, max(depth, 1), memo_rows[:m], sy, dist, bounds, moved
        )
        memo[0] = m
        for b in range(y.shape[0]):  # (a slice assignment here took 85 ns, this loop 18)
            memo_y[b] = y[b]
    for k in range(n):
        top_ids[k] = ids[memo_rows[k]]
    dist = near[4]
    for k in range(memo[0]):  # f of a Top-n unit: its distance is known, to the bit
        if memo_rows[k] == jrow:
            return math.exp(-dist[k] * inv_sigma2)
    return math.exp(-sqdist(W[jrow], y) * inv_sigma2)


@njit(cache=True)
def activation_of(w: np.ndarray, y: np.ndarray, inv_sigma2: float) -> float:
    """Eq. 3.1 for one prototype ``w`` (dim,) and one input ``y`` (dim,)."""
    return math.exp(-sqdist(w, y) * inv_sigma2)


class Percept:
    """Winner, Top-n and one feature's activation of a scan, over a frozen feature map.

    Args:
        features: a ``FeatureMap`` snapshot, or a GNG (snapshotted now; later training of the
            GNG is not seen, which is what options need: Sec. 5.1-5.2 train them on a fixed
            feature set).
    """

    def __init__(self, features: FeatureMap | HomeostaticGNG) -> None:
        fm = features if isinstance(features, FeatureMap) else FeatureMap.from_gng(features)
        if not (np.isfinite(fm.sigma) and fm.sigma > 0):
            raise ValueError(f"the feature map's sigma is {fm.sigma}: options need eq. 3.1")
        self.features = fm
        self.W = fm.weights
        self.ids = fm.ids
        self.inv_sigma2 = 1.0 / (fm.sigma * fm.sigma)
        self._row = {int(u): k for k, u in enumerate(fm.ids.tolist())}
        self._bufs: dict[int, np.ndarray] = {}
        self.near = (
            fm.unit_distances,
            fm.unit_order,
            fm.unit_segments,
            np.empty(fm.n_segments),
            np.empty(fm.n_units),
            (np.full(fm.n_units, -np.inf), np.zeros(1)),
        )
        """``observe``'s ``near``: ``top_n_near``'s pruning data, its segment buffer, the
        memo's distances and the drift bounds."""
        self._memo_y = np.full(fm.dim, np.nan)  # NaN equals nothing: the first scan misses
        self._memo_rows = np.zeros(fm.n_units, np.int64)
        self._memo = np.zeros(1, np.int64)  # the memo's depth; 0: none yet

    def row(self, unit_id: int) -> int:
        """Row of a unit id in the weights (KeyError naming the id if absent)."""
        try:
            return self._row[int(unit_id)]
        except KeyError:
            raise KeyError(f"no unit with id {unit_id} in the feature map") from None

    def buffer(self, n: int) -> np.ndarray:
        """A reusable (min(n, units),) int64 buffer for ``observe`` (plumbing)."""
        buf = self._bufs.get(n)
        if buf is None:
            buf = np.empty(min(n, self.features.n_units), np.int64)
            self._bufs[n] = buf
        return buf

    def __call__(self, y: np.ndarray, n: int, jrow: int) -> tuple[tuple[int, ...], float]:
        """(Top^n(y) as a tuple of ids, f of row ``jrow``). The winner is the first id."""
        buf = self._bufs.get(n)
        if buf is None:
            buf = self.buffer(n)
        f = observe(
            self.W,
            self.ids,
            self.near,
            y,
            jrow,
            self.inv_sigma2,
            buf,
            self._memo_y,
            self._memo_rows,
            self._memo,
        )
        return tuple(buf.tolist()), f

    def winner(self, y: np.ndarray) -> int:
        """Id of the winner of ``y``."""
        return self(y, 1, 0)[0][0]


class MotorCommands:
    """An option's motor vectors (n, 2) as commands (n, 1, 2) of (v m/s, w rad/s) for a
    world's motor basis, computed once per basis (plumbing: an option runs many times)."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions
        self._motor: Any = None
        self._vel = np.empty((0, 1, 2))

    def __call__(self, motor: Any) -> np.ndarray:
        if motor is not self._motor:
            self._vel = motor.velocities(self.actions)[:, None, :]
            self._motor = motor
        return self._vel


def as_percept(features: Percept | FeatureMap | HomeostaticGNG) -> Percept:
    """``features`` itself if already a ``Percept``, else a new one over it."""
    return features if isinstance(features, Percept) else Percept(features)


def check_single_robot(world: BatchWorld) -> None:
    """Options drive one robot (plumbing)."""
    if world.n_robots != 1:
        raise ValueError(f"options run on a world with one robot, got {world.n_robots}")


def learner_seed(seed: int, *keys: int) -> int:
    """A learner's seed from the collection's seed and its key, e.g. (seed, i, j) for TF_ij."""
    return int(np.random.SeedSequence([int(seed), *map(int, keys)]).generate_state(1)[0])


KeyT = TypeVar("KeyT", bound=Hashable)
OptionT = TypeVar("OptionT")


class OptionCollection(Generic[KeyT, OptionT]):
    """A family of options over one frozen feature set (``TFOptions``: TF_ij keyed by
    ``(i, j)``; ``HCOptions``: HC_i keyed by ``i``), each option created the first time it is
    asked for (``_make``, with the learner seed ``learner_seed(seed, *key)``), and iterated
    in that order.

    Args:
        features: the frozen features, shared by every option.
        params: the options' parameters, shared by every option.
        seed: the collection's seed.
        a0: the primitive actions.
    """

    def __init__(
        self,
        features: Percept | FeatureMap | HomeostaticGNG,
        params: Any,
        seed: int,
        a0: np.ndarray,
    ) -> None:
        self.percept = as_percept(features)
        self.params = params
        self.seed = int(seed)
        self.a0 = np.asarray(a0, dtype=np.float64)
        self._options: dict[KeyT, OptionT] = {}

    def _make(self, key: KeyT, seed: int) -> OptionT:
        """The option of ``key``, new, with learner seed ``seed``."""
        raise NotImplementedError

    def _get(self, key: KeyT) -> OptionT:
        opt = self._options.get(key)
        if opt is None:
            keys = key if isinstance(key, tuple) else (key,)
            opt = self._options[key] = self._make(key, learner_seed(self.seed, *keys))
        return opt

    def __len__(self) -> int:
        return len(self._options)

    def __iter__(self) -> Iterator[KeyT]:
        return iter(self._options)

    def __contains__(self, key: object) -> bool:
        return key in self._options

    def items(self) -> Iterator[tuple[KeyT, OptionT]]:
        return iter(self._options.items())
