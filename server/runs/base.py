"""The interface every lab run kind implements, and its checkpoint folders (see ``soda_lab.runs.worker``)."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Generator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from soda.sim.grid import OccupancyGrid

SNAPSHOT_HZ = 30.0
PROGRESS_HZ = 10.0
TARGET_CHUNK_S = 1.0 / 30.0
"""Wall time aimed at per chunk at speed ``max``: controls and snapshots stay at ~30 Hz."""
PROTOTYPES_EVERY_S = 2.0
"""Seconds between two copies of the GNG's prototypes riding on a snapshot (the gallery)."""
CHECKPOINT_FORMAT = "soda-lab-checkpoint"
CHECKPOINT_VERSION = 1
TOP_N = 3  # Top-3 as the TF options use (Sec. 5.1)


# ------------------------------------------------------------------------------------------
# Run kinds
# ------------------------------------------------------------------------------------------


class LabRun:
    """The interface every kind implements (see the module docstring)."""

    kind: ClassVar[str] = ""
    definitions: ClassVar[dict[str, str]] = {}

    def __init__(self, run_id: str, grid: OccupancyGrid, seed: int, params: Any, run_dir: Path):
        self.run_id = run_id
        self.grid = grid
        self.seed = int(seed)
        self.params = params
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.steps = 0
        self.episodes = 0
        self.total = int(getattr(params, "steps", 0))
        self.wall_s = 0.0  # seconds spent in step_chunk, summed over resumes

    def done(self) -> bool:
        return self.steps >= self.total

    def checkpoint_step(self) -> int:
        """The step count of the state ``checkpoint`` writes now (names the folder)."""
        return self.steps

    @classmethod
    def check_request(
        cls, params: Any, map_name: str, load_grid: Callable[[], OccupancyGrid], lookup: Any
    ) -> tuple[list[str], str] | None:
        """Checks at creation that need the lab (maps, other runs): ``(loc under the body,
        message)`` of the first problem, or None. ``lookup(run_id)`` gives ``(row, run
        folder)`` of a run of this lab, or None."""
        return None

    def close(self) -> None:
        """End helper threads and child processes (the worker is about to exit)."""

    def needs_hard_exit(self) -> bool:
        """True when a thread that cannot be joined is still running (``main`` then ends the
        process with ``os._exit`` once everything is delivered)."""
        return False

    def step_chunk(self, n: int) -> None:
        raise NotImplementedError

    def progress(self) -> dict[str, Any]:
        """``at`` is the worker's clock (epoch s) when these counts were read."""
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "total": self.total,
            "at": time.time(),
        }

    def take_metrics(self) -> list[dict[str, Any]]:
        return []

    def snapshot(self) -> dict[str, Any]:
        raise NotImplementedError

    def scene_snapshot(self, world: Any = None, **fields: Any) -> dict[str, Any]:
        """The scene snapshot every kind sends (the one place its keys are listed): the run,
        its counters, the robot of ``world`` (a ``BatchWorld``; None: no robot), and
        ``fields`` over the defaults of the rest (nothing learned to show)."""
        return {
            "run_id": self.run_id,
            "kind": self.kind,
            "map": self.grid.name,
            "steps": self.steps,
            "episodes": self.episodes,
            "pose": None if world is None else [float(v) for v in world.poses[0]],
            "ranges": [] if world is None else world.ranges[0].tolist(),
            "stall": False if world is None else bool(world.stall[0]),
            "winner": None,
            "top_n": [],
            "gng": None,
            "curves": None,
            "option": None,
            "dstates": [],
            **fields,
        }

    def checkpoint(self, folder: Path) -> None:
        raise NotImplementedError

    def restore(self, folder: Path) -> None:
        raise NotImplementedError

    def finish(self, status: str) -> None:
        pass

    def prototypes(self) -> dict[str, Any] | None:
        """``{"weights": (n, dim) float32, "ids": [n ints]}`` for the scene's gallery, or None."""
        return None

    def warm_up(self) -> None:
        """Run every compiled kernel once on scratch copies (numba compiles on first call,
        seconds when its cache is cold), so that controls answer promptly afterwards."""


class StepDriver:
    """Takes a library stepper (a generator that takes one primitive step per ``next()``:
    ``soda.learn.options.OptionSteps``, ``NavigationAgent.episode_steps``, ...) a granted
    number of steps at a time, in the worker's own thread: ``advance(n)`` is exactly n
    primitive steps (fewer only when the stepper ends), also in the middle of an option,
    and ``on_step(result)`` sees each one. What the stepper does after the last granted
    step (an option's backup, an episode's end) runs when the next grant begins."""

    def __init__(self, steps: Generator[Any, None, Any], on_step: Callable[[Any], None]):
        self._steps = steps
        self._on_step = on_step
        self.finished = False

    def advance(self, n: int) -> int:
        """Take up to ``n`` primitive steps; returns how many were taken."""
        taken = 0
        while taken < n and not self.finished:
            try:
                res = next(self._steps)
            except StopIteration:
                self.finished = True
                break
            taken += 1
            self._on_step(res)
        return taken

    def close(self) -> None:
        self._steps.close()


def on_phase(
    steps: Generator[Any, None, Any], progress: Any, begin_hc: Callable[[Any], None]
) -> Generator[Any, None, Any]:
    """Forward an A1 action's stepper (``HighLevelActions.steps`` with ``progress``),
    calling ``begin_hc(progress)`` once, before the first step of its HC part is seen."""
    seen_hc = False
    try:
        while True:
            res = next(steps)
            if not seen_hc and progress.phase == "HC":
                seen_hc = True
                begin_hc(progress)
            yield res
    except StopIteration as stop:
        return stop.value
    finally:
        steps.close()


def finite(x: float | None) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def last_100(records: list[dict[str, Any]], fields: dict[str, str]) -> dict[str, float] | None:
    """The means over the last 100 episode records of a run's summary (``last_100`` in its
    JSON): ``fields`` maps each output name to the record key it averages (None: no records)."""
    last = records[-100:]
    if not last:
        return None
    return {name: float(np.mean([r[key] for r in last])) for name, key in fields.items()}


def write_state_json(
    folder: Path,
    run: LabRun,
    extra: dict[str, Any],
    steps: int | None = None,
    episodes: int | None = None,
) -> None:
    doc = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "kind": run.kind,
        "steps": run.steps if steps is None else int(steps),
        "episodes": run.episodes if episodes is None else int(episodes),
        "wall_s": run.wall_s,
        "extra": extra,
    }
    (folder / "state.json").write_text(json.dumps(doc, indent=2) + "\n")


def read_state_json(folder: Path, kind: str) -> dict[str, Any]:
    doc = json.loads((folder / "state.json").read_text())
    if doc.get("format") != CHECKPOINT_FORMAT or doc.get("version") != CHECKPOINT_VERSION:
        raise RuntimeError(f"{folder}: not a {CHECKPOINT_FORMAT} v{CHECKPOINT_VERSION} folder")
    if doc.get("kind") != kind:
        raise RuntimeError(f"{folder}: a checkpoint of a {doc.get('kind')} run, not {kind}")
    return doc


# ------------------------------------------------------------------------------------------
# Checkpoint folders (plumbing)
# ------------------------------------------------------------------------------------------


def latest_checkpoint(run_dir: Path) -> tuple[Path, int] | None:
    """(folder, steps) of the newest complete checkpoint, or None."""
    pointer = Path(run_dir) / "checkpoints" / "latest.json"
    try:
        doc = json.loads(pointer.read_text())
        folder = pointer.parent / doc["dir"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return (folder, int(doc["steps"])) if folder.is_dir() else None


def write_checkpoint(run: LabRun) -> int:
    """Write a checkpoint of ``run`` now; returns its step. Atomic: folder rename + pointer."""
    root = run.run_dir / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    step = run.checkpoint_step()
    name = f"step-{step:012d}"
    final = root / name
    if not final.is_dir():
        tmp = root / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        run.checkpoint(tmp)
        os.rename(tmp, final)
    pointer_tmp = root / ".latest.json.tmp"
    pointer_tmp.write_text(json.dumps({"dir": name, "steps": step}) + "\n")
    os.replace(pointer_tmp, root / "latest.json")
    for old in root.iterdir():
        if old.is_dir() and old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return step
