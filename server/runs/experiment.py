"""Run kind ``experiment``: any ``soda experiment`` run inside a lab worker."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import threading
import time
import traceback
from pathlib import Path
from typing import Any, ClassVar

from soda_lab.params import EXPERIMENT_MAPS, ExperimentParams
from soda_lab.runs.base import (
    TARGET_CHUNK_S,
    LabRun,
    read_state_json,
    write_state_json,
)


class _ExperimentProgress:
    """The experiments' progress protocol (``gng``, ``start``, ``advance``) -> counters."""

    def __init__(self) -> None:
        self.phase = "starting"
        self.gng_step = 0
        self.gng_total = 0
        self.episodes = 0
        self.total = 0

    def gng(self, step: int, total: int) -> None:
        self.phase = "gng"
        self.gng_step, self.gng_total = int(step), int(total)

    def start(self, total: int) -> None:
        self.phase = "episodes"
        self.total = int(total)

    def advance(self, n: int) -> None:
        self.episodes += int(n)


def run_soda_experiment(
    which: str, scale: str, seed: int, workers: int, out: Path, progress: Any, log: Any = None
) -> dict[str, Any]:
    """``soda experiment WHICH --scale --seed --workers --out`` without the printing."""
    if which in ("tf", "hc"):
        from soda.experiments import e5_1_trajectory_following as e51
        from soda.experiments import e5_2_hill_climbing as e52

        kw = {"seed": seed, "workers": workers, "scale": scale, "progress": progress}
        if which == "tf":
            return e51.run_tf_experiment(e51.SCALES[scale], out, **kw)
        return e52.run_hc_experiment(e52.SCALES[scale], out, log=log, **kw)
    import argparse

    from soda.experiments import nav_commands

    args = argparse.Namespace(
        which=which,
        scale=scale,
        seed=seed,
        workers=workers,
        out=out,
        backend="local",
        address=None,
        routes=None,
        conditions=None,
        gng=None,
    )
    return nav_commands.run_experiment(args, progress)


class ExperimentRun(LabRun):
    """``experiment``: ``soda experiment WHICH`` run in this worker (a helper thread), into
    the run folder: results.json, the figures, the experiment's caches. Progress: the
    experiment's own (GNG exploration steps as ``steps``, finished episodes of all its
    conditions as ``episodes`` of ``episodes_total``). No robot is shown (the snapshot
    carries the map and the progress). Pause, step and speed are refused (409): an
    experiment runs to its end as fast as it can; ``stop`` ends it (its child processes
    are terminated). A resumed (interrupted) experiment starts again in the same folder."""

    kind = "experiment"
    params_model = ExperimentParams
    definitions: ClassVar[dict[str, str]] = {
        "episodes_done": "episodes (option runs, navigation episodes) the experiment has finished, over all its conditions",
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        self._progress = _ExperimentProgress()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._result: dict[str, Any] | None = None
        self._metrics: list[dict[str, Any]] = []
        self._last_metric = -1.0
        self.restarts = 0

    @classmethod
    def check_request(cls, params, map_name, load_grid, lookup):
        want = EXPERIMENT_MAPS.get(params.which)
        if want is not None and map_name != want:
            return ["map"], f"experiment {params.which!r} runs on map {want!r} (leave map out)"
        return None

    def _main(self) -> None:
        p: ExperimentParams = self.params
        log_path = self.run_dir / "experiment.log"

        def log(text: str) -> None:
            with open(log_path, "a") as fh:
                fh.write(str(text) + "\n")

        try:
            self._result = run_soda_experiment(
                p.which, p.scale, self.seed, p.workers, self.run_dir, self._progress, log
            )
        except BaseException as exc:
            self._error = exc
            with contextlib.suppress(OSError):
                (self.run_dir / "experiment-error.txt").write_text(traceback.format_exc())

    def done(self) -> bool:
        t = self._thread
        return t is not None and not t.is_alive() and self._error is None

    def step_chunk(self, n: int) -> None:
        t0 = time.perf_counter()
        if self._thread is None:
            self._thread = threading.Thread(target=self._main, name="soda-experiment", daemon=True)
            self._thread.start()
        self._thread.join(timeout=TARGET_CHUNK_S)
        pr = self._progress
        self.steps = pr.gng_step
        self.episodes = pr.episodes
        now = time.monotonic()
        if pr.episodes and (now - self._last_metric >= 1.0 or not self._thread.is_alive()):
            if not self._metrics or self._metrics[-1]["value"] != pr.episodes:
                self._metrics.append(
                    {
                        "step": self.steps,
                        "episode": pr.episodes,
                        "key": "episodes_done",
                        "value": pr.episodes,
                    }
                )
            self._last_metric = now
        self.wall_s += time.perf_counter() - t0
        if self._error is not None:
            err = self._error
            raise RuntimeError(
                f"soda experiment {self.params.which} failed: {type(err).__name__}: {err}"
            ) from err

    def take_metrics(self) -> list[dict[str, Any]]:
        rows, self._metrics = self._metrics, []
        return rows

    def progress(self) -> dict[str, Any]:
        pr = self._progress
        return {
            **super().progress(),
            "total": pr.gng_total,
            "phase": "done" if self.done() else pr.phase,
            "episodes_total": pr.total,
            "which": self.params.which,
            "scale": self.params.scale,
        }

    def snapshot(self) -> dict[str, Any]:
        return self.scene_snapshot()  # no robot: the experiment's agents run in its pool

    def checkpoint(self, folder: Path) -> None:
        write_state_json(folder, self, {"restarts": self.restarts, "phase": self._progress.phase})

    def restore(self, folder: Path) -> None:
        st = read_state_json(folder, self.kind)
        self.wall_s = st["wall_s"]
        self.restarts = int(st["extra"].get("restarts", 0)) + 1  # it starts again

    def close(self) -> None:
        """Terminate the experiment's child processes (its pool, its manager)."""
        if self._thread is not None and self._thread.is_alive():
            for child in multiprocessing.active_children():
                with contextlib.suppress(Exception):
                    child.terminate()
            for child in multiprocessing.active_children():
                with contextlib.suppress(Exception):
                    child.join(timeout=2)

    def needs_hard_exit(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def finish(self, status: str) -> None:
        if status == "finished" and self._error is not None:
            raise RuntimeError(f"soda experiment failed: {self._error}") from self._error
        self.close()
        p: ExperimentParams = self.params
        res = self._result or {}
        summary = {
            "kind": self.kind,
            "which": p.which,
            "scale": p.scale,
            "seed": self.seed,
            "workers": p.workers,
            "status": status,
            "experiment": res.get("experiment"),
            "episodes": self._progress.episodes,
            "episodes_total": self._progress.total,
            "figures": res.get("figures", []),
            "must_show": res.get("must_show"),
            "restarts": self.restarts,
            "wall_s": self.wall_s,
            "command": f"soda experiment {p.which} --scale {p.scale} --seed {self.seed} --workers {p.workers} --out {self.run_dir}",
        }
        (self.run_dir / "experiment.json").write_text(
            json.dumps(summary, indent=2, default=str) + "\n"
        )
