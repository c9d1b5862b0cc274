"""Request and response models of the lab's REST API (pydantic; FastAPI builds the schema).

Every kind of run has one ``*Params`` model (``soda_lab.params``) and one ``*Create`` body
here; the registry ``soda_lab.runs.kinds.KINDS`` ties each to its run class, default speed
and capabilities, and builds the ``RunCreate`` union from them (a new kind needs no create
model: the registry makes one).

This module imports only pydantic (and ``soda_lab.params``): the spawned workers import it too.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, StringConstraints, model_validator
from soda_lab.params import (
    EXPERIMENT_MAPS,
    RUN_ID_PATTERN,
    ExperimentParams,
    ExploreParams,
    NavigateParams,
    OptionsParams,
    WalkParams,
)
from soda_lab.params import Strict as _Strict

Speed = Literal["x1", "x10", "max"]
"""Simulated time vs wall time: ``x1`` = real time (10 primitive steps of 0.1 s per second),
``x10`` = 100 steps/s, ``max`` = as fast as the machine goes."""

SPEED_STEPS_PER_S: dict[str, float | None] = {"x1": 10.0, "x10": 100.0, "max": None}

RunStatus = Literal[
    "queued", "running", "paused", "finished", "failed", "stopped", "interrupted", "crashed"
]
"""``interrupted``: the server stopped or died under the run; ``crashed``: its worker died
(killed, out of memory). Both resume from the last checkpoint."""
RESUMABLE_STATUSES = ("interrupted", "crashed")
TERMINAL_STATUSES = frozenset({"finished", "failed", "stopped"})

MAP_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"
"""User map names: letters, digits, ``_`` and ``-``, at most 64, no dots or slashes."""


class Pose(BaseModel):
    """A robot pose, the one shape of this API: ``x``, ``y`` in metres (map frame) and
    ``theta_deg``, the heading in degrees counter-clockwise from +x.

    A single pose travels as this object, in requests and answers alike. A list of poses (a
    trajectory, a map's starts) travels as rows ``[x, y, theta_deg]`` in the same units
    (``Pose.row``), so that thousands of them stay small. The library works in radians;
    ``Pose.of`` and ``Pose.radians`` convert at the API's edge, nowhere else."""

    x: float = Field(description="Robot centre x, metres (map frame).")
    y: float = Field(description="Robot centre y, metres (map frame).")
    theta_deg: float = Field(0.0, description="Heading, degrees counter-clockwise from +x.")

    @staticmethod
    def of(p: Any) -> dict[str, float]:
        """The answer's pose from a library pose ``(x, y, theta rad)``."""
        return {
            "x": round(float(p[0]), 4),
            "y": round(float(p[1]), 4),
            "theta_deg": round(math.degrees(float(p[2])), 3),
        }

    @staticmethod
    def row(p: Any) -> list[float]:
        """One row ``[x, y, theta_deg]`` of a list of poses, from ``(x, y, theta rad)``."""
        return [round(float(p[0]), 4), round(float(p[1]), 4), round(math.degrees(float(p[2])), 3)]

    def radians(self) -> tuple[float, float, float]:
        """``(x, y, theta)`` for the library: theta in radians, wrapped to (-pi, pi]."""
        th = math.radians(self.theta_deg)
        return (self.x, self.y, math.atan2(math.sin(th), math.cos(th)))


RUN_NAME_MAX = 200
"""A run's ``name``: free text, at most this many characters."""

TAG_PATTERN = r"^[^,]+$"
RunTag = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=40, pattern=TAG_PATTERN)
]
"""One tag of a run: 1-40 characters, no comma (lists of tags are written with commas)."""

PATTERN_WORDS: dict[str, str] = {
    RUN_ID_PATTERN: "must be a run id: 12 hex digits (0-9, a-f), as GET /api/runs lists them",
    MAP_NAME_PATTERN: "must be 1-64 letters, digits, '_' or '-', starting with a letter or digit (no dots, slashes or spaces)",
    r"^[A-Za-z0-9_-]{1,64}$": "must be 1-64 letters, digits, '_' or '-' (a name of the map's starts or targets)",
    TAG_PATTERN: "must not contain a comma",
    "^(json|csv)$": "must be 'json' or 'csv'",
    "^(episode|step)$": "must be 'episode' or 'step'",
}
"""Each pattern of this API in words: validation errors say these instead of the regex."""


# -- run requests ----------------------------------------------------------------------------


class RunCreateBase(_Strict):
    """What every ``POST /api/runs`` body has besides ``kind`` and ``params``."""

    map: str = Field(
        "tmaze", min_length=1, max_length=200, description="A map name (GET /api/maps)."
    )
    seed: int = Field(
        0, ge=0, le=2**31 - 1, description="Seeds the walk and the motor and laser noise."
    )
    speed: Speed | None = Field(
        None, description="Initial speed; null: the kind's default (explore 'max', walk 'x1')."
    )
    paused: bool = Field(
        False, description="Start paused (then 'step' advances one primitive step)."
    )
    name: str | None = Field(
        None,
        max_length=RUN_NAME_MAX,
        description="A name for the run (free text, at most 200 characters); PATCH /api/runs/{id} changes it.",
    )
    tags: list[RunTag] = Field(
        default_factory=list,
        max_length=20,
        description="Labels for finding and grouping runs (at most 20, each 1-40 characters, no comma); GET /api/runs?tag=T lists the runs that carry T.",
    )


class ExploreCreate(RunCreateBase):
    kind: Literal["explore"]
    params: ExploreParams = Field(default_factory=ExploreParams)


class WalkCreate(RunCreateBase):
    kind: Literal["walk"]
    params: WalkParams = Field(default_factory=WalkParams)


class OptionsCreate(RunCreateBase):
    kind: Literal["options"]
    params: OptionsParams = Field(default_factory=OptionsParams)


class NavigateCreate(RunCreateBase):
    kind: Literal["navigate"]
    params: NavigateParams = Field(default_factory=NavigateParams)


class ExperimentCreate(RunCreateBase):
    """``map`` defaults to the experiment's own (``EXPERIMENT_MAPS``); another is refused."""

    kind: Literal["experiment"]
    params: ExperimentParams = Field(default_factory=ExperimentParams)

    @model_validator(mode="after")
    def _experiment_map(self) -> ExperimentCreate:
        if "map" not in self.model_fields_set:
            self.map = EXPERIMENT_MAPS.get(self.params.which, self.map)
        return self


class RunEdit(_Strict):
    """``PATCH /api/runs/{id}``: the fields sent are changed, the others kept."""

    name: str | None = Field(
        None, max_length=RUN_NAME_MAX, description="The new name; null or empty: no name."
    )
    tags: list[RunTag] | None = Field(
        None,
        max_length=20,
        description="The new tags (they replace the old ones); [] removes them all.",
    )


class SpeedRequest(_Strict):
    speed: Speed


class WatchRequest(_Strict):
    run_id: str = Field(pattern=RUN_ID_PATTERN)


# -- responses -------------------------------------------------------------------------------


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    runs_active: int


class RunCreated(BaseModel):
    id: str
    status: RunStatus


class Run(BaseModel):
    id: str
    kind: str
    map: str
    seed: int
    config: dict[str, Any] = Field(description="The validated params, defaults filled in.")
    speed: str
    code_version: str
    status: RunStatus
    pid: int | None
    heartbeat: str | None = Field(description="ISO time of the worker's last sign of life.")
    progress: dict[str, Any] = Field(
        description="steps, episodes, total, checkpoint_step, at (epoch s the worker read them), preparing (true while the worker builds and compiles, before its first step), plus kind-specific (explore and walk: coverage, the share of the floor's 1 m squares the trail has reached; explore: units, edges, ...; walk: stalls; options: phase, episodes_total, gng_steps, units, states; navigate: phase, episodes_total, nav_steps, successes, states; experiment: phase, episodes_total)."
    )
    created: str
    updated: str
    error: str | None
    name: str | None = Field(None, description="The run's name (null: none).")
    tags: list[str] = Field(default_factory=list, description="The run's tags.")


class RunList(BaseModel):
    runs: list[Run]


class ControlResult(BaseModel):
    id: str
    status: RunStatus
    progress: dict[str, Any]


class MapInfo(BaseModel):
    name: str
    builtin: bool
    width_m: float
    height_m: float
    resolution: float
    cells: list[int] = Field(description="[cols, rows]")
    origin: list[float]
    targets: dict[str, list[float]]
    starts: dict[str, list[float]] = Field(description="name -> [x m, y m, theta deg]")
    tasks: list[list[str]] = Field(
        default_factory=list, description="[start, goal] name pairs; the first is the default"
    )
    description: str


class SkippedMap(BaseModel):
    name: str
    error: str = Field(description="Why the map's files cannot be read.")


class MapList(BaseModel):
    maps: list[MapInfo]
    skipped: list[SkippedMap] = Field(
        default_factory=list, description="User maps left out: their files cannot be read."
    )


class MapGrid(BaseModel):
    encoding: Literal["rle"]
    rows: int
    cols: int
    order: str
    values: dict[str, int]
    rle: list[int] = Field(description="value, count, value, count, ... over the cells in order")


class MapDetail(MapInfo):
    grid: MapGrid
    meta: dict[str, Any]


class Artifact(BaseModel):
    name: str
    size: int
    modified: str


class ArtifactList(BaseModel):
    run_id: str
    artifacts: list[Artifact]


class MetricSeries(BaseModel):
    step: list[int]
    episode: list[int]
    value: list[float | None]


class Metrics(BaseModel):
    run_id: str
    definitions: dict[str, str]
    series: dict[str, MetricSeries]


class KindInfo(BaseModel):
    """One entry of ``soda_lab.runs.kinds.KINDS`` (``KindSpec.info``)."""

    kind: str
    label: str = Field(description="What the robot does, for a menu.")
    hint: str = Field(description="What a first-time user needs to know (thesis defaults).")
    default_speed: str
    pausable: bool = Field(description="Takes pause (and so starts paused on request).")
    steppable: bool = Field(description="Takes single primitive steps while paused.")
    speed_control: bool = Field(description="Takes speed changes.")
    chooses_map: bool = Field(description="The new-run form offers a map (else the kind's own).")
    gng_source: bool = Field(description="Its finished runs can be a later run's gng_run.")
    a1_conditions: list[str] = Field(
        default_factory=list,
        description="The navigate conditions whose finished runs can be its a1_run.",
    )
    headline: str = Field(
        description="What a run does, in a few words: a template over its config's keys, "
        "e.g. '{which} ({scale})'."
    )
    params_schema: dict[str, Any]
    defaults: dict[str, Any]


class KindList(BaseModel):
    kinds: list[KindInfo]


class CompareRun(BaseModel):
    id: str
    kind: str
    map: str
    seed: int
    status: RunStatus
    name: str | None
    tags: list[str]
    condition: str | None = Field(
        None, description="navigate: A1, TF or A0; options: tf, hc or a1."
    )
    group: str = Field(
        description="The runs of one group share kind, map and params (seed and gng_run aside)."
    )


class CompareSeries(BaseModel):
    x: list[int] = Field(description="The episodes (or steps) where any of the runs has a value.")
    values: dict[str, list[float | None]] = Field(
        description="run id -> its (smoothed) value at each x, null where it has none."
    )


class CompareGroup(BaseModel):
    group: str
    runs: list[str]
    series: dict[str, dict[str, list[float | None]]] = Field(
        description="key -> {'mean', 'se', 'n'} at each x of the key's series: mean over the group's runs with a value there, s.e. = sample std / sqrt(n) (null for n < 2)."
    )


class Compare(BaseModel):
    by: Literal["episode", "step"]
    smooth: int
    runs: list[CompareRun]
    keys: list[str] = Field(
        description="The metric keys every compared run logged (or those asked for)."
    )
    definitions: dict[str, str]
    series: dict[str, CompareSeries]
    groups: list[CompareGroup]


class GreedyEpisode(BaseModel):
    run_id: str
    condition: str
    steps: int = Field(description="Primitive steps of the episode.")
    decisions: int = Field(
        description="Actions the navigation learner chose (A1/TF actions, or A0 steps)."
    )
    success: bool
    reward: float
    poses: list[list[float]] = Field(
        description="Pose rows [x m, y m, theta_deg] (``Pose.row``): the start, then after "
        "each step."
    )
    decision_steps: list[int] = Field(description="Index into poses where each decision began.")
    hc_steps: list[int] = Field(
        description="Index into poses where each A1 action's HC climb began (-1: none)."
    )
    start: Pose
    goal: list[float] = Field(description="The goal point [x m, y m].")
    goal_radius: float


class SceneView(_Strict):
    top_down: bool = Field(
        True, description="Every viewer's camera straight down, fitted to the map, and kept so."
    )


class ScenePlacesRequest(_Strict):
    run_id: str = Field(pattern=RUN_ID_PATTERN)
    show: bool = Field(
        True,
        description="true: watch the run and overlay its A2 places, path segments and "
        "gateways; false: remove the overlay.",
    )


class ScenePlaces(BaseModel):
    places_run: str | None = Field(
        description="The run whose overlay the scene holds (drawn while the scene shows "
        "that run); null: none."
    )
    places: int = Field(0, description="Places drawn (dots, one colour each).")
    paths: int = Field(0, description="Path segments drawn (cyan lines).")
    gateways: int = Field(0, description="Gateways drawn (yellow squares).")
    definition: str | None = Field(None, description="How the abstraction was built.")


class SceneWatch(BaseModel):
    run_id: str | None = Field(
        description="The run whose state the scene shows now (null: none yet). Every viewer "
        "sees the same scene: another tab's watch changes it."
    )
    snapshot_step: int | None = Field(
        None,
        description="The primitive-step count of the snapshot shown (null: none). Once a "
        "run has ended and is watched, its final progress.steps.",
    )
    watched: str | None = Field(
        None,
        description="The run the scene was told to show (POST /api/scene/watch, or the "
        "newest started run); run_id follows it as soon as that run has a snapshot.",
    )
    scene: bool = Field(description="Whether this server has a live scene at all.")
    snapshots_fed: int = Field(0, description="Snapshots handed to the scene so far.")
    places_run: str | None = Field(
        None,
        description="The run whose A2 overlay the scene holds (POST /api/scene/places), "
        "drawn while that run is shown; null: none.",
    )
