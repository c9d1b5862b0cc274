"""What the live scene shows: the snapshot channel, the feeder and ``GET /api/scene``.

- the channel (``soda_lab.scene.channel``) never blocks its reader, even on half a frame
  left by a worker that exited in the middle of writing one (the cause of the frozen
  scene), keeps the newest snapshot and delivers the last one;
- the freeze sequence with real workers: an A1 navigate run that finishes at speed
  ``max``, then more runs, each of which must reach the scene;
- watching ended runs in turn shows each one's last snapshot: ``run_id`` and
  ``snapshot_step`` (= the run's final ``progress.steps``) from ``GET /api/scene``.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from soda_lab.scene.channel import (
    HEADER,
    TAG_SNAPSHOT,
    SnapshotReceiver,
    SnapshotSender,
    read_final_snapshot,
)
from test_lab_kinds import create, live_lab, wait_for


class _Conn:
    """A bare file descriptor with the two methods the channel uses of a Connection."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


def _pipe() -> tuple[_Conn, _Conn]:
    r, w = os.pipe()
    return _Conn(r), _Conn(w)


def _frame(obj: object) -> bytes:
    payload = pickle.dumps(obj)
    return HEADER.pack(len(payload), TAG_SNAPSHOT) + payload


def _pump_in_thread(rx: SnapshotReceiver, timeout: float = 5.0) -> int:
    """``rx.pump()`` in a thread: fails (instead of hanging) if the pump ever blocks."""
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(rx.pump()), daemon=True)
    t.start()
    t.join(timeout)
    assert not t.is_alive(), "the receiver blocked"
    return out[0]


# -- the channel --------------------------------------------------------------------------------


def test_half_a_frame_neither_blocks_nor_reaches_the_scene() -> None:
    r, w = _pipe()
    rx = SnapshotReceiver(r, "t")
    whole = _frame({"steps": 1, "ranges": list(range(180))})
    half = _frame({"steps": 2, "ranges": [0.5] * 50_000})  # bigger than the pipe's buffer
    os.write(w.fd, whole)
    assert _pump_in_thread(rx) == 1
    os.write(w.fd, half[: len(half) // 3 if len(half) // 3 < 60_000 else 60_000])
    assert _pump_in_thread(rx) == 0  # data there, the frame incomplete: no waiting
    w.close()  # the worker exits mid-frame
    assert _pump_in_thread(rx) == 0
    assert rx.eof and rx.dropped_partial > 0
    seq, snap, _, _ = rx.latest()
    assert seq == 1 and snap is not None and snap["steps"] == 1


def test_worker_processes_dying_mid_frame_many_times() -> None:
    # A child process writes one whole snapshot, then part of a large one, and exits
    # without a word (what a worker does when it leaves while its pipe is full).
    code = (
        "import os, pickle, struct, sys\n"
        "fd = int(sys.argv[1])\n"
        "def frame(o):\n"
        "    p = pickle.dumps(o)\n"
        "    return struct.pack('!IB', len(p), ord('S')) + p\n"
        "os.write(fd, frame({'steps': 7}))\n"
        "big = frame({'steps': 8, 'curves': list(range(200_000))})\n"
        "os.write(fd, big[: len(big) // 2 if len(big) // 2 < 30_000 else 30_000])\n"
        "os._exit(0)\n"
    )
    for _ in range(25):
        r, w = _pipe()
        rx = SnapshotReceiver(r, "t")
        proc = subprocess.Popen([sys.executable, "-c", code, str(w.fd)], pass_fds=(w.fd,))
        w.close()  # only the child holds the write end, as the run manager arranges
        deadline = time.monotonic() + 30
        while not rx.eof and time.monotonic() < deadline:
            _pump_in_thread(rx)
            time.sleep(0.005)
        proc.wait(timeout=30)
        assert rx.eof, "no end-of-file after the writer exited"
        seq, snap, _, _ = rx.latest()
        assert seq == 1 and snap == {"steps": 7}
        assert rx.dropped_partial > 0


def test_sender_keeps_the_newest_and_delivers_the_last() -> None:
    r, w = _pipe()
    rx = SnapshotReceiver(r, "t")
    tx = SnapshotSender(w)
    protos = {"weights": np.ones((24, 180), np.float32), "ids": list(range(24))}
    for i in range(200):
        snap = {"steps": i, "ranges": [1.0] * 180}
        if i == 150:
            snap["prototypes"] = protos
        tx.offer(snap)
        if i % 20 == 0:
            rx.pump()
    done: list[bool] = []
    t = threading.Thread(target=lambda: done.append(tx.close(timeout=10)), daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while (t.is_alive() or not rx.eof) and time.monotonic() < deadline:
        rx.pump()
        time.sleep(0.002)
    assert done == [True] and rx.eof
    seq, snap, pseq, got = rx.latest()
    assert snap is not None and snap["steps"] == 199 and "prototypes" not in snap
    assert 1 <= seq <= 200 and pseq == 1
    assert got is not None and got["ids"] == list(range(24))
    assert np.asarray(got["weights"]).shape == (24, 180)


def test_sender_close_gives_up_when_nobody_reads() -> None:
    r, w = _pipe()
    tx = SnapshotSender(w)
    tx.offer({"steps": 1, "curves": list(range(500_000))})  # far more than a pipe holds
    t0 = time.monotonic()
    assert tx.close(timeout=0.5) is False
    assert time.monotonic() - t0 < 5
    r.close()  # the reader leaves: the writer thread gets EPIPE and ends
    deadline = time.monotonic() + 5
    while tx._thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not tx._thread.is_alive() and tx.broken


# -- real workers ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    yield from live_lab(tmp_path_factory, "lab-scene-feed")


def _robot_reaches_scene(lab, run_id: str, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with lab.scene._lock:
            mine = [s for s in lab.scene.snapshots if s["run_id"] == run_id and s["pose"]]
        if mine:
            return mine[-1]
        time.sleep(0.05)
    raise AssertionError(f"run {run_id}'s robot never reached the scene")


def test_freeze_sequence_a1_navigate_at_max_then_more_runs(lab):
    nav = create(
        lab,
        kind="navigate",
        seed=2,
        speed="max",
        params={"gng_steps": 3000, "episodes": 3, "max_steps": 400, "condition": "A1"},
    )
    _robot_reaches_scene(lab, nav, 120)
    row = wait_for(lab, nav, lambda r: r["status"] in ("finished", "failed"), timeout=240)
    assert row["status"] == "finished", row.get("error")
    final = read_final_snapshot(lab.data / "runs" / nav)
    assert final is not None and final[0]["steps"] == row["progress"]["steps"]
    for seed in (1, 2, 3):
        later = create(
            lab, kind="walk", seed=seed, speed="max", params={"steps": 3000, "figures": False}
        )
        snap = _robot_reaches_scene(lab, later)
        assert snap["kind"] == "walk" and len(snap["ranges"]) == 180
        wait_for(lab, later, lambda r: r["status"] == "finished")
    feeder = lab.app.state.feeder
    assert feeder.alive() and feeder.stalls_logged == 0


def test_watching_two_ended_runs_shows_each_ones_last_snapshot(lab):
    a = create(lab, kind="walk", seed=4, speed="max", params={"steps": 2500, "figures": False})
    ra = wait_for(lab, a, lambda r: r["status"] == "finished")
    b = create(lab, kind="explore", seed=5, speed="max", params={"steps": 4000, "figures": False})
    rb = wait_for(lab, b, lambda r: r["status"] == "finished")
    for run_id, row in ((a, ra), (b, rb), (a, ra), (b, rb)):
        r = lab.post("/api/scene/watch", json={"run_id": run_id})
        assert r.status_code == 200, r.text
        doc = lab.get("/api/scene").json()
        assert doc["run_id"] == run_id and doc["watched"] == run_id, doc
        assert doc["snapshot_step"] == row["progress"]["steps"], (doc, row["progress"])


def test_sender_close_after_a_last_offer_never_hangs() -> None:
    # The last snapshot is offered just before close (what a worker does at the end of a
    # run); close must deliver it and end the writer, whatever the interleaving.
    for i in range(200):
        r, w = _pipe()
        rx = SnapshotReceiver(r, "t")
        tx = SnapshotSender(w)
        tx.offer({"steps": i})
        assert tx.close(timeout=5), f"close timed out (round {i})"
        deadline = time.monotonic() + 5
        while not rx.eof and time.monotonic() < deadline:
            rx.pump()
        _, snap, _, _ = rx.latest()
        assert rx.eof and snap == {"steps": i}
