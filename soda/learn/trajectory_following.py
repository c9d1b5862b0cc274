"""Trajectory-following options TF_ij and the open-loop TF macro (Sec. 3.3, Tables 3.1, 3.3).

One option per pair (primitive action a_i in A0, feature f_j), learned with Sarsa(lambda):

    initiation   I_ij    = { y : argmax_k f_k(y) = j }                              (3.4)
    termination  beta_ij = 0 if y in I_ij, else 1      (the winner is no longer j)  (3.5)
    pseudo-reward R_ij(y) = f_j(y) on non-terminal steps, 0 on the terminal step    (3.6)
    actions      A_ij    = {a_i} U {a_i + c_tf a_k : a_k in A0, a_k . a_i = 0}      (3.7)
    state        Top^3(y)                                                  (Sec. 3.2, 5.1)

so a forward option chooses among ``[1, 0], [1, 0.1], [1, -0.1]`` (the progress action and
forward with a slight left or right turn, Sec. 5.1) and a left-turn option among
``[0, 1], [0.1, 1], [-0.1, 1]``. Every action makes progress along a_i, so the option cannot
hover in a region of high reward; the reward (``gamma = 1``) is the sum of ``f_j`` over the
steps spent in j's neighbourhood, i.e. "keep the current feature as high as possible for as
long as possible" (a longest-path problem, hence epsilon-greedy exploration, Sec. 5.2.2).

Sarsa(lambda) (Sec. 5.1): ``alpha 0.1, gamma 1.0, lambda 0.9``, Q initialised to 0,
epsilon-greedy ``eps_0 = 1.0 -> eps_inf = 0.001``, half-life 400 steps. **Decision (spec
section 4):** the epsilon clock is the option's own count of primitive steps (each option is
its own learning problem): one ``select`` per executed step.

The open-loop macro (Table 3.1, top) repeats a_i until the winner changes.

Decisions beyond the thesis (safety, documented in ``TFParams``):

- ``max_steps`` (2000 primitive steps, 200 s; five times the T-Maze's 300-step diameter): a
  policy that never leaves the neighbourhood (e.g. a turn option spinning on a symmetric
  view) still ends, as a *truncation*: the last backup bootstraps from ``Q(s', a')`` with
  ``a'`` greedy, there is no terminal reward.
- ``stall_limit`` (10 consecutive stalled steps): a robot pressing on a wall is frozen (a
  stalled move is reverted whole, spec section 1), so its scan and winner never change; the
  option then *terminates* with pseudo-reward 0 like a winner change, which also teaches it
  that driving into walls ends the reward stream.

A run of ``TrajectoryFollowing`` costs per primitive step one simulator step, one compiled
scan over the prototypes (``options.Percept``: Top-3, winner, ``f_j``), one ``select`` and
one ``update``; see ``OptionResult`` for what it reports.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from soda.learn.features import FeatureMap
from soda.learn.gng import HomeostaticGNG
from soda.learn.options import (
    CAUSE_NOT_INITIATED,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_WINNER_CHANGED,
    KIND_TF,
    KIND_TF_MACRO,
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
from soda.sim.motor import A0
from soda.sim.world import BatchWorld


@dataclass(frozen=True)
class TFParams:
    """TF option parameters; defaults are the thesis's (Sec. 3.3, 5.1)."""

    c_tf: float = 0.1
    """Size of the corrective component c_tf in eq. 3.7 (units of the motor basis). Sec. 5.1:
    the corrective actions are ``[1, +-0.1]``."""
    top_n: int = 3
    """n of the Top-n state (units). Sec. 5.1: Top-3 (Top-4 and Top-5 converged more slowly)."""
    alpha: float = 0.1
    """Sarsa step size (dimensionless). Sec. 5.1: 0.1."""
    gamma: float = 1.0
    """Discount per primitive step (dimensionless). Sec. 5.1: 1.0."""
    lambda_: float = 0.9
    """Trace decay (dimensionless). Sec. 5.1: 0.9."""
    epsilon0: float = 1.0
    """Initial exploration rate (probability). Sec. 5.1: 1.0."""
    epsilon_inf: float = 0.001
    """Asymptotic exploration rate (probability). Sec. 5.1: 0.001."""
    half_life: float = 400.0
    """Half-life of epsilon, in this option's primitive steps (spec decision). Sec. 5.1: 400."""
    q_init: float = 0.0
    """Initial Q (unit of pseudo-reward). Sec. 5.1: 0."""
    max_steps: int = 2000
    """Safety cap on primitive steps per run, a truncation (not in the thesis)."""
    stall_limit: int | None = 10
    """Terminate after this many consecutive stalled steps (not in the thesis); None: never."""

    def __post_init__(self) -> None:
        if self.top_n < 1:
            raise ValueError(f"TFParams.top_n must be >= 1, got {self.top_n}")
        if self.max_steps < 1:
            raise ValueError(f"TFParams.max_steps must be >= 1, got {self.max_steps}")
        if self.stall_limit is not None and self.stall_limit < 1:
            raise ValueError(f"TFParams.stall_limit must be >= 1 or None, got {self.stall_limit}")
        self.sarsa_params()  # validates the learning parameters

    def sarsa_params(self) -> SarsaParams:
        """The option learner's ``SarsaParams``."""
        return SarsaParams(
            alpha=self.alpha,
            gamma=self.gamma,
            lambda_=self.lambda_,
            epsilon0=self.epsilon0,
            epsilon_inf=self.epsilon_inf,
            half_life=self.half_life,
            q_init=self.q_init,
        )


def tf_actions(i: int, c_tf: float = 0.1, a0: np.ndarray = A0) -> np.ndarray:
    """Eq. 3.7: (1 + #orthogonal, 2) motor vectors ``a_i``, then ``a_i + c_tf a_k`` for every
    ``a_k`` in ``a0`` orthogonal to ``a_i``, in the order of ``a0``.

    With A0 = forward, backward, left, right: ``tf_actions(0) = [[1, 0], [1, 0.1], [1, -0.1]]``
    and ``tf_actions(2) = [[0, 1], [0.1, 1], [-0.1, 1]]``.
    """
    a0 = np.asarray(a0, dtype=np.float64)
    if not 0 <= i < len(a0):
        raise ValueError(f"action index {i} is not in 0..{len(a0) - 1}")
    ai = a0[i]
    rows = [ai] + [ai + c_tf * ak for ak in a0 if ak @ ai == 0.0]
    return np.array(rows)


def tf_reward(f_j: float, terminal: bool) -> float:
    """Eq. 3.6: ``f_j(y)`` if not terminal, 0 if terminal."""
    return 0.0 if terminal else float(f_j)


def tf_terminates(winner: int, j: int) -> bool:
    """Eq. 3.5: 1 (True) once ``y`` has left j's perceptual neighbourhood."""
    return winner != j


class TrajectoryFollowing:
    """The option TF_ij: follow a trajectory along a_i inside feature j's neighbourhood.

    Args:
        action: i, index of the progress action in ``a0`` (0 forward, 1 backward, 2 left,
            3 right for A0).
        feature: j, stable GNG id of the feature.
        features: the frozen features (a shared ``Percept`` avoids one snapshot per option).
        params: ``TFParams``.
        seed: seeds the learner (exploration, tie-breaking).
        a0: the primitive actions (motor vectors).

    Attributes:
        actions: (3, 2) motor vectors of eq. 3.7 (``OptionResult.actions`` index them).
        learner: the ``SarsaLambda`` over Top-n states; its ``steps`` is the epsilon clock.
        episodes: runs so far that were learned from.
    """

    def __init__(
        self,
        action: int,
        feature: int,
        features: Percept | FeatureMap | HomeostaticGNG,
        params: TFParams | None = None,
        seed: int = 0,
        a0: np.ndarray = A0,
    ) -> None:
        self.params = params if params is not None else TFParams()
        self.percept = as_percept(features)
        self.action = int(action)
        self.feature = int(feature)
        self._jrow = self.percept.row(self.feature)
        self.actions = tf_actions(self.action, self.params.c_tf, a0)
        self._commands = MotorCommands(self.actions)
        self.learner = SarsaLambda(len(self.actions), self.params.sarsa_params(), seed=seed)
        self.episodes = 0

    def __repr__(self) -> str:
        return (
            f"TrajectoryFollowing(action={self.action}, feature={self.feature}, "
            f"episodes={self.episodes}, states={self.learner.n_states()})"
        )

    def initiable(self, y: np.ndarray) -> bool:
        """Eq. 3.4: whether the winner of ``y`` is j."""
        return self.percept.winner(y) == self.feature

    def run(
        self,
        world: BatchWorld,
        *,
        learn: bool = True,
        greedy: bool | None = None,
        record_poses: bool = False,
    ) -> OptionResult:
        """Run the option to its end (``steps`` driven through; same arguments)."""
        return drive(self.steps(world, learn=learn, greedy=greedy, record_poses=record_poses))

    def steps(
        self,
        world: BatchWorld,
        *,
        learn: bool = True,
        greedy: bool | None = None,
        record_poses: bool = False,
    ) -> OptionSteps:
        """Run the option from the world's current scan until it terminates or times out,
        one primitive step per ``next()`` (``options.OptionSteps``).

        ``learn``: Sarsa(lambda) backups after every step and the epsilon clock advances;
        ``learn=False`` evaluates the frozen policy (no backup, clock untouched; unseen states
        still get a ``q_init`` row from ``select``). ``greedy`` (default ``not learn``)
        switches epsilon off. If the current winner is not j the option does not run
        (``CAUSE_NOT_INITIATED``, 0 steps).
        """
        check_single_robot(world)
        greedy = (not learn) if greedy is None else bool(greedy)
        p = self.params
        percept, n, jrow, j = self.percept, p.top_n, self._jrow, self.feature
        sarsa = self.learner
        vel = self._commands(world.motor)  # (3, 1, 2) v m/s, w rad/s
        start_pose = world.poses[0].copy()
        state, f = percept(world.ranges[0], n, jrow)
        trace, winners = [f], [state[0]]
        rewards: list[float] = []
        acts: list[int] = []
        stalls: list[bool] = []
        poses = [start_pose] if record_poses else None
        info = {"epsilon_start": sarsa.epsilon() if not greedy else 0.0}
        if state[0] != j:
            return _result(
                KIND_TF,
                self,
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
                info,
            )
        clock = learn
        sarsa.start_episode()
        a = sarsa.select(state, greedy=greedy, advance_clock=clock)
        run_of_stalls = 0
        stall_limit = p.stall_limit or 0
        cause = CAUSE_TIMEOUT
        for t in range(1, p.max_steps + 1):
            res = world.step(vel[a])
            yield res
            stall = bool(res.stall[0])
            s2, f = percept(res.ranges[0], n, jrow)
            acts.append(a)
            stalls.append(stall)
            trace.append(f)
            winners.append(s2[0])
            if poses is not None:
                poses.append(res.poses[0].copy())
            run_of_stalls = run_of_stalls + 1 if stall else 0
            if s2[0] != j:
                cause = CAUSE_WINNER_CHANGED
            elif stall_limit and run_of_stalls >= stall_limit:
                cause = CAUSE_STALL_LIMIT
            else:
                rewards.append(f)
                if t == p.max_steps:  # truncation: bootstrap from the greedy action
                    if learn:
                        a2 = sarsa.select(s2, greedy=True, advance_clock=False)
                        sarsa.update(state, a, f, s2, a2)
                    break
                a2 = sarsa.select(s2, greedy=greedy, advance_clock=clock)
                if learn:
                    sarsa.update(state, a, f, s2, a2)
                state, a = s2, a2
                continue
            rewards.append(0.0)  # eq. 3.6, terminal step
            if learn:
                sarsa.update(state, a, 0.0, s2, None)
            break
        if learn:
            self.episodes += 1
        return _result(
            KIND_TF,
            self,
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
            info,
        )


class TFOptions(OptionCollection[tuple[int, int], TrajectoryFollowing]):
    """The collection ``{TF_ij}``, created lazily the first time a pair (i, j) is run.

    Args:
        features: the frozen features, shared by every option.
        params: ``TFParams`` for all of them.
        seed: option (i, j) gets the learner seed ``learner_seed(seed, i, j)``.
        a0: the primitive actions.
    """

    def __init__(
        self,
        features: Percept | FeatureMap | HomeostaticGNG,
        params: TFParams | None = None,
        seed: int = 0,
        a0: np.ndarray = A0,
    ) -> None:
        super().__init__(features, params if params is not None else TFParams(), seed, a0)

    def _make(self, key: tuple[int, int], seed: int) -> TrajectoryFollowing:
        return TrajectoryFollowing(key[0], key[1], self.percept, self.params, seed, self.a0)

    def option(self, i: int, j: int) -> TrajectoryFollowing:
        """TF_ij, created on first use."""
        return self._get((int(i), int(j)))

    def run(self, world: BatchWorld, i: int, **kwargs: bool) -> OptionResult:
        """Run TF_ij with j the current winner (always initiable); ``kwargs`` as
        ``TrajectoryFollowing.run``."""
        return drive(self.steps(world, i, **kwargs))

    def steps(self, world: BatchWorld, i: int, **kwargs: bool) -> OptionSteps:
        """The stepper of TF_ij with j the winner of the world's scan when called."""
        j = self.percept.winner(world.ranges[0])
        return self.option(i, j).steps(world, **kwargs)


def open_loop_tf_steps(
    world: BatchWorld,
    features: Percept | FeatureMap | HomeostaticGNG,
    i: int,
    *,
    max_steps: int = 2000,
    stall_limit: int | None = 10,
    a0: np.ndarray = A0,
    record_poses: bool = False,
) -> OptionSteps:
    """The open-loop TF macro (Table 3.1, top): repeat a_i until the winner changes, one
    primitive step per ``next()``.

    j is the winner of the current scan. ``max_steps`` and ``stall_limit`` are the safety
    limits of ``TFParams``. ``rewards`` are the eq. 3.6 pseudo-rewards TF_ij would have
    received on the same path; ``actions`` are all 0 (the progress action of eq. 3.7).
    """
    check_single_robot(world)
    percept = as_percept(features)
    a0 = np.asarray(a0, dtype=np.float64)
    vel = world.motor.velocities(a0[i])[None, :]  # (1, 2)
    start_pose = world.poses[0].copy()
    j = percept.winner(world.ranges[0])
    jrow = percept.row(j)
    _, f = percept(world.ranges[0], 1, jrow)
    trace, winners = [f], [j]
    rewards: list[float] = []
    stalls: list[bool] = []
    poses = [start_pose] if record_poses else None
    run_of_stalls = 0
    cause = CAUSE_TIMEOUT
    for _ in range(max_steps):
        res = world.step(vel)
        yield res
        stall = bool(res.stall[0])
        top, f = percept(res.ranges[0], 1, jrow)
        trace.append(f)
        winners.append(top[0])
        stalls.append(stall)
        if poses is not None:
            poses.append(res.poses[0].copy())
        run_of_stalls = run_of_stalls + 1 if stall else 0
        if top[0] != j:
            cause = CAUSE_WINNER_CHANGED
        elif stall_limit and run_of_stalls >= stall_limit:
            cause = CAUSE_STALL_LIMIT
        else:
            rewards.append(f)
            continue
        rewards.append(0.0)
        break
    macro = _Key(int(i), j)
    return _result(
        KIND_TF_MACRO,
        macro,
        cause,
        start_pose,
        world,
        trace,
        winners,
        rewards,
        [0] * len(stalls),
        stalls,
        poses,
        False,
        {},
    )


open_loop_tf = run_to_end(open_loop_tf_steps)


# -- plumbing ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Key:
    action: int
    feature: int


def _result(
    kind: str,
    key: TrajectoryFollowing | _Key,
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
    info: dict[str, float],
) -> OptionResult:
    return OptionResult(
        kind=kind,
        feature=key.feature,
        action=key.action,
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
        info=info,
    )
