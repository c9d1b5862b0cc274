"""The scene feeder: one thread that shows the watched run's newest snapshot in the scene.

What it shows, in order of precedence:

- the run chosen with ``watch`` (``POST /api/scene/watch``) or, when a run starts later,
  that run (the newest started run takes the scene over);
- while that run has a worker, its newest snapshot, which the run manager's pump keeps in
  memory (``RunManager.snapshot_source``): the feeder only compares counters and copies,
  so it cannot block on a worker (see ``soda_lab.scene.channel`` for the freeze this
  replaced);
- once the run has no worker (ended, interrupted, or watched after a restart), the last
  snapshot the worker wrote to its folder (``final-snapshot.json``), shown once: its
  ``steps`` are the run's final ``progress.steps``.

When the watched run changes, the scene gets that run's map first and the gallery of the
run's prototypes with the first snapshot. A watched run that is ``running`` but sends no
snapshot for ``STALL_S`` seconds is logged (once per stall, and again when it recovers).

The scene protocol (``soda_lab.scene.LabScene``, or any object with these methods):
``set_map(grid)``, ``set_prototypes(weights, ids, run_id=...)``, ``update(snapshot)``.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from soda_lab.scene.channel import read_final_snapshot

log = logging.getLogger("soda.server")

POLL_S = 1.0 / 60.0  # how often the feeder looks for a newer snapshot (the scene draws <= 30 Hz)
STALL_S = 10.0
"""Seconds without a snapshot from a running, watched run before the feeder logs a stall."""


class SceneFeeder:
    """One thread handing the watched run's snapshots to ``scene`` (see the module docstring)."""

    def __init__(self, scene: Any, manager: Any, maps: Any, *, stall_s: float = STALL_S) -> None:
        self.scene = scene
        self.manager = manager
        self.maps = maps
        self.stall_s = float(stall_s)
        self.watched: str | None = None
        self.snapshots_fed = 0
        self.fed: tuple[str, int] | None = None
        """``(run_id, steps)`` of the last snapshot handed to the scene."""
        self.stalls_logged = 0
        self._next_stall_check = 0.0
        self._seen_started: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="soda-scene-feed", daemon=True)
        self._thread.start()

    def watch(self, run_id: str) -> None:
        self.watched = run_id

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def alive(self) -> bool:
        return self._thread.is_alive()

    # -- the thread ------------------------------------------------------------------------
    def _loop(self) -> None:
        current: str | None = None
        seq = pseq = -1  # counters of the newest live snapshot / prototypes fed
        final_fed = False
        stalled = False
        while not self._stop.is_set():
            try:
                started = self.manager.last_started
                if started != self._seen_started:
                    self._seen_started = started
                    self.watched = started
                rid = self.watched
                if rid != current:
                    current = rid
                    seq = pseq = -1
                    final_fed = stalled = False
                    self._set_map(rid)
                src = self.manager.snapshot_source(rid) if rid else None
                if src is not None:
                    final_fed = False  # a resumed run ends again: show its new last snapshot
                    if src.seq != seq or src.protos_seq != pseq:
                        s, snap, p, protos = src.latest()
                        if p != pseq and protos is not None:
                            self.scene.set_prototypes(protos["weights"], protos["ids"], run_id=rid)
                        pseq = p
                        if s != seq and snap is not None:
                            self._feed(snap)
                        seq = s
                    stalled = self._check_stall(rid, src, stalled)
                elif rid is not None and not final_fed:
                    final_fed = self._feed_final(rid)
                self._stop.wait(POLL_S)
            except Exception:
                log.exception("scene feeder")
                self._stop.wait(0.5)

    def _feed(self, snap: dict[str, Any]) -> None:
        self.scene.update(snap)
        self.snapshots_fed += 1
        self.fed = (str(snap.get("run_id")), int(snap.get("steps") or 0))

    def _feed_final(self, run_id: str) -> bool:
        """Show the run's final snapshot from its folder; True when there was one (or none
        will come: the run is gone)."""
        store = self.manager.store
        if store.get_run(run_id) is None:
            return True
        found = read_final_snapshot(store.run_dir(run_id))
        if found is None:
            return False  # e.g. still queued: look again
        snap, protos = found
        if protos is not None:
            self.scene.set_prototypes(protos["weights"], protos["ids"], run_id=run_id)
        self._feed(snap)
        return True

    def _check_stall(self, run_id: str, src: Any, stalled: bool) -> bool:
        quiet = time.monotonic() - src.last_frame_at
        if quiet < self.stall_s:
            if stalled:
                log.info("scene feed of run %s: snapshots arrive again", run_id)
            return False
        now = time.monotonic()
        if stalled or now < self._next_stall_check:
            return stalled
        self._next_stall_check = now + 1.0  # the status is a store read: at most 1 Hz
        row = self.manager.get(run_id)
        if row is None or row["status"] != "running":
            return False  # paused, queued or ending: silence is expected
        log.warning(
            "scene feed of run %s stalled: no snapshot for %.0f s while it runs "
            "(%d received; the scene shows step %s)",
            run_id,
            quiet,
            src.seq,
            self.fed[1] if self.fed and self.fed[0] == run_id else "none",
        )
        self.stalls_logged += 1
        return True

    def _set_map(self, run_id: str | None) -> None:
        if run_id is None:
            return
        row = self.manager.store.get_run(run_id)
        if row is None:
            return
        try:
            grid = self.maps.load(row["map"])
        except Exception as exc:  # a deleted user map: the scene keeps the map it has
            log.info("scene: map %r of run %s not loaded: %s", row["map"], run_id, exc)
            return
        self.scene.set_map(grid)
