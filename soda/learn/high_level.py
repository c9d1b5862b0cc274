"""SODA's high-level actions A1: trajectory-following, then hill-climbing (Sec. 3.1 step 5).

In a state whose winner is j, the high-level action i (one per primitive direction of A0,
so ``|A1| = |A0| = 4``) is

    TF_ij           follow a trajectory along a_i until the winner is no longer j  (Sec. 3.3)
    then HC_k       climb f_k, k = the winner when TF_ij ended, to a local maximum  (Sec. 3.4)

so that every action ends at (or near) a distinctive state. This module is the one place
that composes the two; the navigation agent, the experiments, the lab's runs and the
teaching demo all call it. The ablation of Sec. 6.2 ("TF-only") drops the HC step. The
*oracle* A1 (``HC_SAMPLING``) replaces the learned HC_k by the sampling climber of Table
3.2, which provably ends where no primitive action raises f_k (every sampled delta <= 0):
it tells whether funnelling to true local maxima restores the thesis's claims here. Its
sampling and undo steps are primitive steps and count like any other.

Every action is a *stepper* (``soda.learn.options``): ``HighLevelActions.steps`` yields each
primitive step's result and returns an ``ActionOutcome``; ``run`` drives it to the end. A
caller that stops it early (the goal was reached) closes it at a yield: the option in
progress makes no backup for that step. ``ActionProgress`` (optional) tells a caller that
watches step by step which option is running.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

from soda.learn.features import FeatureMap
from soda.learn.gng import HomeostaticGNG
from soda.learn.hill_climbing import HCOptions, HCParams, sampling_hc_steps
from soda.learn.options import OptionResult, Percept, as_percept, drive
from soda.learn.trajectory_following import TFOptions, TFParams
from soda.sim.world import BatchWorld

HC_LEARNED = "learned"
"""A1 as the thesis defines it: the learned option HC_k (Sec. 3.4.2)."""
HC_SAMPLING = "sampling"
"""The oracle A1: the sampling climber (Table 3.2) ends at a local maximum of f_k."""
HC_NONE = None
"""TF-only (Sec. 6.2): no HC step."""
HC_METHODS = (HC_LEARNED, HC_SAMPLING, HC_NONE)


@dataclass
class ActionProgress:
    """Where an action in progress stands, filled in by ``HighLevelActions.steps``."""

    phase: str = "TF"
    """``"TF"`` or ``"HC"``: the part now running."""
    option: tuple[Any, ...] = ()
    """The running option's key: ``("tf", i, j)`` or ``("hc", k)`` (``("hc_sampling", k)``)."""
    steps: int = 0
    """Primitive steps taken so far by the action."""
    tf: OptionResult | None = None
    """The TF part's result once it has ended."""
    hc_start: int = -1
    """Primitive steps into the action where HC began (-1: not begun)."""


@dataclass
class ActionOutcome:
    """What one high-level action did."""

    action: int
    """i: the primitive direction of TF_ij."""
    tf: OptionResult
    hc: OptionResult | None = None
    """None for TF-only."""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        """tau: primitive steps of the whole action."""
        return self.tf.steps + (self.hc.steps if self.hc is not None else 0)

    @property
    def start_winner(self) -> int:
        return int(self.tf.winners[0])

    @property
    def final_winner(self) -> int:
        last = self.hc if self.hc is not None else self.tf
        return last.final_winner


class HighLevelActions:
    """The actions A1 (or TF-only, or the oracle A1) over a frozen feature set.

    Args:
        features: the frozen features (a shared ``Percept``).
        hc: ``HC_LEARNED`` (A1), ``HC_SAMPLING`` (oracle A1) or None (TF-only).
        tf_params, hc_params: the options' parameters (thesis defaults).
        tf_seed, hc_seed: seeds of the option collections (``TFOptions``, ``HCOptions``).

    Attributes:
        tf: the ``TFOptions`` {TF_ij}, learning when run with ``learn=True``.
        hc: the ``HCOptions`` {HC_k} (``HC_LEARNED`` only, else None).
    """

    def __init__(
        self,
        features: Percept | FeatureMap | HomeostaticGNG,
        hc: str | None = HC_LEARNED,
        tf_params: TFParams | None = None,
        hc_params: HCParams | None = None,
        tf_seed: int = 0,
        hc_seed: int = 0,
    ) -> None:
        if hc not in HC_METHODS:
            raise ValueError(f"hc must be one of {HC_METHODS}, got {hc!r}")
        self.percept = as_percept(features)
        self.hc_method = hc
        self.hc_params = hc_params if hc_params is not None else HCParams()
        self.tf = TFOptions(self.percept, tf_params, tf_seed)
        self.hc = HCOptions(self.percept, self.hc_params, hc_seed) if hc == HC_LEARNED else None

    def __len__(self) -> int:
        """Number of actions in every state: ``|A0|``."""
        return len(self.tf.a0)

    def steps(
        self,
        world: BatchWorld,
        i: int,
        *,
        learn: bool = True,
        record_poses: bool = False,
        progress: ActionProgress | None = None,
    ) -> Generator[Any, None, ActionOutcome]:
        """Action i from the world's current scan: TF_ij (j the winner now), then the HC
        step on the winner where TF ended; one primitive step per ``next()``."""
        prog = progress if progress is not None else ActionProgress()
        j = self.percept.winner(world.ranges[0])
        prog.phase, prog.option = "TF", ("tf", int(i), int(j))
        tf_res = yield from _counted(
            self.tf.steps(world, i, learn=learn, record_poses=record_poses), prog
        )
        prog.tf = tf_res
        if self.hc_method is HC_NONE:
            return ActionOutcome(int(i), tf_res)
        k = self.percept.winner(world.ranges[0])  # where TF ended: tf_res.final_winner
        prog.phase, prog.hc_start = "HC", prog.steps
        if self.hc is not None:
            prog.option = ("hc", k)
            hc_steps = self.hc.steps(world, learn=learn, record_poses=record_poses)
        else:
            prog.option = ("hc_sampling", k)
            hc_steps = sampling_hc_steps(
                world, self.percept, k, self.hc_params, record_poses=record_poses
            )
        hc_res = yield from _counted(hc_steps, prog)
        return ActionOutcome(int(i), tf_res, hc_res)

    def run(self, world: BatchWorld, i: int, **kwargs: Any) -> ActionOutcome:
        """Action i run to its end (``steps``, same arguments)."""
        return drive(self.steps(world, i, **kwargs))


def _counted(steps: Generator[Any, None, Any], prog: ActionProgress) -> Generator[Any, None, Any]:
    """Forward a stepper, counting its steps into ``prog`` (closing it closes the inner one)."""
    try:
        while True:
            res = next(steps)
            prog.steps += 1
            yield res
    except StopIteration as stop:
        return stop.value
    finally:
        steps.close()
