"""The registry of run kinds: one ``KindSpec`` per kind, read by everything that lists kinds.

A kind is its params model (``soda_lab.models``), its run class (``soda_lab.runs.*``, the
``LabRun`` interface of ``soda_lab.runs.base``), its default speed and its capabilities:
whether it can be paused, single-stepped and have its speed changed. The request body
union (``RunCreate``), the run manager, the worker, the controls' refusals, ``GET
/api/kinds`` and the lab page (which builds its kind menu, hints and buttons from that
answer) all read ``KINDS``; no other module lists the kinds.

Adding a kind = one new module (a params model and a ``LabRun`` subclass) + one entry in
``KINDS`` below; ``docs/adding-a-run-kind.md`` walks through an example.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, Field, create_model
from soda_lab import models as m
from soda_lab import params as prm
from soda_lab.runs.a2 import A1_LAYERS, A2Run
from soda_lab.runs.base import LabRun
from soda_lab.runs.experiment import ExperimentRun
from soda_lab.runs.navigate import NavigateRun
from soda_lab.runs.options import OptionsRun
from soda_lab.runs.walk import ExploreRun, WalkRun


@dataclass(frozen=True)
class KindSpec:
    """One kind of run (see the module docstring)."""

    kind: str
    params_model: type[BaseModel]
    run_class: type[LabRun]
    default_speed: m.Speed
    label: str
    """The kind in the page's menu: what the robot does."""
    hint: str
    """What a first-time user needs to know (thesis defaults, a quick setting to try)."""
    pausable: bool = True
    steppable: bool = True
    speed_control: bool = True
    why_not: str = ""
    """Why the missing capabilities are missing (the 409's reason)."""
    chooses_map: bool = True
    """Whether the new-run form offers a map (an experiment has its own)."""
    gng_source: bool = False
    """Whether its finished runs offer their GNG to a later run's ``gng_run``."""
    a1_conditions: tuple[str, ...] = ()
    """The navigate conditions whose finished runs it takes as its ``a1_run`` (the page
    offers those)."""
    headline: str = ""
    """What the run does in a few words, from its config: a ``str.format`` template over the
    config's keys (the page's run list shows it beside the kind)."""
    create_model: type[BaseModel] | None = None
    """The ``POST /api/runs`` body; None: ``{"kind": kind, "params": params_model, ...}``."""

    def refusal(self, cmd: str) -> str | None:
        """Why this kind does not take control ``cmd`` (answered 409), or None."""
        missing = (
            (cmd == "pause" and not self.pausable)
            or (cmd == "step" and not self.steppable)
            or (cmd == "speed" and not self.speed_control)
        )
        if not missing:
            return None
        what = "change speed" if cmd == "speed" else cmd
        return f"a{'n' if self.kind[0] in 'aeiou' else ''} {self.kind} run cannot {what}: {self.why_not}"

    def creation_problem(self, paused: bool, speed: str | None) -> tuple[list[str], str] | None:
        """``(loc, message)`` when a create body asks for what the kind cannot do."""
        if paused and not self.pausable:
            return ["paused"], f"{self.refusal('pause')} (it cannot start paused)"
        if not self.speed_control and speed not in (None, self.default_speed):
            return ["speed"], f"{self.refusal('speed')}: leave speed out or {self.default_speed!r}"
        return None

    def info(self) -> dict[str, Any]:
        """This kind in ``GET /api/kinds``."""
        return {
            "kind": self.kind,
            "label": self.label,
            "hint": self.hint,
            "default_speed": self.default_speed,
            "pausable": self.pausable,
            "steppable": self.steppable,
            "speed_control": self.speed_control,
            "chooses_map": self.chooses_map,
            "gng_source": self.gng_source,
            "a1_conditions": list(self.a1_conditions),
            "headline": self.headline,
            "params_schema": self.params_model.model_json_schema(),
            "defaults": self.params_model().model_dump(),
        }

    def body_model(self) -> type[BaseModel]:
        if self.create_model is not None:
            return self.create_model
        return create_model(
            f"{self.kind.title().replace('_', '')}Create",
            __base__=m.RunCreateBase,
            kind=(Literal[self.kind], ...),  # type: ignore[valid-type]
            params=(self.params_model, Field(default_factory=self.params_model)),
        )


_EXPERIMENT_WHY = "it runs soda experiment to its end as fast as it can; stop ends it"

KINDS: dict[str, KindSpec] = {
    s.kind: s
    for s in (
        KindSpec(
            "explore",
            prm.ExploreParams,
            ExploreRun,
            "max",
            label="Explore: random walk that trains the feature map (GNG)",
            hint="The robot wanders at random; every laser scan trains a Homeostatic Growing "
            "Neural Gas, whose units become its perceptual features. Thesis default: 500,000 "
            "steps in the T-Maze (Sec. 4.2, about 14 simulated hours). A random walk spreads "
            "slowly: in the T-Maze 20,000 steps reached 14-21 % of the floor, 100,000 steps "
            "29-50 %, 500,000 steps 36-82 % (seeds 0-2). For a look at the whole map try 200,000 "
            "steps (under a minute at max) and watch the coverage figure.",
            gng_source=True,
            create_model=m.ExploreCreate,
        ),
        KindSpec(
            "walk",
            prm.WalkParams,
            WalkRun,
            "x1",
            label="Walk: random walk only, no learning (a quick demo)",
            hint="The same random walk with nothing learned: see the robot, its 180-beam laser "
            "and stalls.",
            create_model=m.WalkCreate,
        ),
        KindSpec(
            "options",
            prm.OptionsParams,
            OptionsRun,
            "max",
            label="Options: learn to follow trajectories / climb to distinctive states",
            hint="On a frozen feature map (GNG), the robot learns options with Sarsa(λ): every "
            "episode starts at the same place and runs one option. Thesis default: 2000 "
            "episodes per start (Sec. 5.1). Try 200 episodes on a GNG of 20,000 steps for a "
            "quick look.",
            headline="{option}",
            create_model=m.OptionsCreate,
        ),
        KindSpec(
            "navigate",
            prm.NavigateParams,
            NavigateRun,
            "max",
            label="Navigate: learn to reach a goal with A1, TF-only or primitive actions",
            hint="On a frozen feature map (GNG), one agent learns with Sarsa(λ) to go from the "
            "start to the goal; the options learn along. Thesis default: 1000 episodes (Sec. "
            "6.1). Try 50 episodes on a GNG of 20,000 steps for a quick look.",
            headline="{condition}",
            create_model=m.NavigateCreate,
        ),
        KindSpec(
            "a2",
            prm.A2RunParams,
            A2Run,
            "max",
            label="A2: learn the task over places, paths and gateways (on an A1 run)",
            hint="Beyond the thesis (Sec. 7.2.2): from a finished A1 Navigate run, the robot's "
            "distinctive states are grouped into places joined by path segments through "
            "gateways, and a new agent learns the same task over options that drive to a "
            "gateway or along a path. Pick the A1 run (an A1-oracle run works too: its climbs "
            "end at local maxima); try 30 episodes.",
            headline="on {a1_run}",
            a1_conditions=A1_LAYERS,
        ),
        KindSpec(
            "experiment",
            prm.ExperimentParams,
            ExperimentRun,
            "max",
            label="Experiment: one of the thesis's experiments (soda experiment)",
            hint="Runs one of the thesis's experiments exactly as `soda experiment` does and "
            "saves results.json and its figures with the run. It cannot be paused or stepped; "
            "stop ends it. The robot is not shown: the experiment runs many robots at once.",
            pausable=False,
            steppable=False,
            speed_control=False,
            why_not=_EXPERIMENT_WHY,
            chooses_map=False,
            headline="{which} ({scale})",
            create_model=m.ExperimentCreate,
        ),
    )
}
"""kind -> its spec, in the order the page lists them."""

RunCreate = Annotated[
    Union[tuple(s.body_model() for s in KINDS.values())],  # noqa: UP007
    Field(discriminator="kind"),
]
"""The ``POST /api/runs`` body: one member per kind, told apart by ``kind``."""
