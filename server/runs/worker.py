"""One run in one spawned process: the stepping loop, its controls and its checkpoints.

Each kind of run is a class (its ``soda_lab.runs.kinds.KINDS`` entry names it) with the same small interface
(``LabRun``): ``step_chunk(n)`` advances exactly ``n`` primitive steps (fewer only at the
end), ``checkpoint(folder)`` / ``restore(folder)`` save and load everything that determines
the future, ``snapshot()`` is what a viewer sees, ``progress()`` what the run list shows,
``take_metrics()`` the rows logged since the last call, ``finish(status)`` the final
artifacts. ``main`` drives any of them. Optional hooks: ``checkpoint_step()`` (the step
the state a checkpoint writes belongs to), ``check_request`` (what the app checks at
creation beyond the params model), ``close()`` (end helper threads and child processes
before the worker exits). Which controls a kind refuses is its ``soda_lab.runs.kinds`` entry's.

Kinds: ``walk`` and ``explore`` (random walks), ``options`` (TF / HC / A1 option training on
a frozen GNG, ``OptionsRun``: the options' own blocking ``run`` executes in a helper thread
that takes primitive steps only when granted, so chunks, pacing and single steps are exact
primitive steps), ``navigate`` (one navigation agent, A1 / TF / A0, learning a start ->
goal task, ``NavigateRun``: the agent's episode loop runs behind the same gate, so its
steps are exact primitive steps too), ``experiment`` (one ``soda experiment`` in a helper
thread; pause, step and speed are refused, stop ends it).

The protocol with the server (``soda_lab.runs.manager``), all through ``multiprocessing`` queues:

- control (server -> worker, unbounded, few messages): ``{"cmd": "pause" | "resume" |
  "step" | "speed" | "stop" | "shutdown", "seq": int, "speed": "x1" | "x10" | "max"}``,
  read between chunks (chunks are kept near 1/30 s, so a command takes effect within about
  that). Every command is answered by an ``ack`` carrying ``seq``, the status and the
  progress *after* it took effect (``step``: after the one step).
- status (worker -> server, bounded): ``started``, ``progress`` (coalesced: only the latest
  is kept while the queue is full), ``metrics``, ``checkpoint``, ``ack``, ``heartbeat``,
  ``done`` (status ``finished`` | ``stopped`` | ``failed`` | ``interrupted``). Sent with
  ``put_nowait``; what does not fit waits in an outbox for the next chunk, so the learner
  never blocks on the server.
- snapshots (worker -> viewer): a ``soda_lab.scene.channel`` pipe, at most ``SNAPSHOT_HZ``
  a second, latest wins (a helper thread writes the newest; learning never waits for a
  viewer). The dict is the scene contract (``soda_lab.scene.scene``); every ``PROTOTYPES_EVERY_S``
  (and with the last one) the GNG's prototypes ``{"weights": (n, 180) float32, "ids":
  [...]}`` ride along for the scene's gallery. When the run ends, for whatever reason, its
  last snapshot and prototypes are also written to ``final-snapshot.json`` in the run
  folder: watching an ended run shows exactly that.

Speed: ``x1`` paces the loop at 10 primitive steps per second (one step is 0.1 s of robot
time), ``x10`` at 100, ``max`` runs chunks back to back.

Checkpoints (``DATA/runs/<id>/checkpoints/step-<N>/`` plus ``latest.json`` naming the newest,
N = ``checkpoint_step()``;
written to a temporary folder and renamed, so a crash leaves the previous one intact): on a
schedule (``checkpoint_every_s``), on pause, stop and shutdown. Resuming is bit-identical
for ``explore`` and ``walk``: actions and noise are pure functions of (seed, step), the
world's poses and step counters and the GNG's full state (``HomeostaticGNG.save``) are
stored exactly, and chunk sizes do not change results. Only ``wall_s`` differs. ``options``
and ``navigate`` checkpoints hold the state at the end of the last finished episode (so N
may be below the run's step count); resuming replays the episode in progress
bit-identically. ``experiment``
checkpoints only mark the run: a resumed experiment starts again in its folder, where the
experiments reuse what they cached (E5: the GNG; E6: finished and checkpointed agents).

The worker dies with the server: between chunks (and while paused, at least every 0.25 s)
it checks that its parent is still the server process; if not, it exits at once, without a
checkpoint (the metrics since the last one may not have reached the dead server, so the
resumed run starts from the checkpoint the server recorded and logs them again). It ignores SIGINT (Ctrl-C reaches the whole process group; the server then tells its
workers to stop) and treats SIGTERM like the server's ``shutdown``: checkpoint, then end
``interrupted``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import signal
import time
import traceback
from collections import deque
from pathlib import Path
from typing import Any

from soda_lab.models import SPEED_STEPS_PER_S
from soda_lab.runs.base import (
    PROGRESS_HZ,
    PROTOTYPES_EVERY_S,
    SNAPSHOT_HZ,
    TARGET_CHUNK_S,
    LabRun,
    latest_checkpoint,
    write_checkpoint,
)
from soda_lab.runs.experiment import ExperimentRun
from soda_lab.runs.kinds import KINDS
from soda_lab.runs.navigate import NavigateRun, navigation_task
from soda_lab.runs.options import OptionsRun, start_pose_of
from soda_lab.runs.walk import ExploreRun, WalkRun
from soda_lab.scene.channel import SnapshotSender, write_final_snapshot

__all__ = [
    "ExperimentRun",
    "ExploreRun",
    "LabRun",
    "NavigateRun",
    "OptionsRun",
    "WalkRun",
    "build_run",
    "latest_checkpoint",
    "main",
    "navigation_task",
    "start_pose_of",
    "write_checkpoint",
]


def build_run(spec: dict[str, Any]) -> LabRun:
    """The run object a spec describes (fresh; ``main`` restores a checkpoint into it)."""
    from soda.sim.mapio import load_map

    cls = KINDS[spec["kind"]].run_class
    params = cls.params_model.model_validate(spec["params"])  # type: ignore[attr-defined]
    grid = load_map(spec["map_spec"], name=spec["map"])
    return cls(spec["run_id"], grid, spec["seed"], params, Path(spec["run_dir"]))


# ------------------------------------------------------------------------------------------
# The loop
# ------------------------------------------------------------------------------------------


class _Outbox:
    """Messages to the server without ever blocking: what the bounded queue refuses waits
    here; progress is coalesced (only the newest is kept)."""

    def __init__(self, q: Any) -> None:
        self.q = q
        self.pending: deque[dict[str, Any]] = deque()
        self.progress: dict[str, Any] | None = None

    def send(self, msg: dict[str, Any]) -> None:
        if "progress" in msg:
            self.progress = None  # this message carries newer progress
        self.pending.append(msg)

    def set_progress(self, progress: dict[str, Any]) -> None:
        self.progress = progress

    def flush(self) -> None:
        while self.pending:
            try:
                self.q.put_nowait(self.pending[0])
            except queue.Full:
                return
            self.pending.popleft()
        if self.progress is not None:
            try:
                self.q.put_nowait({"type": "progress", "progress": self.progress})
                self.progress = None
            except queue.Full:
                pass

    def close(self, timeout: float = 10.0) -> None:
        """Deliver everything (the run is over, so waiting is allowed now)."""
        if self.progress is not None:
            self.pending.append({"type": "progress", "progress": self.progress})
            self.progress = None
        deadline = time.monotonic() + timeout
        while self.pending and time.monotonic() < deadline:
            try:
                self.q.put(self.pending[0], timeout=0.5)
                self.pending.popleft()
            except queue.Full:
                continue


class _Orphaned(Exception):
    pass


_TERMINATE = {"requested": False}


def _on_sigterm(signum: int, frame: Any) -> None:
    _TERMINATE["requested"] = True


def main(
    spec: dict[str, Any], control_q: Any, status_q: Any, snapshot_conn: Any, parent_pid: int
) -> None:
    """Entry point of the spawned worker process (see the module docstring).

    ``snapshot_conn`` is the write end of the run's snapshot pipe (``soda_lab.scene.channel``).
    """
    # Ctrl-C in a terminal reaches the whole process group: the server handles it and tells
    # its workers; SIGTERM (e.g. sent to the group) ends the run like the server's shutdown.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    snapshots = SnapshotSender(snapshot_conn)
    out = _Outbox(status_q)
    run_dir = Path(spec["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    run: LabRun | None = None
    # Building and warming up compile the kernels (tens of seconds on a first run, before
    # numba's cache is filled): the page says "preparing" meanwhile.
    out.send({"type": "progress", "progress": {"preparing": True}})
    out.flush()
    try:
        run = build_run(spec)
        run.warm_up()
        if spec.get("resume"):
            found = latest_checkpoint(run_dir)
            if found is not None:
                run.restore(found[0])
        out.send({"type": "progress", "progress": {"preparing": False}})
        status = _loop(run, spec, control_q, snapshots, out, parent_pid)
        _final_snapshot(run, run_dir, snapshots)
        out.send({"type": "done", "status": status, "error": None, "progress": run.progress()})
    except _Orphaned:
        # The server is gone (killed): leave without a word and without a checkpoint. The
        # metrics sent since its last one may never have reached it, and a newer checkpoint
        # would make the resumed run skip them; it resumes from the one the server knows.
        if run is not None:
            with contextlib.suppress(Exception):
                _final_snapshot(run, run_dir, None)
            with contextlib.suppress(Exception):
                run.close()
        os._exit(3)
    except Exception as exc:
        msg = failure_message(exc, run_dir)
        progress = run.progress() if run is not None else {}
        # The cause goes to the server first: on a full disk error.txt cannot be written.
        if run is not None:
            _final_snapshot(run, run_dir, snapshots)
        out.send({"type": "done", "status": "failed", "error": msg, "progress": progress})
        with contextlib.suppress(OSError):
            (run_dir / "error.txt").write_text(traceback.format_exc())
    snapshots.close(timeout=2.0)
    hard = False
    if run is not None:
        with contextlib.suppress(Exception):
            run.close()
        hard = run.needs_hard_exit()
    out.close()
    if hard:  # a helper thread still runs (an experiment cut short): do not wait for it,
        # but first let the status queue's feeder thread write out what is buffered.
        with contextlib.suppress(Exception):
            status_q.close()
            status_q.join_thread()
        os._exit(0)


def _final_snapshot(run: LabRun, run_dir: Path, snapshots: SnapshotSender | None) -> None:
    """The run's last snapshot, with its prototypes, to its folder and (if live) the pipe."""
    try:
        snap, protos = run.snapshot(), run.prototypes()
        write_final_snapshot(run_dir, snap, protos)
    except Exception:  # a run that failed half-built may have nothing to show
        with contextlib.suppress(OSError):
            (run_dir / "final-snapshot-error.txt").write_text(traceback.format_exc())
        return
    if snapshots is not None:
        if protos is not None:
            snap["prototypes"] = protos
        snapshots.offer(snap)


def failure_message(exc: BaseException, run_dir: Path) -> str:
    """The run's ``error``: the exception, with the run folder's path left out (replies
    never name server paths); a full disk says so in words."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"no space left on device while writing the run's files ({exc.strerror}): free disk space; its last checkpoint is kept"
    text = f"{type(exc).__name__}: {exc}"
    for form in {str(run_dir), str(run_dir.resolve())}:
        text = text.replace(form, "<run folder>")
    return text


def _loop(
    run: LabRun,
    spec: dict[str, Any],
    control_q: Any,
    snapshots: SnapshotSender,
    out: _Outbox,
    parent_pid: int,
) -> str:
    every_s = float(spec.get("checkpoint_every_s", 30.0))
    cap = int(getattr(run.params, "chunk", 10_000))
    speed = spec.get("speed", "max")
    paused = bool(spec.get("paused", False))
    rate = SPEED_STEPS_PER_S[speed]
    ref_t, ref_steps = time.monotonic(), run.steps
    s_per_step: float | None = None
    last_snap = last_prog = last_beat = last_proto = 0.0
    last_ckpt = time.monotonic()
    ckpt_step = -1

    def status() -> str:
        return "paused" if paused else "running"

    def checkpoint() -> None:
        nonlocal last_ckpt, ckpt_step
        last_ckpt = time.monotonic()
        if run.checkpoint_step() != ckpt_step:
            ckpt_step = write_checkpoint(run)
            out.send({"type": "checkpoint", "step": ckpt_step})

    def emit(force_snapshot: bool = False) -> None:
        nonlocal last_snap, last_prog, last_proto
        rows = run.take_metrics()
        if rows:
            out.send({"type": "metrics", "rows": rows})
        now = time.monotonic()
        if force_snapshot or now - last_snap >= 1.0 / SNAPSHOT_HZ:
            last_snap = now
            snap = run.snapshot()
            if now - last_proto >= PROTOTYPES_EVERY_S:
                protos = run.prototypes()
                if protos is not None:
                    snap["prototypes"] = protos
                    last_proto = now
            snapshots.offer(snap)  # latest wins: never waits for a viewer
        if now - last_prog >= 1.0 / PROGRESS_HZ:
            last_prog = now
            out.set_progress(run.progress())

    def ack(msg: dict[str, Any], error: str | None = None) -> None:
        out.send(
            {
                "type": "ack",
                "seq": msg.get("seq"),
                "cmd": msg.get("cmd"),
                "status": status(),
                "speed": speed,
                "error": error,
                "progress": run.progress(),
            }
        )

    out.send(
        {"type": "started", "pid": os.getpid(), "status": status(), "progress": run.progress()}
    )
    emit(force_snapshot=True)
    out.flush()
    while True:
        if os.getppid() != parent_pid:
            raise _Orphaned
        if _TERMINATE["requested"]:
            checkpoint()
            return "interrupted"
        # Commands: wait for one while paused (or while pacing), else just look.
        wait = 0.25 if paused else 0.0
        if not paused and rate is not None:
            due_t = ref_t + (run.steps - ref_steps + 1) / rate
            wait = min(max(0.0, due_t - time.monotonic()), 1.0 / SNAPSHOT_HZ)
        msgs = []
        try:
            msgs.append(control_q.get(timeout=wait) if wait > 0 else control_q.get_nowait())
            while True:
                msgs.append(control_q.get_nowait())
        except queue.Empty:
            pass
        for msg in msgs:
            cmd = msg.get("cmd")
            refusal = KINDS[run.kind].refusal(str(cmd))
            if refusal is not None:
                ack(msg, refusal)
            elif cmd == "pause":
                paused = True
                checkpoint()
                ack(msg)
            elif cmd == "resume":
                paused = False
                ref_t, ref_steps = time.monotonic(), run.steps
                ack(msg)
            elif cmd == "step":
                if not paused:
                    ack(msg, "step needs a paused run")
                elif run.done():
                    ack(msg, "the run has no steps left")
                else:
                    run.step_chunk(1)
                    emit(force_snapshot=True)
                    ack(msg)
            elif cmd == "speed":
                speed = msg["speed"]
                rate = SPEED_STEPS_PER_S[speed]
                ref_t, ref_steps = time.monotonic(), run.steps
                ack(msg)
            elif cmd in ("stop", "shutdown"):
                checkpoint()
                if cmd == "stop":
                    run.finish("stopped")
                ack(msg)
                return "stopped" if cmd == "stop" else "interrupted"
            else:
                ack(msg, f"unknown command {cmd!r}")
        if run.done():
            break
        now = time.monotonic()
        if paused:
            if now - last_beat >= 1.0:
                last_beat = now
                out.send({"type": "heartbeat"})
        else:
            if rate is None:
                n = 64 if s_per_step is None else int(TARGET_CHUNK_S / max(s_per_step, 1e-9))
            else:
                due = int(rate * (now - ref_t)) - (run.steps - ref_steps)
                if due > rate:  # fell more than a second behind: do not burst to catch up
                    ref_t, ref_steps = now, run.steps
                    due = 1
                n = due
            # At max speed at least one step (a slow first chunk, e.g. numba compiling, must
            # not stall the estimate at zero); paced speeds may have nothing due yet.
            n = max(1 if rate is None else 0, min(n, cap))
            if n > 0:
                t0 = time.perf_counter()
                before = run.steps
                run.step_chunk(n)
                took = time.perf_counter() - t0
                done = max(1, run.steps - before)
                est = took / done
                s_per_step = est if s_per_step is None else 0.7 * s_per_step + 0.3 * est
                emit()
            if now - last_ckpt >= every_s:
                checkpoint()
        out.flush()
    run.finish("finished")
    emit()
    return "finished"
