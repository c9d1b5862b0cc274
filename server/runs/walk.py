"""Run kinds ``walk`` and ``explore``: one robot's random A0 walk, optionally training a GNG (Sec. 4.2)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from soda_lab.params import ExploreParams, WalkParams
from soda_lab.runs.base import (
    TOP_N,
    LabRun,
    finite,
    read_state_json,
    write_state_json,
)

from soda.learn.explore import DEFINITIONS as EXPLORE_DEFINITIONS
from soda.learn.explore import HISTORY_KEYS, ExploreConfig, Explorer, map_walk, random_actions
from soda.learn.features import top_n_indices
from soda.learn.gng import HomeostaticGNG
from soda.sim.grid import FREE
from soda.sim.motor import A0
from soda.sim.poses import default_start, sample_free_poses
from soda.sim.world import BatchWorld

CURVE_POINTS = 1000
"""Most records an explore run's live curves carry (a longer history is thinned evenly)."""

COVERAGE_CELL_M = 1.0
"""Side of the floor cells ``trail_coverage`` counts, metres."""


def trail_coverage(grid: Any, poses: np.ndarray, cell_m: float = COVERAGE_CELL_M) -> float:
    """Fraction of the floor the walk has reached: over the map's ``cell_m`` squares that
    are at least half free, the share holding a pose of the trail (dimensionless, [0, 1]).
    The trail keeps a pose every ``pose_every`` steps (at most 2.5 m apart at the default
    100), so a square crossed between two poses may be missed: a slight underestimate."""
    k = max(1, round(cell_m / grid.resolution))
    rows, cols = grid.cells.shape
    nr, nc = -(-rows // k), -(-cols // k)
    free = np.zeros((nr * k, nc * k), bool)
    free[:rows, :cols] = grid.cells == FREE
    floor = free.reshape(nr, k, nc, k).mean(axis=(1, 3)) >= 0.5
    n_floor = int(floor.sum())
    if n_floor == 0 or len(poses) == 0:
        return 0.0
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    c = ((p[:, 0] - grid.origin[0]) / (grid.resolution * k)).astype(np.int64)
    r = ((p[:, 1] - grid.origin[1]) / (grid.resolution * k)).astype(np.int64)
    ok = (r >= 0) & (r < nr) & (c >= 0) & (c < nc)
    seen = np.zeros_like(floor)
    seen[r[ok], c[ok]] = True
    return float((seen & floor).sum() / n_floor)


class _RandomWalk(LabRun):
    """Shared by explore and walk: one robot wandering over A0 with the explore module's
    actions (``floor(4 u)``, u keyed on (seed, robot 0, step): the walk is a pure function of
    the seed and the step, whatever the chunking)."""

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        self.world = BatchWorld(grid, seed=self.seed)
        if params.start == "map":
            pose = np.array([default_start(grid)])
        else:
            pose = sample_free_poses(grid, 1, self.world.robot.radius + 0.05, seed=self.seed)
        self.world.reset(pose)
        self.action_vel = self.world.motor.velocities(A0)  # (4, 2) [v m/s, w rad/s]
        self.trail: list[np.ndarray] = [self.world.poses[0].copy()]
        self._metrics: list[dict[str, Any]] = []

    def warm_up(self) -> None:
        scratch = BatchWorld(self.grid, seed=self.seed)
        scratch.reset(self.world.poses.copy())
        v = self.action_vel[[0, 2]][:, None, :]
        self._scratch_scans = scratch.rollout(v, record=True)[:, 0, :].astype(np.float64)
        scratch.step(v[0])
        random_actions(self.seed, 0, 0, 2, len(self.action_vel))

    def _velocities(self, n: int) -> np.ndarray:
        acts = random_actions(self.seed, 0, self.steps, n, len(self.action_vel))
        return self.action_vel[acts][:, None, :]

    def progress(self) -> dict[str, Any]:
        """Adds ``coverage``: ``trail_coverage`` of the trail so far (recomputed as it grows)."""
        n = len(self.trail)
        if getattr(self, "_coverage_at", None) != n:
            self._coverage_at = n
            self._coverage = trail_coverage(self.grid, np.asarray(self.trail))
        return {**super().progress(), "coverage": round(self._coverage, 4)}

    def _boundary(self, n: int) -> int:
        """Steps to take now: at most n, cut at the next trail pose and metric record."""
        p = self.params
        return max(
            1,
            min(
                n,
                self.total - self.steps,
                p.pose_every - self.steps % p.pose_every,
                p.history_every - self.steps % p.history_every,
            ),
        )

    def _after_steps(self) -> None:
        if self.steps % self.params.pose_every == 0:
            self.trail.append(self.world.poses[0].copy())

    def take_metrics(self) -> list[dict[str, Any]]:
        rows, self._metrics = self._metrics, []
        return rows

    def _record(self, values: dict[str, float]) -> None:
        for key, value in values.items():
            self._metrics.append(
                {"step": self.steps, "episode": self.episodes, "key": key, "value": value}
            )

    def _world_state(self) -> dict[str, np.ndarray]:
        w = self.world
        return {
            "poses": w.poses.copy(),
            "world_steps": w.steps.copy(),
            "ranges": w.ranges.copy(),
            "stall": w.stall.copy(),
            "trail": np.array(self.trail).reshape(-1, 3),
        }

    def _restore_world(self, z: Any) -> None:
        w = self.world
        w.reset(z["poses"])
        # After reset: it may consume a counter value for its scan; the saved one is exact.
        w.steps[:] = z["world_steps"]
        w.ranges[:] = z["ranges"]
        w.stall[:] = z["stall"]
        self.trail = list(np.asarray(z["trail"]).reshape(-1, 3))

    def _draw(self, title: str) -> None:
        if not self.params.figures:
            return
        from soda.sim.render import render_map

        w = self.world
        render_map(
            self.grid,
            self.run_dir / "trail.png",
            poses=[w.poses[0].tolist()],
            trail=np.array(self.trail),
            scan={"pose": w.poses[0].tolist(), "ranges": w.ranges[0]},
            title=title,
        )


class WalkRun(_RandomWalk):
    """``walk``: the random walk alone (no learning), for demos and for watching the robot."""

    kind = "walk"
    params_model = WalkParams
    definitions: ClassVar[dict[str, str]] = {
        "stalls": "primitive steps so far whose move was blocked and reverted (stall bit)",
        "stall_fraction": "stalled steps / steps over the last history_every steps",
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        self.stalls = 0
        self._window_stalls = 0
        self._window_steps = 0

    def step_chunk(self, n: int) -> None:
        t0 = time.perf_counter()
        left = min(n, self.total - self.steps)
        while left > 0:
            k = self._boundary(left)
            for v in self._velocities(k):
                # One compiled step at a time: the stall bit of every step is counted.
                r = self.world.step(v)
                s = int(r.stall[0])
                self.stalls += s
                self._window_stalls += s
            self.steps += k
            self._window_steps += k
            left -= k
            self._after_steps()
            if self.steps % self.params.history_every == 0 or self.done():
                self._record(
                    {
                        "stalls": self.stalls,
                        "stall_fraction": self._window_stalls / max(1, self._window_steps),
                    }
                )
                self._window_stalls = self._window_steps = 0
        self.wall_s += time.perf_counter() - t0

    def progress(self) -> dict[str, Any]:
        return {**super().progress(), "stalls": self.stalls}

    def snapshot(self) -> dict[str, Any]:
        return self.scene_snapshot(self.world)

    def checkpoint(self, folder: Path) -> None:
        np.savez(folder / "state.npz", **self._world_state())
        write_state_json(
            folder,
            self,
            {
                "stalls": self.stalls,
                "window_stalls": self._window_stalls,
                "window_steps": self._window_steps,
            },
        )

    def restore(self, folder: Path) -> None:
        st = read_state_json(folder, self.kind)
        with np.load(folder / "state.npz", allow_pickle=False) as z:
            self._restore_world(z)
        self.steps, self.episodes, self.wall_s = st["steps"], st["episodes"], st["wall_s"]
        self.stalls = st["extra"]["stalls"]
        self._window_stalls = st["extra"]["window_stalls"]
        self._window_steps = st["extra"]["window_steps"]

    def finish(self, status: str) -> None:
        summary = {
            "kind": self.kind,
            "map": self.grid.name,
            "seed": self.seed,
            "status": status,
            "steps": self.steps,
            "steps_requested": self.total,
            "stalls": self.stalls,
            "final_pose": [float(v) for v in self.world.poses[0]],
            "wall_s": self.wall_s,
        }
        (self.run_dir / "walk.json").write_text(json.dumps(summary, indent=2) + "\n")
        self._draw(f"{self.grid.name}: random walk, {self.steps} steps ({status})")


class ExploreRun(_RandomWalk):
    """``explore``: Sec. 4.2's random walk training a Homeostatic-GNG on every scan.

    The library's own ``soda.learn.explore.Explorer`` (what ``explore()`` and ``soda
    explore`` run), stepped in the chunks the worker chooses: the walk, the network, the
    history records and the coverage samples are the library's whatever the chunking.
    """

    kind = "explore"
    params_model = ExploreParams
    definitions: ClassVar[dict[str, str]] = {
        k: v for k, v in EXPLORE_DEFINITIONS.items() if k not in ("trail", "coverage_error")
    } | {
        "wall_s": "seconds the worker spent stepping (simulator + GNG) so far",
    }

    def __init__(self, run_id, grid, seed, params, run_dir):
        super().__init__(run_id, grid, seed, params, run_dir)
        self.config: ExploreConfig = params.to_config(self.seed, map_walk(grid))  # validates
        self.explorer = Explorer(grid, self.config)
        self.world = self.explorer.world
        self.trail = self.explorer.trail
        self._records_sent = 0  # history records already turned into metrics

    @property
    def gng(self) -> HomeostaticGNG | None:
        return self.explorer.gng

    @property
    def stopped_early(self) -> bool:
        return self.explorer.stopped_early

    def _last(self, key: str) -> float | None:
        col = self.explorer.history[key]
        return finite(col[-1]) if col else None

    def done(self) -> bool:
        return self.explorer.done()

    def step_chunk(self, n: int) -> None:
        t0 = time.perf_counter()
        self.explorer.advance(min(n, self.total - self.steps))
        self.steps = self.explorer.steps
        h = self.explorer.history
        for k in range(self._records_sent, len(h["step"])):
            for key in HISTORY_KEYS[1:]:  # every column but the step
                self._metrics.append(
                    {"step": int(h["step"][k]), "episode": 0, "key": key, "value": h[key][k]}
                )
        self._records_sent = len(h["step"])
        self.wall_s += time.perf_counter() - t0

    def progress(self) -> dict[str, Any]:
        g = self.gng
        return {
            **super().progress(),
            "units": g.n_units if g else 0,
            "edges": g.n_edges if g else 0,
            "units_added": g.units_added if g else 0,
            "quantisation_error": self._last("quantisation_error"),
            "stopped_early": self.stopped_early,
        }

    def snapshot(self) -> dict[str, Any]:
        snap = self.scene_snapshot(self.world)
        g = self.gng
        if g is not None:
            W = g.weights_of_alive
            ids = g.unit_ids
            y = np.ascontiguousarray(self.world.ranges[0], dtype=np.float64)
            rows = top_n_indices(W, ids, y, TOP_N)
            snap["top_n"] = [int(ids[r]) for r in rows]
            snap["winner"] = snap["top_n"][0] if len(rows) else None
            snap["gng"] = {
                "units": g.n_units,
                "edges": g.n_edges,
                "error": self._last("quantisation_error"),
            }
        h = self.explorer.history
        if h["step"]:  # the live curves: units and quantisation error at each record
            stride = max(1, math.ceil(len(h["step"]) / CURVE_POINTS))
            pick = list(range(len(h["step"]) - 1, -1, -stride))[::-1]  # the last one kept
            snap["curves"] = {
                "x": [int(h["step"][i]) for i in pick],
                "x_label": "step",
                "units": [int(h["units"][i]) for i in pick],
                "quantisation_error": [finite(h["quantisation_error"][i]) for i in pick],
            }
        return snap

    def warm_up(self) -> None:
        super().warm_up()
        scans = self._scratch_scans
        g = HomeostaticGNG(scans.shape[1], self.config.gng, seed=self.seed, init_weights=scans)
        g.train(scans)
        g.quantisation_error(scans, relative=True)
        top_n_indices(g.weights_of_alive, g.unit_ids, scans[0], TOP_N)

    def prototypes(self) -> dict[str, Any] | None:
        g = self.gng
        if g is None:
            return None
        return {"weights": g.weights_of_alive.astype(np.float32), "ids": g.unit_ids.tolist()}

    def checkpoint(self, folder: Path) -> None:
        if self.gng is not None:
            self.gng.save(folder / "gng", provenance={"run_id": self.run_id})
        arrays, doc = self.explorer.state()
        np.savez(folder / "state.npz", **arrays)
        write_state_json(folder, self, {"explorer": doc, "records_sent": self._records_sent})

    def restore(self, folder: Path) -> None:
        st = read_state_json(folder, self.kind)
        gng = HomeostaticGNG.load(folder / "gng") if (folder / "gng.json").is_file() else None
        with np.load(folder / "state.npz", allow_pickle=False) as z:
            try:
                self.explorer.restore(z, st["extra"]["explorer"], gng)
            except ValueError as exc:
                raise RuntimeError(f"checkpoint {folder}: {exc}") from None
        self.steps, self.episodes, self.wall_s = st["steps"], st["episodes"], st["wall_s"]
        self._records_sent = int(st["extra"]["records_sent"])

    def finish(self, status: str) -> None:
        g = self.gng
        ex = self.explorer
        summary: dict[str, Any] = {
            "kind": self.kind,
            "map": self.grid.name,
            "seed": self.seed,
            "status": status,
            "steps": self.steps,
            "steps_requested": self.total,
            "stopped_early": ex.stopped_early,
            "reason": ex.reason,
            "stop_after": self.config.stop_after,
            "wall_s": self.wall_s,
            "definitions": dict(EXPLORE_DEFINITIONS),
        }
        if g is not None:
            g.save(
                self.run_dir / "gng",
                provenance={"run_id": self.run_id, "map": self.grid.name, "seed": self.seed},
            )
            res = ex.result()
            summary |= {
                "units": g.n_units,
                "edges": g.n_edges,
                "units_added": g.units_added,
                "units_deleted": g.units_deleted,
                "last_growth_step": g.last_growth_step,
                "quantisation_error": self._last("quantisation_error"),
                "growth_statistic": self._last("growth_statistic"),
                "coverage_error": finite(res.coverage_error),
                "visited_fraction": finite(res.visited_fraction),
                "mean_edge_length_m": finite(g.mean_edge_length),
            }
        (self.run_dir / "explore.json").write_text(json.dumps(summary, indent=2) + "\n")
        np.save(self.run_dir / "trail.npy", np.array(self.trail))
        units = g.n_units if g else 0
        self._draw(f"{self.grid.name}: exploration, {self.steps} steps, {units} units ({status})")
