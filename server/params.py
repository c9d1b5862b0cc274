"""The parameters of every kind of lab run (pydantic models, the ``params`` of a ``POST
/api/runs`` body; ``soda_lab.models`` wraps each in its create body).

Each defaults to the thesis's values and cites where they come from (house style 5): an
``explore`` run is Sec. 4.2's random walk training a Homeostatic-GNG; a ``walk`` run the
same walk without learning; an ``options`` run trains TF and/or HC options on a frozen GNG
(Sec. 3.3-3.4, 5.1-5.2); a ``navigate`` run is one navigation agent (A1, TF or A0) learning a
start -> goal task (Ch. 6); an ``a2`` run learns the task over places, paths and gateways
on a finished A1 run (Sec. 7.2.2); an ``experiment`` run is one ``soda experiment``.

This module imports only pydantic and the library's parameter defaults: the spawned workers
import it too.
"""

from __future__ import annotations

import importlib
from typing import ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from soda.learn.explore import ExploreConfig
from soda.learn.gng import GNGParams

_GNG = GNGParams()
_EXPLORE = ExploreConfig()

RUN_ID_PATTERN = r"^[0-9a-f]{12}$"
"""A run's id: 12 hex digits."""


class Strict(BaseModel):
    """Request models: unknown keys and coercions refused (``"seed": "7"`` and
    ``"paused": 0`` are 422s, not 7 and False); a JSON integer may stand for a float."""

    model_config = ConfigDict(extra="forbid", strict=True)


# -- run parameters ------------------------------------------------------------------------


class GNGParamsModel(Strict):
    """Homeostatic-GNG parameters (``soda.learn.gng.GNGParams``); Sec. 4.2 defaults."""

    lambda_: int = Field(
        _GNG.lambda_,
        ge=1,
        le=10_000_000,
        description="Growth-check period lambda, inputs (Sec. 4.2: 2000).",
    )
    alpha: float = Field(
        _GNG.alpha,
        ge=0.0,
        le=1.0,
        description="Fraction of E_q, E_f removed at an insertion (Sec. 4.2: 0.5).",
    )
    beta: float = Field(
        _GNG.beta, ge=0.0, lt=1.0, description="Per-input error decay, 1/input (Sec. 4.2: 0.0005)."
    )
    eps_b: float = Field(
        _GNG.eps_b, ge=0.0, le=1.0, description="Winner learning rate (Sec. 4.2: 0.05)."
    )
    eps_n: float = Field(
        _GNG.eps_n, ge=0.0, le=1.0, description="Neighbour learning rate (Sec. 4.2: 0.0006)."
    )
    a_max: int = Field(
        _GNG.a_max,
        ge=1,
        le=10_000_000,
        description="Maximum edge age, winning steps (Sec. 4.2: 100).",
    )
    error_threshold: float = Field(
        _GNG.error_threshold,
        ge=0.0,
        le=1e6,
        description='Homeostatic threshold on mean_i(beta E_i) (Sec. 4.2: "0.5 %").',
    )
    normalize_error: bool = Field(
        _GNG.normalize_error,
        description="Accumulate ||y - w|| / ||y|| (PLASTK) instead of ||y - w||^2.",
    )
    max_units: int = Field(
        _GNG.max_units,
        ge=2,
        le=3000,
        description="Preallocated capacity, units (not a thesis parameter; memory grows as its square).",
    )

    def to_params(self) -> GNGParams:
        return GNGParams(**self.model_dump())


class ExploreParams(Strict):
    """An exploration run (``soda.learn.explore``): random walk over A0 training the GNG."""

    steps: int = Field(
        _EXPLORE.steps,
        ge=2,
        le=100_000_000,
        description="Primitive steps to walk (Sec. 4.2: 500,000 in the T-Maze, about 14 simulated hours).",
    )
    gng: GNGParamsModel = Field(
        default_factory=GNGParamsModel, description="Overrides of the GNG parameters."
    )
    stop_after: int | None = Field(
        _EXPLORE.stop_after,
        ge=1,
        le=100_000_000,
        description="Stop once no unit was added for this many steps (Sec. 7.4); null walks all steps.",
    )
    start: Literal["map", "random"] = Field(
        _EXPLORE.start,
        description="'map': the map's first start pose; 'random': a free pose drawn from the seed.",
    )
    walk: Literal["a0", "tf"] | None = Field(
        None,
        description="'a0': a random primitive action every step (Sec. 4.2); 'tf': a random "
        "walk over open-loop TF macros, each repeating one action until the winner changes "
        "(Sec. 4.3); null: the map's (aces4: 'tf', else 'a0').",
    )
    chunk: int = Field(
        _EXPLORE.chunk,
        ge=1,
        le=100_000,
        description="At most this many steps per compiled call (plumbing; the worker also keeps calls near 1/30 s so controls stay responsive).",
    )
    history_every: int = Field(
        _EXPLORE.history_every,
        ge=1,
        le=100_000_000,
        description="Steps between two metric records.",
    )
    pose_every: int = Field(
        _EXPLORE.pose_every, ge=1, le=100_000_000, description="Steps between two trail poses."
    )
    coverage_samples: int = Field(
        _EXPLORE.coverage_samples,
        ge=1,
        le=100_000,
        description="At most this many scans kept along the walk for the final coverage error.",
    )
    figures: bool = Field(
        True, description="Draw trail.png (map, trail, final pose) when the run ends."
    )

    def to_config(self, seed: int, map_walk: str = "a0") -> ExploreConfig:
        """The library's config; ``map_walk`` is the map's walk, used when ``walk`` is null."""
        d = self.model_dump(exclude={"gng", "figures", "walk"})
        walk = self.walk if self.walk is not None else map_walk
        return ExploreConfig(seed=seed, gng=self.gng.to_params(), walk=walk, **d)


class WalkParams(Strict):
    """A plain random walk over A0 (no learning): the robot, its laser and stalls, for demos."""

    steps: int = Field(
        36_000,
        ge=1,
        le=100_000_000,
        description="Primitive steps (36,000 = one simulated hour at 0.1 s a step).",
    )
    start: Literal["map", "random"] = Field(
        "map",
        description="'map': the map's first start pose; 'random': a free pose drawn from the seed.",
    )
    chunk: int = Field(
        10_000,
        ge=1,
        le=100_000,
        description="At most this many steps per compiled call (plumbing).",
    )
    pose_every: int = Field(100, ge=1, le=100_000_000, description="Steps between two trail poses.")
    history_every: int = Field(
        1000, ge=1, le=100_000_000, description="Steps between two metric records (stall fraction)."
    )
    figures: bool = Field(True, description="Draw trail.png when the run ends.")


class OptionsParams(Strict):
    """Options training (``soda.learn.trajectory_following``, ``soda.learn.hill_climbing``) on
    a frozen GNG: one episode = one option execution from the start pose (``a1``: TF, then HC
    on the winner TF ended in). The GNG comes from a finished explore run of this lab
    (``gng_run``) or, without one, from an exploration of ``gng_steps`` inside this run."""

    gng_run: str | None = Field(
        None,
        pattern=RUN_ID_PATTERN,
        description="Id of a finished explore run of this lab whose artifacts hold gng.npz (trained on the same map); null: train a GNG here first, gng_steps steps.",
    )
    gng_steps: int = Field(
        _EXPLORE.steps,
        ge=2,
        le=100_000_000,
        description="Exploration steps of the GNG trained when gng_run is null (Sec. 4.2: 500,000).",
    )
    option: Literal["tf", "hc", "a1"] = Field(
        "tf",
        description="'tf': the trajectory-following option TF_ij, i = action, j = the start scan's winner (Sec. 3.3, 5.1); 'hc': the hill-climbing option HC_i of the start winner (Sec. 3.4.2, 5.2); 'a1': one A1 action, TF then HC on the winner TF ended in (Sec. 3.5).",
    )
    episodes: int = Field(
        2000,
        ge=1,
        le=100_000,
        description="Option executions (Sec. 5.1: 2000 training episodes per start).",
    )
    start: str = Field(
        "map",
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="Where every episode starts: a start name of the map (T-Maze: top_left, top_right, bottom), 'map' for its first one, or 'random' for a free pose drawn per episode from the seed.",
    )
    action: int = Field(
        0,
        ge=0,
        le=3,
        description="TF's progress action a_i in A0: 0 forward, 1 backward, 2 left, 3 right (Sec. 5.1: 0).",
    )
    tf_top_n: int = Field(3, ge=1, le=10, description="TF state: Top-n winners (Sec. 5.1: Top-3).")
    hc_top_n: int = Field(
        4, ge=1, le=10, description="HC state: Top-n winners (Sec. 5.2.2: Top-4)."
    )
    max_steps: int = Field(
        2000,
        ge=1,
        le=100_000,
        description="Safety cap on primitive steps per option execution, a truncation (not in the thesis; TFParams/HCParams: 2000).",
    )
    chunk: int = Field(
        10_000,
        ge=1,
        le=100_000,
        description="At most this many primitive steps between two looks at the controls (plumbing).",
    )
    figures: bool = Field(
        True,
        description="Draw options.png (map, end points, last trajectory) and curves.png when the run ends.",
    )


class NavigateParams(Strict):
    """Navigation (``soda.learn.navigation.NavigationAgent``, Ch. 6): one Sarsa(lambda) agent
    learning to go from ``start`` to ``goal``, episode after episode (time-out, then back to
    the start), over A1 actions (TF then HC), the oracle A1, TF alone or A0, on a frozen GNG
    that comes from a finished explore run (``gng_run``) or an exploration of ``gng_steps``
    inside this run."""

    condition: Literal["A1", "A1-oracle", "TF", "A0"] = Field(
        "A1",
        description="'A1': SODA's high-level actions, TF_ij then HC on the new winner (Sec. 3.1 step 5, 6.1); 'A1-oracle': TF_ij then the sampling climber, which ends at a local maximum of f_k (not the thesis's: the oracle of E6.2 and of soda experiment a2 --conditions A1-oracle); 'TF': TF_ij alone, the ablation of Sec. 6.2; 'A0': the four primitive actions (the baseline of Sec. 6.1).",
    )
    start: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="A start name of the map (T-Maze: top_left, top_right, bottom, junction); null: the start of the map's first task (T-Maze: top_left, Fig. 6.1).",
    )
    goal: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9_-]{1,64}$",
        description="A target name of the map (its targets or starts); null: the goal of the map's first task (T-Maze: top_right, Fig. 6.1). Reached within the map's goal radius (0.5 m).",
    )
    episodes: int = Field(
        1000,
        ge=1,
        le=100_000,
        description="Navigation episodes (Sec. 6.1: 1000; 6.2: 5000; 6.3: 3000).",
    )
    max_steps: int | None = Field(
        None,
        ge=1,
        le=1_000_000,
        description="Time-out of an episode, primitive steps (a truncation); null: the thesis's, T-Maze 10,000 (Sec. 6.1), ACES 30,000 (Sec. 6.3).",
    )
    gng_run: str | None = Field(
        None,
        pattern=RUN_ID_PATTERN,
        description="Id of a finished explore run of this lab whose artifacts hold gng.npz (trained on the same map); null: train a GNG here first, gng_steps steps.",
    )
    gng_steps: int = Field(
        _EXPLORE.steps,
        ge=2,
        le=100_000_000,
        description="Exploration steps of the GNG trained when gng_run is null (Sec. 4.2: 500,000).",
    )
    chunk: int = Field(
        10_000,
        ge=1,
        le=100_000,
        description="At most this many primitive steps between two looks at the controls (plumbing).",
    )
    figures: bool = Field(
        True,
        description="Draw navigate.png (map, last episode's path, learning curve) when the run ends.",
    )


def _experiment_choices() -> tuple[str, ...]:
    """``soda experiment``'s experiments: tf|hc (Ch. 5), plus tmaze|ablation|aces (Ch. 6) when
    ``soda.experiments.nav_commands`` is installed (its import is light: argparse only)."""
    out = ["tf", "hc"]
    try:
        nav = importlib.import_module("soda.experiments.nav_commands")
        out += [e for e in getattr(nav, "NAV_EXPERIMENTS", ()) if e not in out]
    except Exception:  # absent or broken: the Ch. 5 experiments still run
        pass
    return tuple(out)


EXPERIMENTS: tuple[str, ...] = _experiment_choices()

EXPERIMENT_MAPS: dict[str, str] = {
    "tf": "tmaze",
    "hc": "tmaze",
    "tmaze": "tmaze",
    "ablation": "tmaze",
    "aces": "aces4",
    "a2": "tmaze",
}
"""The map each experiment runs on (fixed by the thesis; a2: its ``--map`` default, which the
lab does not pass): an experiment run's ``map``."""

ExperimentName = Literal[EXPERIMENTS]  # type: ignore[valid-type]


class ExperimentParams(Strict):
    """One ``soda experiment WHICH --scale S --seed SEED --workers N --out RUN_FOLDER``, run
    inside the worker; results.json and the figures land in the run folder (its artifacts).
    The seed is the run's ``seed``. It cannot be paused or stepped (409); stop ends it."""

    which: ExperimentName = Field(
        "tf",
        description="tf: E5.1 trajectory following (Sec. 5.1); hc: E5.2 hill climbing (Sec. 5.2); tmaze, ablation, aces: E6.1-E6.3 navigation (Ch. 6); a2: A2 places, paths and gateways (Sec. 7.2.2), where installed.",
    )
    scale: Literal["quick", "full", "tiny"] = Field(
        "quick",
        description="'full': the thesis's size (hours); 'quick': a few minutes on two cores; 'tiny': the smoke tests' size.",
    )
    workers: int = Field(
        1,
        ge=1,
        le=64,
        description="Processes for the experiment's independent conditions (results do not depend on it; the lab counts the run as one core).",
    )


class A2RunParams(Strict):
    """A2 navigation (``soda.learn.a2.A2Agent``, Sec. 7.2.2): on a finished A1 navigate run
    (``a1_run``), its places, paths and gateways are built from greedy episodes of its learned
    policy (``soda.learn.places``) and an agent learns the same task over A2 options (drive to
    a gateway, follow a path segment), its A1 options going on learning under them."""

    a1_run: str | None = Field(
        None,
        pattern=RUN_ID_PATTERN,
        description="Id of a finished A1 (or A1-oracle) navigate run of this lab: its GNG, task and learned agent are the A2 agent's start, its condition the A1 layer the A2 options act through (required).",
    )
    episodes: int = Field(
        100, ge=1, le=100_000, description="A2 navigation episodes (the A1 run's task)."
    )
    greedy_episodes: int = Field(
        5,
        ge=1,
        le=100,
        description="Greedy episodes of the A1 policy the places, paths and gateways are built from.",
    )
    lengths: Literal["steps", "moving"] = Field(
        "steps",
        description="What an A1 action's length is when k-means splits long from short: "
        "'steps', all its primitive steps (the thesis's length); 'moving', only the steps in "
        "which the robot moved (its stall bit off), so an action stuck at a wall is short.",
    )
    bootstrap: bool = Field(
        False,
        description="Seed the A2 options and the A2 learner from the greedy episodes the "
        "places were built from (soda.learn.a2.A2Agent.bootstrap), instead of learning from "
        "nothing.",
    )
    nodes: Literal["winner", "state"] = Field(
        "winner",
        description="What names a distinctive state in the places, paths and gateways: "
        "'winner', its GNG unit (the thesis's dstate); 'state', the navigation state without "
        "its stall bit (compass and, on ACES, the position bin, with the winner), so one unit "
        "seen facing two ways, or in two bins, is two states (soda.learn.places, 'Nodes').",
    )
    a0_options: bool = Field(
        False,
        description="Sec. 7.2.2's last paragraph: after the episodes over A1, replace every "
        "gateway and path option by one over the primitive actions, seeded from the primitive "
        "steps of the last a0_trace_episodes episodes (soda.learn.a2.A2Agent."
        "relearn_options_over_a0), and learn a0_episodes more episodes with them.",
    )
    a0_episodes: int = Field(
        100,
        ge=1,
        le=100_000,
        description="With a0_options: the episodes learned with the options over A0.",
    )
    a0_trace_episodes: int = Field(
        20,
        ge=1,
        le=100,
        description="With a0_options: how many of the last episodes over A1 have their "
        "primitive steps recorded to seed the options over A0 (at most episodes, and at most "
        "100: every recorded step is held in memory until the switch, up to 30,000 an episode "
        "on ACES).",
    )
    chunk: int = Field(
        10_000,
        ge=1,
        le=100_000,
        description="At most this many primitive steps between two looks at the controls (plumbing).",
    )
    figures: bool = Field(True, description="Draw a2.png (learning curve) when the run ends.")

    @property
    def gng_run(self) -> str | None:
        """The GNG comes from the A1 run (``GNGPhaseRun``'s copy)."""
        return self.a1_run

    gng_steps: ClassVar[int] = 0
