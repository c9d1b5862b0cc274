"""Hill-climbing options HC_i and the two hand-coded climbers (Sec. 3.4, 5.2; Table 3.2).

Learned option HC_i (Sec. 3.4.2, Table 3.3), Sarsa(lambda) over ``Top^4(y)`` and A0:

    initiation   I_i = { y : argmax_j f_j(y) = i }                                    (3.14)
    termination  beta_i = 1 iff (f_i(y_t) - f_i(y_{t-c_w})) / c_w < c_stop   (net progress)
                 i.e. (1 / c_w) sum_{k=0}^{c_w - 1} Delta^{t-k} f_i < c_stop, with
                 Delta^t f_i = f_i(y_t) - f_i(y_{t-1})                                (3.13)
    pseudo-reward R_i = c_R1 Delta f_i - c_R2 if not terminal, f_i(y) if terminal     (3.15)
    actions      A_i = A0                                                             (3.16)

**Decision (the k-Markov stop, 2026-12-16; spec section 5).** Eq. 3.12 prints ``|Delta f|``
inside the window mean; the text it formalises (Sec. 3.4.1) asks for a test that the greedy
policy "hovers near the true local maximum ... with little net increase", and Sec. 5.2.3
speaks of the "average change ... near zero": net progress. Measured here, the |Delta f|
reading stops almost anywhere in a broad basin (one primitive step changes f by about
0.006: 62 % of climbs stopped after exactly c_w steps, having gained +0.003) or never near a
maximum (hovering keeps |Delta f| up); the thesis's own step budgets (about 26 primitive
steps per A1 action, Fig. 6.5-6.7) fit only the net-progress reading. So the default is the
signed window mean (``HCParams.stop = "signed"``); eq. 3.12 as printed is ``stop = "abs"``
(``--hc-stop abs``), named in every results file. (Table 3.3 is no evidence either way: the
seed text lost its absolute-value bars.)

**Decision (stalls, our departure):** a stalled step never satisfies the stop test. A robot
pushing on a wall does not move (spec section 1), its scan is frozen up to the laser noise
and every delta is about 0, which is not a local maximum of f_i.

**Decision:** HC_i ends only by the k-Markov test (or the safety cap), not when ``y`` leaves
I_i: it climbs f_i wherever that leads, as Table 3.3 defines it. ``HCParams.end_on_exit``
is the named variant that also ends it when the winner is no longer i (terminal reward
``f_i(y)``, low there, so the option learns to stay), measured against the thesis-literal
one in ``docs/reproduction.md``. Eq. 3.12 writes the test as ``ceil(c_stop - mean)``, which
is 1 exactly when the mean is below ``c_stop``. **Decision:** the window needs ``c_w``
deltas, so the option takes at least ``c_w`` steps. Sarsa (Sec. 5.2.2): ``alpha 0.1,
gamma 0.997, lambda 0.9``, no epsilon, every Q initialised "optimistically" to 1.0. Options
``c_stop = 0.005, c_w = 10, c_R1 = 10, c_R2 = 0.001``; Top-3/4/5 are compared in Ch. 5.

Scale notes (eq. 3.1 features, measured on a 32-unit T-Maze GNG, sigma = 14.8 m; kept at the
thesis's values, not recalibrated): one primitive step changes the winner's ``f`` by a median
0.006 (drive) to 0.013 (turn), laser noise alone by 0.0006 (95 %: 0.002), so ``c_stop`` sits
between noise and motion. Hovering by alternating steps at a maximum can keep the mean above
``c_stop``; the model climber then runs to its cap in a few percent of runs. ``Q = 1`` bounds
the terminal reward ``f <= 1`` but not the shaped return, which telescopes to about
``c_R1 (f_T - f_0) + f_T`` (measured: 1.3 on average, up to 7), so low states start below
their value: optimism only against termination.

Hand-coded climbers, both greedy in the feature-action delta (Table 3.2)

    G_ij(t) = f_i(y_{t+1}) - f_i(y_t) given u_t = a_j,        w = argmax_j G_ij      (3.8)

- **sampling** (Sec. 3.4.1): at each point apply every a_j, record ``G_ij``, undo it with
  ``-a_j``; move by the best; stop when every ``G_ij <= 0`` (the text's rule; eq. 3.9 as
  printed, "1 iff max G > 0", has the inequality reversed). The reverse of the last move is
  not sampled: its delta is cached as minus the move's observed delta, so each move up the
  hill costs ``2|A0| - 2`` sampling steps plus the move itself (the first point samples all
  ``2|A0|``). ``G`` is the change from the scan just before the sampled step (after the
  previous undo); undo through a noisy motor is not exact, as in the thesis's setting.
  A try blocked by a wall (stall: the robot did not move) is not undone, since undoing it
  would move the robot away, and its action is not chosen. Every sampling and undo step
  is a primitive step and counts.
- **linear predictive model** (Sec. 5.2.1, eq. 5.1-5.8): ``y_hat - y = A_a y + b_a`` per
  action (``LinearActionModel``), ``G_ij = f_i(y_hat_j) - f_i(y)`` (3.11); stop by the
  k-Markov rule like the learned option, the same reading (``HCParams.stop``) and the same
  stall rule (Sec. 3.4.1: approximate models may never see all-negative deltas).

Safety caps (not in the thesis; truncations, cause "timeout"): ``max_steps`` primitive steps
(2000) for the learned option and the model, ``max_steps_sampling`` (14000 = 7 x 2000: the
sampler spends ``2|A0| - 1 = 7`` steps per move) for sampling, checked before each
sampling round, so a round in progress completes (at most 8 steps over).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from soda.learn.features import FeatureMap
from soda.learn.gng import HomeostaticGNG, sqdist
from soda.learn.options import (
    CAUSE_K_MARKOV,
    CAUSE_LEFT_NEIGHBOURHOOD,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_NOT_INITIATED,
    CAUSE_TIMEOUT,
    KIND_HC,
    KIND_HC_MODEL,
    KIND_HC_SAMPLING,
    MotorCommands,
    OptionCollection,
    OptionResult,
    OptionSteps,
    Percept,
    as_percept,
    check_single_robot,
    drive,
    run_to_end,
)
from soda.learn.sarsa import SarsaLambda, SarsaParams
from soda.sim.laser import LaserParams
from soda.sim.motor import A0, MotorBasis
from soda.sim.world import BatchWorld

HC_STOPS = ("signed", "abs")
"""Readings of the k-Markov stop (``HCParams.stop``): net progress, or eq. 3.12's |Delta f|."""


@dataclass(frozen=True)
class HCParams:
    """HC option parameters; defaults are the thesis's (Sec. 3.4, 5.2.2)."""

    c_stop: float = 0.005
    """k-Markov threshold on the window mean of Delta f_i per step (activation units; signed
    or absolute, ``stop``). Sec. 5.2.2."""
    c_w: int = 10
    """k-Markov window (primitive steps). Sec. 5.2.2: 10."""
    c_r1: float = 10.0
    """Shaping gain on Delta f_i (dimensionless). Sec. 5.2.2: c_R1 = 10."""
    c_r2: float = 0.001
    """Step penalty (pseudo-reward units per step). Sec. 5.2.2: c_R2 = 0.001."""
    top_n: int = 4
    """n of the Top-n state (units). Sec. 5.2.2: Top-4 in Fig. 5.5; Top-3/5 in Fig. 5.4."""
    alpha: float = 0.1
    """Sarsa step size (dimensionless). Sec. 5.2.2: 0.1."""
    gamma: float = 0.997
    """Discount per primitive step (dimensionless). Sec. 5.2.2: 0.997."""
    lambda_: float = 0.9
    """Trace decay (dimensionless). Sec. 5.2.2: 0.9."""
    q_init: float = 1.0
    """Optimistic initial Q (pseudo-reward units); no epsilon. Sec. 5.2.2: 1.0."""
    max_steps: int = 2000
    """Safety cap on primitive steps, learned option and model (not in the thesis)."""
    max_steps_sampling: int = 14000
    """Safety cap on primitive steps of the sampling climber, sampling included (7 x
    ``max_steps``: it spends 2|A0| - 1 steps per move; not in the thesis)."""
    stop: str = "signed"
    """Reading of the k-Markov test (module docstring): ``"signed"`` (default), stop when the
    net progress over the window, ``(f_i(y_t) - f_i(y_{t-c_w})) / c_w``, is below ``c_stop``;
    ``"abs"``, eq. 3.12 as printed, the mean of ``|Delta f_i|``. The learned option and the
    model climber honour it."""
    end_on_exit: bool = False
    """Variant, not the thesis's: HC_i also ends (terminal) when the winner is no longer i."""
    stop_when_stalled: bool = False
    """Thesis-literal variant: the k-Markov test may fire on a stalled step too (default:
    never, our departure; module docstring)."""

    def __post_init__(self) -> None:
        if self.c_w < 1:
            raise ValueError(f"HCParams.c_w must be >= 1, got {self.c_w}")
        if self.top_n < 1:
            raise ValueError(f"HCParams.top_n must be >= 1, got {self.top_n}")
        if self.stop not in HC_STOPS:
            raise ValueError(f"HCParams.stop must be one of {HC_STOPS}, got {self.stop!r}")
        if self.max_steps < 1 or self.max_steps_sampling < 1:
            raise ValueError("HCParams.max_steps and max_steps_sampling must be >= 1")
        self.sarsa_params()  # validates the learning parameters

    def sarsa_params(self) -> SarsaParams:
        """The option learner's ``SarsaParams`` (epsilon 0: optimism explores)."""
        return SarsaParams(
            alpha=self.alpha,
            gamma=self.gamma,
            lambda_=self.lambda_,
            epsilon0=0.0,
            epsilon_inf=0.0,
            q_init=self.q_init,
        )


# --------------------------------------------------------------------------------------------
# The rules, as pure functions
# --------------------------------------------------------------------------------------------


def k_markov_stop(deltas: Sequence[float], c_w: int = 10, c_stop: float = 0.005) -> bool:
    """The k-Markov test: True iff at least ``c_w`` deltas are known and the mean of the last
    ``c_w`` of them is below ``c_stop``. Signed deltas ``f_i(y_t) - f_i(y_{t-1})`` give the
    net-progress reading (the default), their absolute values eq. 3.12 as printed."""
    n = len(deltas)
    if n < c_w:
        return False
    window = deltas if n == c_w else list(deltas)[n - c_w :]
    return sum(window) / c_w < c_stop


def hc_reward(
    delta_f: float, f: float, terminal: bool, c_r1: float = 10.0, c_r2: float = 0.001
) -> float:
    """Eq. 3.15: ``c_R1 delta_f - c_R2`` on a non-terminal step, ``f`` on the terminal step."""
    return float(f) if terminal else c_r1 * float(delta_f) - c_r2


def hc_rewards(trace: np.ndarray, terminated: bool, params: HCParams) -> np.ndarray:
    """(T,) eq. 3.15 pseudo-rewards along a trace ``f_i(y_0..y_T)``; the last one is the
    terminal reward ``f_i(y_T)`` if the climb ended by its own termination."""
    trace = np.asarray(trace, dtype=np.float64)
    r = params.c_r1 * np.diff(trace) - params.c_r2
    if terminated and r.size:
        r[-1] = trace[-1]
    return r


# --------------------------------------------------------------------------------------------
# The learned option
# --------------------------------------------------------------------------------------------


class HillClimbing:
    """The option HC_i: climb f_i to a local maximum (Sec. 3.4.2).

    Args:
        feature: i, stable GNG id of the feature.
        features: the frozen features (share one ``Percept`` among options).
        params: ``HCParams``.
        seed: seeds the learner (tie-breaking among equal Q: with optimistic initialisation
            every new state starts with a four-way tie).
        a0: the primitive actions.

    Attributes:
        learner: the ``SarsaLambda`` over Top-n states and the actions of ``a0``.
        episodes: runs so far that were learned from.
    """

    def __init__(
        self,
        feature: int,
        features: Percept | FeatureMap | HomeostaticGNG,
        params: HCParams | None = None,
        seed: int = 0,
        a0: np.ndarray = A0,
    ) -> None:
        self.params = params if params is not None else HCParams()
        self.percept = as_percept(features)
        self.feature = int(feature)
        self._irow = self.percept.row(self.feature)
        self.actions = np.asarray(a0, dtype=np.float64)
        self._commands = MotorCommands(self.actions)
        self.learner = SarsaLambda(len(self.actions), self.params.sarsa_params(), seed=seed)
        self.episodes = 0

    def __repr__(self) -> str:
        return (
            f"HillClimbing(feature={self.feature}, episodes={self.episodes}, "
            f"states={self.learner.n_states()})"
        )

    def initiable(self, y: np.ndarray) -> bool:
        """Eq. 3.14: whether the winner of ``y`` is i."""
        return self.percept.winner(y) == self.feature

    def run(
        self,
        world: BatchWorld,
        *,
        learn: bool = True,
        record_poses: bool = False,
        require_initiation: bool = True,
    ) -> OptionResult:
        """Run the option to its end (``steps`` driven through; same arguments)."""
        return drive(
            self.steps(
                world,
                learn=learn,
                record_poses=record_poses,
                require_initiation=require_initiation,
            )
        )

    def steps(
        self,
        world: BatchWorld,
        *,
        learn: bool = True,
        record_poses: bool = False,
        require_initiation: bool = True,
    ) -> OptionSteps:
        """Climb from the world's current scan until the k-Markov test fires (never on a
        stalled step) or ``max_steps``, one primitive step per ``next()``.

        ``learn=False`` runs the frozen greedy policy (no backups; the table still gains a
        ``q_init`` row for an unseen state). ``require_initiation=False`` climbs even if i
        is not the current winner (for probes; the thesis's option starts only in I_i).
        """
        check_single_robot(world)
        p = self.params
        percept, n, irow, i = self.percept, p.top_n, self._irow, self.feature
        sarsa = self.learner
        vel = self._commands(world.motor)  # (4, 1, 2)
        c_w, c_stop, c_r1, c_r2 = p.c_w, p.c_stop, p.c_r1, p.c_r2
        signed, end_on_exit = p.stop == "signed", p.end_on_exit
        stall_ok = p.stop_when_stalled
        start_pose = world.poses[0].copy()
        state, f = percept(world.ranges[0], n, irow)
        trace, winners = [f], [state[0]]
        rewards: list[float] = []
        acts: list[int] = []
        stalls: list[bool] = []
        poses = [start_pose] if record_poses else None
        if require_initiation and state[0] != i:
            return _result(
                KIND_HC,
                i,
                CAUSE_NOT_INITIATED,
                start_pose,
                world,
                trace,
                winners,
                rewards,
                acts,
                stalls,
                poses,
                False,
            )
        sarsa.start_episode()
        a = sarsa.select(state, greedy=True, advance_clock=learn)
        window: deque[float] = deque(maxlen=c_w)
        cause = CAUSE_TIMEOUT
        for _ in range(p.max_steps):
            res = world.step(vel[a])
            yield res
            s2, f2 = percept(res.ranges[0], n, irow)
            stall = bool(res.stall[0])
            acts.append(a)
            stalls.append(stall)
            trace.append(f2)
            winners.append(s2[0])
            if poses is not None:
                poses.append(res.poses[0].copy())
            d = f2 - f
            f = f2
            window.append(d if signed else abs(d))
            if (stall_ok or not stall) and k_markov_stop(window, c_w, c_stop):
                cause = CAUSE_K_MARKOV
            elif end_on_exit and s2[0] != i:
                cause = CAUSE_LEFT_NEIGHBOURHOOD
            else:
                r = c_r1 * d - c_r2
                rewards.append(r)
                a2 = sarsa.select(s2, greedy=True, advance_clock=learn)
                if learn:
                    sarsa.update(state, a, r, s2, a2)  # on the last allowed step: a truncation
                state, a = s2, a2
                continue
            rewards.append(f2)  # eq. 3.15, terminal
            if learn:
                sarsa.update(state, a, f2, s2, None)
            break
        if learn:
            self.episodes += 1
        return _result(
            KIND_HC,
            i,
            cause,
            start_pose,
            world,
            trace,
            winners,
            rewards,
            acts,
            stalls,
            poses,
            learn,
        )


class HCOptions(OptionCollection[int, HillClimbing]):
    """The collection ``{HC_i}``, created lazily on first use.

    Args:
        features: the frozen features, shared by every option.
        params: ``HCParams`` for all of them.
        seed: option i gets the learner seed ``learner_seed(seed, i)``.
        a0: the primitive actions.
    """

    def __init__(
        self,
        features: Percept | FeatureMap | HomeostaticGNG,
        params: HCParams | None = None,
        seed: int = 0,
        a0: np.ndarray = A0,
    ) -> None:
        super().__init__(features, params if params is not None else HCParams(), seed, a0)

    def _make(self, key: int, seed: int) -> HillClimbing:
        return HillClimbing(key, self.percept, self.params, seed, self.a0)

    def option(self, i: int) -> HillClimbing:
        """HC_i, created on first use."""
        return self._get(int(i))

    def run(self, world: BatchWorld, **kwargs: bool) -> OptionResult:
        """Run HC_i with i the current winner; ``kwargs`` as ``HillClimbing.run``."""
        return drive(self.steps(world, **kwargs))

    def steps(self, world: BatchWorld, **kwargs: bool) -> OptionSteps:
        """The stepper of HC_i with i the winner of the world's scan when called."""
        i = self.percept.winner(world.ranges[0])
        return self.option(i).steps(world, **kwargs)


# --------------------------------------------------------------------------------------------
# Baseline 1: sampling the deltas (Table 3.2, eq. 3.8-3.9)
# --------------------------------------------------------------------------------------------


def reverse_actions(a0: np.ndarray = A0) -> np.ndarray:
    """(|A0|,) index of ``-a_j`` in ``a0`` for every j (A0: [1, 0, 3, 2])."""
    a0 = np.asarray(a0, dtype=np.float64)
    out = np.empty(len(a0), np.int64)
    for j, a in enumerate(a0):
        hit = np.flatnonzero(np.all(a0 == -a, axis=1))
        if hit.size != 1:
            raise ValueError(f"action {a} has no unique reverse in a0")
        out[j] = hit[0]
    return out


def sampling_hc_steps(
    world: BatchWorld,
    features: Percept | FeatureMap | HomeostaticGNG,
    feature: int | None = None,
    params: HCParams | None = None,
    *,
    a0: np.ndarray = A0,
    record_poses: bool = False,
) -> OptionSteps:
    """Hill-climb f_i by sampling every action's delta and undoing it (Table 3.2), one
    primitive step (a try, an undo or a move) per ``next()``.

    ``feature`` defaults to the current winner. See the module docstring for the rules;
    ``result.sampling_steps`` counts the try-and-undo steps, ``steps - sampling_steps`` the
    moves. ``rewards`` are eq. 3.15 along the whole path (what HC_i would have received).
    """
    check_single_robot(world)
    p = params if params is not None else HCParams()
    percept = as_percept(features)
    a0 = np.asarray(a0, dtype=np.float64)
    rev = reverse_actions(a0)
    vel = world.motor.velocities(a0)[:, None, :]
    i = percept.winner(world.ranges[0]) if feature is None else int(feature)
    irow = percept.row(i)
    start_pose = world.poses[0].copy()
    top, f = percept(world.ranges[0], 1, irow)
    trace, winners = [f], [top[0]]
    acts: list[int] = []
    stalls: list[bool] = []
    poses = [start_pose] if record_poses else None

    def step(a: int) -> Generator[Any, None, float]:
        res = world.step(vel[a])
        yield res
        top, f = percept(res.ranges[0], 1, irow)
        acts.append(a)
        stalls.append(bool(res.stall[0]))
        trace.append(f)
        winners.append(top[0])
        if poses is not None:
            poses.append(res.poses[0].copy())
        return f

    n_a = len(a0)
    G = np.empty(n_a)
    cached = -1  # A0 index whose delta is known without sampling (reverse of the last move)
    cached_g = 0.0
    sampling = 0
    cause = CAUSE_TIMEOUT
    while len(acts) < p.max_steps_sampling:
        for jj in range(n_a):
            if jj == cached:
                G[jj] = cached_g
                continue
            f1 = yield from step(jj)
            sampling += 1
            if stalls[-1]:
                # A blocked try leaves the robot where it was (Stage reverts the whole move):
                # undoing it would move the robot away, so it is not undone and never chosen.
                G[jj] = -np.inf
                f = f1
                continue
            G[jj] = f1 - f  # eq. 3.8, from the scan just before this try
            f = yield from step(int(rev[jj]))  # undo
            sampling += 1
        w = int(np.argmax(G))
        if G[w] <= 0.0:
            cause = CAUSE_NO_IMPROVEMENT
            break
        f_new = yield from step(w)
        cached, cached_g = int(rev[w]), -(f_new - f)
        f = f_new
    res = _result(
        KIND_HC_SAMPLING,
        i,
        cause,
        start_pose,
        world,
        trace,
        winners,
        [],
        acts,
        stalls,
        poses,
        False,
    )
    res.rewards = hc_rewards(res.trace, cause == CAUSE_NO_IMPROVEMENT, p)
    res.sampling_steps = sampling
    return res


sampling_hc = run_to_end(sampling_hc_steps)


# --------------------------------------------------------------------------------------------
# Baseline 2: the hand-coded linear predictive model (Sec. 5.2.1, eq. 5.1-5.8)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class LinearActionModel:
    """Eq. 5.1: ``y_hat_{t+1} - y_t = A_a y_t + b_a`` for a = forward, backward, left, right.

    Built for our laser (beam b at ``phi_b = b * 180/179`` degrees counter-clockwise from the
    robot's right, ``LaserParams``) and motor basis:

    - turns (eq. 5.2-5.3): a turn of ``u1 dt`` (2 degrees) is a shift of the scan by
      ``shift = round(u1 dt / beam spacing)`` beams (``2``: 2 / 1.0056 = 1.99 beams).
      Left (counter-clockwise): ``y_hat[b] = y[b + shift]``; the last ``shift`` beams (the
      left edge, where the unknown is shifted in) predict no change. Right: ``y_hat[b] =
      y[b - shift]``, the first ``shift`` beams unchanged. ``b = 0``.
    - forward and backward (eq. 5.4-5.8): blend matrices ``C1 = diag(cos^2 phi_b)`` on the
      right half (``phi_b < 90``, else 0), ``C2 = diag(cos^2 phi_b)`` on the left half, and
      ``S = sin^2 phi_b``, so ``C1 + C2 + diag(S) = I``; then
      ``A_forward = C1 A_left + C2 A_right``, ``b_forward = -d S`` and
      ``A_backward = C1 A_right + C2 A_left``, ``b_backward = +d S`` with ``d = u0 dt``
      (25 mm in the T-Maze; our scans are in metres).

    **Decision (the forward blend):** the text says the forward model "combines a left turn
    on the right, a right turn on the left" and that "the rightmost scan behaves as if the
    robot has rotated to the left", which is the geometry (moving forward, the world flows
    backwards on both sides: beam 0 next sees what beam 0 + s saw). Eq. 5.7 as printed,
    ``C1 A_right + C2 A_left``, is the opposite; ``literal_eq_5_7=True`` builds it.
    Measured in the T-Maze without noise (500 random poses, mean |y_hat - y'| over beams):
    forward 0.033 m with the text's blend, 0.065 m as printed, 0.030 m predicting no change
    at all; turns 0.0016 m (no change: 0.093 m). So the turn model is good and the
    translation model is about as good as none (a 2-beam side shift fits walls about 0.7 m
    away; parallel walls do not move) -- the thesis's model, kept as it is.
    """

    shift: int = 2
    """Beams per turn step (eq. 5.2: 2)."""
    step_m: float = 0.025
    """Range change at the centre per forward/backward step d, metres (eq. 5.7: 25 mm)."""
    beam_angles_deg: np.ndarray | None = None
    """(n_beams,) phi_b, degrees from the right; default ``b * 180 / 179`` for 180 beams."""
    literal_eq_5_7: bool = False
    """Build the forward/backward blends exactly as eq. 5.7-5.8 are printed."""

    def __post_init__(self) -> None:
        phi = self.beam_angles_deg
        if phi is None:
            lp = LaserParams()
            phi = np.degrees(lp.beam_angles() + lp.fov / 2)
        phi = np.array(phi, dtype=np.float64)
        phi.setflags(write=False)
        object.__setattr__(self, "beam_angles_deg", phi)
        if not 0 <= self.shift < phi.size:
            raise ValueError(f"shift must be in 0..{phi.size - 1}, got {self.shift}")

    @classmethod
    def for_world(cls, world: BatchWorld, *, literal_eq_5_7: bool = False) -> LinearActionModel:
        """The model for a world's laser and motor basis (shift and step from u1 dt, u0 dt)."""
        return cls.for_robot(world.laser, world.motor, world.robot.dt, literal_eq_5_7)

    @classmethod
    def for_robot(
        cls,
        laser: LaserParams,
        motor: MotorBasis,
        dt: float = 0.1,
        literal_eq_5_7: bool = False,
    ) -> LinearActionModel:
        phi = np.degrees(laser.beam_angles() + laser.fov / 2)
        spacing = math.degrees(laser.fov) / (laser.n_beams - 1)
        shift = int(round(motor.turn_dps * dt / spacing))
        return cls(shift, motor.drive_mps * dt, phi, literal_eq_5_7)

    @property
    def n_beams(self) -> int:
        return int(self.beam_angles_deg.size)

    def blends(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c1, c2, s), each (n_beams,): the diagonals of C1, C2 and the vector S (eq. 5.4-5.6)."""
        phi = np.radians(self.beam_angles_deg)
        cos2 = np.cos(phi) ** 2
        right = self.beam_angles_deg < 90.0
        c1 = np.where(right, cos2, 0.0)
        c2 = np.where(right, 0.0, cos2)
        return c1, c2, np.sin(phi) ** 2

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, b)``: (4, n, n) and (4, n) in A0 order (forward, backward, left, right).

        For tests and figures; ``predict`` applies the same model in O(n) per action.
        """
        n, s = self.n_beams, self.shift
        left = np.zeros((n, n))  # eq. 5.2: y_hat[b] - y[b] = y[b + s] - y[b]
        right = np.zeros((n, n))
        for b in range(n - s):
            left[b, b + s] += 1.0
            left[b, b] -= 1.0
        for b in range(s, n):
            right[b, b - s] += 1.0
            right[b, b] -= 1.0
        c1, c2, sv = self.blends()
        C1, C2 = np.diag(c1), np.diag(c2)
        if self.literal_eq_5_7:
            fwd, bwd = C1 @ right + C2 @ left, C1 @ left + C2 @ right
        else:
            fwd, bwd = C1 @ left + C2 @ right, C1 @ right + C2 @ left
        A = np.stack([fwd, bwd, left, right])
        zero = np.zeros(n)
        b = np.stack([-self.step_m * sv, self.step_m * sv, zero, zero])
        return A, b

    def predict(self, y: np.ndarray) -> np.ndarray:
        """(4, n_beams) ``y_hat`` for every action of A0 from the scan ``y`` (n_beams,)."""
        y = np.ascontiguousarray(y, dtype=np.float64)
        out = np.empty((4, y.size))
        c1, c2, sv = self._kernel_args()
        _predict(y, self.shift, c1, c2, sv, self.step_m, self.literal_eq_5_7, out)
        return out

    def _kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_blends")
        if cached is None:
            cached = tuple(np.ascontiguousarray(v) for v in self.blends())
            object.__setattr__(self, "_blends", cached)
        return cached


@njit(cache=True)
def _predict(y, shift, c1, c2, sv, step_m, literal, out):
    """Rows of ``out`` (4, n): forward, backward, left, right predictions (eq. 5.1-5.8)."""
    n = y.shape[0]
    for b in range(n):
        yl = y[b + shift] if b + shift < n else y[b]  # left turn: y[b + s], edge unchanged
        yr = y[b - shift] if b - shift >= 0 else y[b]  # right turn: y[b - s], edge unchanged
        dl = yl - y[b]
        dr = yr - y[b]
        if literal:  # eq. 5.7-5.8 as printed: right turn on the right, left turn on the left
            out[0, b] = y[b] + c1[b] * dr + c2[b] * dl - step_m * sv[b]
            out[1, b] = y[b] + c1[b] * dl + c2[b] * dr + step_m * sv[b]
        else:  # the text: left turn on the right, right turn on the left
            out[0, b] = y[b] + c1[b] * dl + c2[b] * dr - step_m * sv[b]
            out[1, b] = y[b] + c1[b] * dr + c2[b] * dl + step_m * sv[b]
        out[2, b] = yl
        out[3, b] = yr


@njit(cache=True)
def _predicted_activations(Y_hat, w, inv_sigma2, out):
    for a in range(Y_hat.shape[0]):
        out[a] = math.exp(-sqdist(w, Y_hat[a]) * inv_sigma2)


def model_hc_steps(
    world: BatchWorld,
    features: Percept | FeatureMap | HomeostaticGNG,
    feature: int | None = None,
    params: HCParams | None = None,
    *,
    model: LinearActionModel | None = None,
    record_poses: bool = False,
) -> OptionSteps:
    """Hill-climb f_i greedily on deltas predicted by the linear model (eq. 3.10-3.11), one
    primitive step per ``next()``.

    ``feature`` defaults to the current winner; ``model`` to ``LinearActionModel.for_world``.
    Stops by eq. 3.12 (``HCParams.c_w``, ``c_stop``) or after ``max_steps``. ``rewards`` are
    eq. 3.15 along the path. ``info["mean_abs_prediction_error_m"]`` is the mean over steps
    and beams of ``|y_hat - y|`` for the action taken (how good the model was on this run).
    """
    check_single_robot(world)
    p = params if params is not None else HCParams()
    percept = as_percept(features)
    model = model if model is not None else LinearActionModel.for_world(world)
    if model.n_beams != world.laser.n_beams:
        raise ValueError(f"model has {model.n_beams} beams, the laser {world.laser.n_beams}")
    vel = world.motor.velocities(A0)[:, None, :]
    i = percept.winner(world.ranges[0]) if feature is None else int(feature)
    irow = percept.row(i)
    w_i = percept.W[irow]
    inv_s2 = percept.inv_sigma2
    c1, c2, sv = model._kernel_args()
    y_hat = np.empty((4, model.n_beams))
    f_hat = np.empty(4)
    start_pose = world.poses[0].copy()
    y = world.ranges[0].copy()
    top, f = percept(y, 1, irow)
    trace, winners = [f], [top[0]]
    acts: list[int] = []
    stalls: list[bool] = []
    poses = [start_pose] if record_poses else None
    window: deque[float] = deque(maxlen=p.c_w)
    signed = p.stop == "signed"
    err = 0.0
    cause = CAUSE_TIMEOUT
    for _ in range(p.max_steps):
        _predict(y, model.shift, c1, c2, sv, model.step_m, model.literal_eq_5_7, y_hat)
        _predicted_activations(y_hat, w_i, inv_s2, f_hat)
        a = int(np.argmax(f_hat))  # argmax of G = f_hat - f(y) (eq. 3.11)
        res = world.step(vel[a])
        yield res
        y2 = res.ranges[0]
        stall = bool(res.stall[0])
        err += float(np.abs(y_hat[a] - y2).mean())
        top, f2 = percept(y2, 1, irow)
        acts.append(a)
        stalls.append(stall)
        trace.append(f2)
        winners.append(top[0])
        if poses is not None:
            poses.append(res.poses[0].copy())
        window.append(f2 - f if signed else abs(f2 - f))
        f = f2
        y[:] = y2
        if (p.stop_when_stalled or not stall) and k_markov_stop(window, p.c_w, p.c_stop):
            cause = CAUSE_K_MARKOV
            break
    out = _result(
        KIND_HC_MODEL,
        i,
        cause,
        start_pose,
        world,
        trace,
        winners,
        [],
        acts,
        stalls,
        poses,
        False,
    )
    out.rewards = hc_rewards(out.trace, cause == CAUSE_K_MARKOV, p)
    out.info["mean_abs_prediction_error_m"] = err / max(1, len(acts))
    return out


model_hc = run_to_end(model_hc_steps)


# -- plumbing ----------------------------------------------------------------------------------


def _result(
    kind: str,
    feature: int,
    cause: str,
    start_pose: np.ndarray,
    world: BatchWorld,
    trace: list[float],
    winners: list[int],
    rewards: list[float],
    acts: list[int],
    stalls: list[bool],
    poses: list[np.ndarray] | None,
    learned: bool,
) -> OptionResult:
    return OptionResult(
        kind=kind,
        feature=int(feature),
        action=None,
        steps=len(acts),
        cause=cause,
        start_pose=start_pose,
        end_pose=world.poses[0].copy(),
        trace=np.array(trace),
        winners=np.array(winners, dtype=np.int64),
        rewards=np.array(rewards),
        actions=np.array(acts, dtype=np.int64),
        stalls=np.array(stalls, dtype=bool),
        poses=None if poses is None else np.array(poses),
        learned=learned,
    )
