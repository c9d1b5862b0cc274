"""The run manager: one spawned worker process per run, a queue of pending runs, the store.

Life of a run (statuses as the API shows them)::

    create -> queued --(a slot frees)--> running <-> paused --> finished | stopped | failed
                                            \\-- server stops or dies --> interrupted
                                            \\-- its worker is killed --> crashed
    interrupted | crashed --resume--> queued --> running (from the last checkpoint)

- Slots: at most ``max_concurrent`` live workers (default ``os.cpu_count()``); a paused run
  keeps its slot (its process and state stay in memory). Further runs wait ``queued``, FIFO.
- Workers are started only by the pump thread (one long-lived thread owns every process),
  with ``multiprocessing.get_context("spawn")`` (never fork a process that runs threads).
- The pump drains every worker's status queue (``soda_lab.runs.worker`` documents the messages),
  writes status, progress (at most once a second per run, plus at every status change),
  heartbeats and metrics into the store, wakes the callers waiting for an ``ack``, notices
  workers that died without a word and starts queued runs. A worker killed by a signal
  (SIGKILL, the kernel's out-of-memory killer) or gone without a ``done`` leaves its run
  ``crashed``, resumable from its last checkpoint, with the cause in ``error`` and in
  ``worker-exit.json`` of the run folder (exit code, signal, last sampled memory).
- When the store cannot be written (a full disk), the pump keeps going: what it could not
  record it retries every cycle, and it logs each kind of failure at most once every
  ``LOG_EVERY_S`` seconds (with the count of repeats), so nothing floods the log and the
  run's end is recorded once space is freed.
- Controls (pause, resume, step, speed, stop) are put on the worker's control queue and
  wait for its ``ack`` (a few seconds at most), so after ``pause`` returns the step count no
  longer changes, and ``step`` returns the progress after exactly one primitive step.
- Snapshots: each worker writes them to its own pipe (``soda_lab.scene.channel``); the
  pump is the one reader of every pipe, never waits on one, and keeps each run's newest
  snapshot in memory (``snapshot_source``), which the app's scene feeder takes from there.
  When a run ends its pipe is read to the end before the worker leaves the table; the run's
  last snapshot is in its folder anyway (``final-snapshot.json``).
- ``shutdown`` (server exit): every live worker checkpoints and ends ``interrupted``; one
  that does not answer in time is terminated.
"""

from __future__ import annotations

import contextlib
import csv
import itertools
import json
import logging
import multiprocessing as mp
import os
import queue
import secrets
import shutil
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from soda_lab.errors import ApiError
from soda_lab.faults import RateLimitedLog
from soda_lab.models import RESUMABLE_STATUSES, TERMINAL_STATUSES
from soda_lab.runs.kinds import KINDS
from soda_lab.runs.worker import latest_checkpoint
from soda_lab.scene.channel import SnapshotReceiver
from soda_lab.store import Store

log = logging.getLogger("soda.server")

ACK_TIMEOUT_S = 30.0
STATUS_QUEUE_SIZE = 1000
PUMP_PERIOD_S = 0.02
PROGRESS_WRITE_S = 1.0
HEARTBEAT_WRITE_S = 2.0
LOG_EVERY_S = 10.0


class RunError(ApiError):
    """A control that cannot be applied: ``status`` is the HTTP status to answer with."""


@dataclass
class _Worker:
    """Plumbing: one live worker process and its queues."""

    run_id: str
    process: Any
    control: Any
    status: Any
    snapshots: SnapshotReceiver
    started: float = field(default_factory=time.monotonic)
    done: dict[str, Any] | None = None
    last_progress_write: float = 0.0
    last_heartbeat_write: float = 0.0
    dirty_progress: dict[str, Any] | None = None
    terminate_as: str | None = None
    rss_mb: float | None = None  # resident memory at the last heartbeat (Linux /proc)
    peak_rss_mb: float | None = None


class RunManager:
    """Creates runs, controls them, keeps their rows current. Thread-safe."""

    def __init__(
        self,
        store: Store,
        *,
        max_concurrent: int | None = None,
        checkpoint_every_s: float = 30.0,
        map_resolver: Any = None,
    ) -> None:
        self.store = store
        self.max_concurrent = max(1, int(max_concurrent or os.cpu_count() or 1))
        self.checkpoint_every_s = float(checkpoint_every_s)
        self.map_resolver = map_resolver  # name -> (load_map spec, name)
        self._ctx = mp.get_context("spawn")
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._workers: dict[str, _Worker] = {}
        self._pending: deque[tuple[str, bool]] = deque()  # (run id, resume)
        # Runs taken off the queue whose worker is being spawned: neither queued nor in
        # _workers yet. A stop or a shutdown waits for them, or the worker would outlive it.
        self._starting: set[str] = set()
        self._acks: dict[tuple[str, int], dict[str, Any]] = {}
        self._live: dict[str, dict[str, Any]] = {}  # run id -> {"status", "progress", ...}
        self._seq = itertools.count(1)
        self._closed = False
        self._closing = False  # shutdown has begun: nothing more is started
        self.last_started: str | None = None
        self.recovered = store.recover()
        self._log = RateLimitedLog(log, LOG_EVERY_S)
        self._pump_thread = threading.Thread(target=self._pump, name="soda-run-pump", daemon=True)
        self._pump_thread.start()

    # -- queries ------------------------------------------------------------------------
    def get(self, run_id: str) -> dict[str, Any] | None:
        with self._lock:  # row and live state read together (the pump writes both under it)
            row = self.store.get_run(run_id)
            if row is None:
                return None
            live = self._live.get(run_id)
            if live:
                row["status"] = live.get("status", row["status"])
                row["progress"] = {**row["progress"], **live.get("progress", {})}
                row["speed"] = live.get("speed", row["speed"])
        return row

    def list(self) -> list[dict[str, Any]]:
        with self._lock:
            rows = self.store.list_runs()
            for row in rows:
                live = self._live.get(row["id"])
                if live:
                    row["status"] = live.get("status", row["status"])
                    row["progress"] = {**row["progress"], **live.get("progress", {})}
                    row["speed"] = live.get("speed", row["speed"])
        return rows

    def active_count(self) -> int:
        with self._lock:
            return len(self._workers) + len(self._pending) + len(self._starting)

    def snapshot_source(self, run_id: str) -> SnapshotReceiver | None:
        """The live run's snapshot channel (its newest snapshot: ``.latest()``), or None
        once the run has no worker (then its folder's ``final-snapshot.json`` is its last)."""
        with self._lock:
            w = self._workers.get(run_id)
            return w.snapshots if w else None

    @property
    def closed(self) -> bool:
        return self._closed

    # -- create, control ----------------------------------------------------------------
    def create(
        self,
        kind: str,
        map_name: str,
        seed: int,
        params: dict[str, Any],
        speed: str | None = None,
        paused: bool = False,
        name: str | None = None,
        tags: tuple[str, ...] | list[str] = (),
    ) -> dict[str, Any]:
        """Insert a queued run (params already validated) and schedule it."""
        if kind not in KINDS:
            kinds = ", ".join(KINDS)
            raise RunError(422, f"unknown kind {kind!r}: the kinds are {kinds}")
        if self._closing:
            raise RunError(503, "the server is shutting down")
        run_id = secrets.token_hex(6)
        speed = speed or KINDS[kind].default_speed
        row = self.store.insert_run(run_id, kind, map_name, seed, params, speed, name, tags)
        run_dir = self.store.run_dir(run_id)
        config = {"kind": kind, "map": map_name, "seed": seed, "speed": speed, "params": params}
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        except OSError:  # e.g. a full disk: no half-made run is left behind
            with contextlib.suppress(Exception):
                self.store.delete_run(run_id)
            shutil.rmtree(run_dir, ignore_errors=True)
            raise
        with self._lock:
            self._live[run_id] = {"status": "queued", "progress": {}, "speed": speed}
            self._pending.append((run_id, False))
            if paused:
                self._live[run_id]["start_paused"] = True
        return row

    def delete(self, run_id: str) -> None:
        """Remove an ended run (finished, failed, stopped, interrupted, crashed): its rows and its
        folder. A queued, running or paused run is refused (409): stop it first."""
        with self._lock:
            row = self.get(run_id)
            if row is None:
                raise RunError(404, f"no run with id {run_id!r}")
            live = (
                run_id in self._workers
                or run_id in self._starting
                or any(r == run_id for r, _ in self._pending)
            )
            if live or row["status"] not in (*TERMINAL_STATUSES, *RESUMABLE_STATUSES):
                raise RunError(409, f"run {run_id} is {row['status']}: stop it before deleting it")
            self.store.delete_run(run_id)
            self._live.pop(run_id, None)
        shutil.rmtree(self.store.run_dir(run_id), ignore_errors=True)

    def control(self, run_id: str, cmd: str, speed: str | None = None) -> dict[str, Any]:
        """Apply pause | resume | step | speed | stop; returns the run row after it."""
        self._await_start(run_id)
        row = self.get(run_id)
        if row is None:
            raise RunError(404, f"no run with id {run_id!r}")
        status = row["status"]
        if status in TERMINAL_STATUSES:
            raise RunError(409, f"run {run_id} is {status}: it takes no more controls")
        spec = KINDS.get(row["kind"])
        refusal = spec.refusal(cmd) if spec is not None else None
        if refusal is not None:  # e.g. pause or step on an experiment run
            raise RunError(409, f"run {run_id}: {refusal}")
        if status in RESUMABLE_STATUSES:
            if cmd == "resume":
                self._resume_interrupted(run_id)
            elif cmd == "stop":
                self._finalise(run_id, "stopped", None)
            else:
                raise RunError(409, f"run {run_id} is {status}: resume it first (POST .../resume)")
            return self.get(run_id)  # type: ignore[return-value]
        if status == "queued":
            return self._control_queued(run_id, cmd, speed)
        if cmd == "step" and status != "paused":
            raise RunError(409, f"run {run_id} is {status}: step needs a paused run (pause first)")
        if (cmd == "pause" and status == "paused") or (cmd == "resume" and status == "running"):
            return row  # already so
        with self._lock:
            w = self._workers.get(run_id)
        if w is None:
            raise RunError(409, f"run {run_id} has no worker right now; try again")
        msg = {"cmd": cmd, "seq": next(self._seq)}
        if cmd == "speed":
            msg["speed"] = speed
        ack = self._send_and_wait(w, msg)
        if ack is None:
            if cmd == "stop":
                self._kill(w, "stopped")
                return self.get(run_id)  # type: ignore[return-value]
            if w.done is not None:
                raise RunError(409, f"run {run_id} has just ended ({w.done['status']})")
            raise RunError(504, f"run {run_id}: the worker did not answer '{cmd}' in time")
        if ack.get("error"):
            raise RunError(409, f"run {run_id}: {ack['error']}")
        if cmd == "stop":
            self._wait_exit(w)
        return self.get(run_id)  # type: ignore[return-value]

    def _await_start(self, run_id: str, timeout: float = 60.0) -> None:
        """Wait while the run's worker is being spawned (a few seconds under load), so a
        control meets either the queue or the worker, never the moment between them."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while run_id in self._starting and time.monotonic() < deadline:
                self._cond.wait(0.05)

    def _control_queued(self, run_id: str, cmd: str, speed: str | None) -> dict[str, Any]:
        with self._lock:
            queued = any(r == run_id for r, _ in self._pending)
            if cmd == "stop" and queued:
                self._pending = deque(p for p in self._pending if p[0] != run_id)
                self._live.pop(run_id, None)
            elif cmd == "speed":
                self._live.setdefault(run_id, {})["speed"] = speed
        if cmd == "stop":
            self._finalise(run_id, "stopped", None)
        elif cmd == "speed":
            self.store.update_run(run_id, speed=speed)
        else:
            raise RunError(
                409, f"run {run_id} is queued (waiting for a free core): '{cmd}' needs it started"
            )
        return self.get(run_id)  # type: ignore[return-value]

    def _resume_interrupted(self, run_id: str) -> None:
        run_dir = self.store.run_dir(run_id)
        found = latest_checkpoint(run_dir)
        known = int(
            (self.store.get_run(run_id) or {}).get("progress", {}).get("checkpoint_step") or 0
        )
        if not run_dir.is_dir():
            raise RunError(
                409,
                f"run {run_id} cannot resume: its folder was deleted (with its checkpoints); start a new run",
            )
        if found is None and known > 0:
            raise RunError(
                409,
                f"run {run_id} cannot resume: its checkpoint (step {known}) was deleted; start a new run",
            )
        step = found[1] if found else 0
        # Rows logged after the checkpoint will be logged again by the resumed worker.
        self.store.drop_metrics_after(run_id, step)
        self.store.update_run(
            run_id, status="queued", error=None, progress={"steps": step, "checkpoint_step": step}
        )
        with self._lock:
            row = self.store.get_run(run_id)
            speed = row["speed"] if row else "max"
            self._live[run_id] = {"status": "queued", "progress": {}, "speed": speed}
            self._pending.append((run_id, True))

    def _send_and_wait(self, w: _Worker, msg: dict[str, Any]) -> dict[str, Any] | None:
        key = (w.run_id, msg["seq"])
        w.control.put(msg)
        deadline = time.monotonic() + ACK_TIMEOUT_S
        with self._cond:
            while key not in self._acks:
                left = deadline - time.monotonic()
                if left <= 0 or (w.done is not None and key not in self._acks):
                    break
                self._cond.wait(min(left, 0.1))
            return self._acks.pop(key, None)

    def _wait_exit(self, w: _Worker, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while w.run_id in self._workers and time.monotonic() < deadline:
                self._cond.wait(0.05)

    def _kill(self, w: _Worker, status: str) -> None:
        w.terminate_as = status
        if w.process.is_alive():
            w.process.terminate()
        self._wait_exit(w, 5.0)

    # -- the pump -----------------------------------------------------------------------
    def _pump(self) -> None:
        while not self._closed:
            try:
                self._pump_once()
            except Exception as exc:  # keep the pump alive whatever one message did
                self._log.exception(f"run pump: {type(exc).__name__}: {exc}")
            time.sleep(PUMP_PERIOD_S)

    def _pump_once(self) -> None:
        with self._lock:
            workers = list(self._workers.values())
        now = time.monotonic()
        for w in workers:
            self._drain(w)
            alive = w.process.is_alive()
            if not alive:
                w.process.join(timeout=1)
                self._drain(w)
                self._reap(w)
                continue
            if w.dirty_progress is not None and now - w.last_progress_write >= PROGRESS_WRITE_S:
                self._write_progress(w)
            if now - w.last_heartbeat_write >= HEARTBEAT_WRITE_S:
                w.last_heartbeat_write = now
                rss, peak = _memory_mb(w.process.pid)  # None once it is dying: keep the last
                w.rss_mb = rss if rss is not None else w.rss_mb
                w.peak_rss_mb = max(filter(None, (peak, w.peak_rss_mb)), default=None)
                self.store.update_run(w.run_id, heartbeat=time.time())
        self._start_pending()

    def _drain(self, w: _Worker) -> None:
        w.snapshots.pump()
        for _ in range(10_000):
            try:
                msg = w.status.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            self._handle(w, msg)

    def _handle(self, w: _Worker, msg: dict[str, Any]) -> None:
        t = msg.get("type")
        rid = w.run_id
        with self._cond:
            live = self._live.setdefault(rid, {"status": "running", "progress": {}})
            if msg.get("progress"):
                live["progress"] = {**live.get("progress", {}), **msg["progress"]}
                w.dirty_progress = live["progress"]
            if t == "started":
                live["status"] = msg["status"]
                self.store.update_run(
                    rid,
                    status=msg["status"],
                    pid=msg["pid"],
                    heartbeat=time.time(),
                    progress=live["progress"],
                    error=None,
                )
                w.dirty_progress = None
            elif t == "metrics":
                self.store.add_metrics(rid, msg["rows"])
            elif t == "checkpoint":
                live["progress"]["checkpoint_step"] = msg["step"]
                self.store.update_run(rid, progress={"checkpoint_step": msg["step"]})
            elif t == "ack":
                changed = live.get("status") != msg["status"] or live.get("speed") != msg["speed"]
                live["status"] = msg["status"]
                live["speed"] = msg["speed"]
                if changed:
                    self.store.update_run(
                        rid, status=msg["status"], speed=msg["speed"], progress=live["progress"]
                    )
                    w.dirty_progress = None
                self._acks[(rid, msg["seq"])] = msg
                self._cond.notify_all()
            elif t == "done":
                w.done = msg
                self._cond.notify_all()

    def _write_progress(self, w: _Worker) -> None:
        if w.dirty_progress is not None:
            self.store.update_run(w.run_id, progress=w.dirty_progress, heartbeat=time.time())
            w.dirty_progress = None
        w.last_progress_write = time.monotonic()

    def _reap(self, w: _Worker) -> None:
        """The worker process has exited: record how the run ended. When the store cannot
        be written (a full disk) this raises, and the pump calls it again next cycle."""
        if w.done is not None:  # it said how it ended (also when it was being stopped)
            status, error = w.done["status"], w.done.get("error")
        elif w.terminate_as is not None:
            status, error = w.terminate_as, None
        else:  # killed (SIGKILL, out of memory) or crashed: its last checkpoint still stands
            status, error = "crashed", self._death(w)
        with self._cond:
            if w.run_id not in self._workers:
                return  # reaped already
            # The row is final before the worker leaves the table: whoever waits for the
            # exit (stop) then reads the final status.
            self._finalise(w.run_id, status, error)
            del self._workers[w.run_id]
            for q in (w.control, w.status):
                q.close()
                q.cancel_join_thread()
            w.snapshots.close()  # after the last pump: the process has exited
            self._cond.notify_all()

    def _death(self, w: _Worker) -> str:
        """Why a worker ended without a word, kept in ``worker-exit.json`` and the error."""
        code = w.process.exitcode
        doc: dict[str, Any] = {
            "exit_code": code,
            "signal": None,
            "rss_mb": w.rss_mb,
            "peak_rss_mb": w.peak_rss_mb,
            "at": time.time(),
        }
        if code is not None and code < 0:
            try:
                doc["signal"] = signal.Signals(-code).name
            except ValueError:
                doc["signal"] = f"signal {-code}"
            how = f"killed by {doc['signal']} (signal {-code})"
            if -code == signal.SIGKILL:
                how += ": the kernel's out-of-memory killer or a kill -9"
        else:
            how = f"exited with code {code} without saying why"
        memory = ""
        if w.rss_mb is not None:
            memory = f"; its memory when last sampled: {w.rss_mb:.0f} MB resident"
            if w.peak_rss_mb is not None:
                memory += f" (peak {w.peak_rss_mb:.0f} MB)"
        with contextlib.suppress(OSError):
            path = self.store.run_dir(w.run_id) / "worker-exit.json"
            path.write_text(json.dumps(doc, indent=2) + "\n")
        return f"the worker died: {how}{memory}; resume continues from the last checkpoint"

    def _finalise(self, run_id: str, status: str, error: str | None) -> None:
        with self._lock:  # live state and row change together (see ``get``)
            live = self._live.pop(run_id, None) or {}
            fields: dict[str, Any] = {"status": status, "error": error, "pid": None}
            if live.get("progress"):
                fields["progress"] = live["progress"]
            self.store.update_run(run_id, **fields)
        if status in TERMINAL_STATUSES:
            try:
                self.write_metrics_csv(run_id)
            except OSError as exc:  # the rows stay in the store; the CSV is a convenience
                self._log.warning(f"metrics.csv of run {run_id} not written: {exc}")

    def write_metrics_csv(self, run_id: str) -> Path:
        path = self.store.run_dir(run_id) / "metrics.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(".metrics.csv.tmp")
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["step", "episode", "key", "value"])
            for r in self.store.metrics(run_id):
                wr.writerow([r["step"], r["episode"], r["key"], r["value"]])
        os.replace(tmp, path)
        return path

    def _start_pending(self) -> None:
        while True:
            with self._lock:
                busy = len(self._workers) + len(self._starting)
                if self._closing or not self._pending or busy >= self.max_concurrent:
                    return
                run_id, resume = self._pending.popleft()
                live = self._live.get(run_id, {})
                self._starting.add(run_id)
            try:
                self._spawn(run_id, resume, live)
            except Exception as exc:  # a bad map file, an unloadable kind...
                log.exception("starting run %s", run_id)
                self._finalise(run_id, "failed", f"could not start: {type(exc).__name__}: {exc}")
            finally:
                with self._cond:
                    self._starting.discard(run_id)
                    self._cond.notify_all()

    def _spawn(self, run_id: str, resume: bool, live: dict[str, Any]) -> None:
        from soda_lab.runs import worker

        row = self.store.get_run(run_id)
        if row is None:
            return
        found = self.map_resolver(row["map"]) if self.map_resolver else (row["map"], row["map"])
        if found is None:
            raise RuntimeError(f"map {row['map']!r} no longer exists")
        map_spec, map_name = found
        spec = {
            "run_id": run_id,
            "kind": row["kind"],
            "map": map_name,
            "map_spec": str(map_spec),
            "seed": row["seed"],
            "params": row["config"],
            "run_dir": str(self.store.run_dir(run_id)),
            "resume": resume,
            "speed": live.get("speed", row["speed"]),
            "paused": bool(live.get("start_paused", False)),
            "checkpoint_every_s": self.checkpoint_every_s,
        }
        control = self._ctx.Queue()
        status = self._ctx.Queue(maxsize=STATUS_QUEUE_SIZE)
        snap_read, snap_write = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(
            target=worker.main,
            args=(spec, control, status, snap_write, os.getpid()),
            name=f"soda-run-{run_id}",
            daemon=True,
        )
        try:
            proc.start()
        finally:
            # Only the worker holds the write end from now on: its exit is our end-of-file.
            snap_write.close()
        w = _Worker(run_id, proc, control, status, SnapshotReceiver(snap_read, run_id))
        with self._cond:
            self._workers[run_id] = w
            self._live[run_id] = {**live, "status": "running", "speed": spec["speed"]}
            self._live[run_id].pop("start_paused", None)
            self.last_started = run_id
            self._cond.notify_all()
        self.store.update_run(run_id, status="running", pid=proc.pid, heartbeat=time.time())

    # -- shutdown -----------------------------------------------------------------------
    def shutdown(self, timeout: float = 10.0) -> None:
        """Checkpoint every live run and end it ``interrupted``; queued runs stay resumable."""
        if self._closed:
            return
        with self._cond:
            self._closing = True
            wait_until = time.monotonic() + timeout
            while self._starting and time.monotonic() < wait_until:
                self._cond.wait(0.05)
            workers = list(self._workers.values())
            pending = list(self._pending)
            self._pending.clear()
        for w in workers:
            try:
                w.control.put({"cmd": "shutdown", "seq": next(self._seq)})
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + timeout
        for w in workers:
            w.process.join(timeout=max(0.1, deadline - time.monotonic()))
        self._closed = True
        self._pump_thread.join(timeout=5)
        for w in workers:
            with self._lock:
                if w.run_id not in self._workers:
                    continue  # the pump already recorded its end
            if w.process.is_alive():
                w.terminate_as = "interrupted"
                w.process.terminate()
                w.process.join(timeout=5)
            if w.process.is_alive():
                w.process.kill()
                w.process.join(timeout=5)
            self._drain(w)
            if w.done is None:
                w.terminate_as = w.terminate_as or "interrupted"
            self._reap(w)
        for run_id, _ in pending:
            self._finalise(run_id, "interrupted", None)

    def live_pids(self) -> list[int]:
        with self._lock:
            return [w.process.pid for w in self._workers.values() if w.process.is_alive()]


def _memory_mb(pid: int | None) -> tuple[float | None, float | None]:
    """(resident, peak resident) memory of a live process in MB, from Linux's /proc."""
    out: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "VmHWM"):
                    out[key] = float(value.split()[0]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        pass
    return out.get("VmRSS"), out.get("VmHWM")
