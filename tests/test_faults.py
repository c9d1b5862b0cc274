"""The lab as a failing machine sees it (issue 13, items 5, 6, 8a, 8b): killed workers, a
full disk, a dead server, a deleted run folder. Nothing is lost that was recorded, and every
failure says what happened.

A full disk is made without root: the files a worker is about to write are symlinks to
``/dev/full``, where every write fails with ENOSPC, exactly as on a full file system; the
store's failure is SQLite's own "database or disk is full", raised by a patched method.
"""

from __future__ import annotations

import errno
import json
import logging
import multiprocessing as mp
import os
import signal
import sqlite3
import time

import pytest
from fastapi.testclient import TestClient
from soda_lab.app import create_app
from soda_lab.runs import worker
from soda_lab.runs.worker import latest_checkpoint

DEV_FULL = "/dev/full"
WALK = {"kind": "walk", "speed": "x1", "params": {"steps": 100_000, "figures": False}}


@pytest.fixture
def lab(tmp_path):
    app = create_app(tmp_path, scene=False, checkpoint_every_s=0.3, max_concurrent=2)
    with TestClient(app) as client:
        client.data = tmp_path  # type: ignore[attr-defined]
        client.manager = app.state.manager  # type: ignore[attr-defined]
        yield client
    assert app.state.manager.live_pids() == []


def _poll(client, run_id, pred, timeout=120.0):
    deadline = time.monotonic() + timeout
    while True:
        row = client.get(f"/api/runs/{run_id}").json()
        if pred(row):
            return row
        assert time.monotonic() < deadline, f"timed out; last row {row}"
        time.sleep(0.05)


# -- 5. a worker killed by SIGKILL or the OOM killer -------------------------------------------


def test_a_killed_worker_leaves_a_resumable_run_with_the_cause(lab):
    run_id = lab.post("/api/runs", json=WALK).json()["id"]
    row = _poll(lab, run_id, lambda r: r["progress"].get("checkpoint_step", 0) > 0 and r["pid"])
    beat = row["heartbeat"]  # the memory is sampled with each heartbeat (every 2 s)
    row = _poll(lab, run_id, lambda r: r["heartbeat"] not in (None, beat), timeout=30)
    os.kill(row["pid"], signal.SIGKILL)  # what the kernel's OOM killer sends
    row = _poll(lab, run_id, lambda r: r["status"] not in ("running", "paused"))
    assert row["status"] == "crashed", row
    assert "SIGKILL" in row["error"] and "MB" in row["error"]
    exit_doc = json.loads((lab.data / "runs" / run_id / "worker-exit.json").read_text())
    assert exit_doc["signal"] == "SIGKILL" and exit_doc["exit_code"] == -9
    assert exit_doc["rss_mb"] > 0
    step = latest_checkpoint(lab.data / "runs" / run_id)[1]
    r = lab.post(f"/api/runs/{run_id}/resume")
    assert r.status_code == 200 and r.json()["progress"]["steps"] == step > 0
    row = _poll(lab, run_id, lambda r: r["status"] == "running" and r["progress"]["steps"] > step)
    assert lab.post(f"/api/runs/{run_id}/stop").json()["status"] == "stopped"


# -- 6. a full disk ------------------------------------------------------------------------------


def test_creating_a_run_on_a_full_disk_answers_507_and_leaves_nothing(lab, monkeypatch):
    store = lab.manager.store
    before = len(lab.get("/api/runs").json()["runs"])

    def full(*args, **kwargs):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(store, "insert_run", full)
    r = lab.post("/api/runs", json=WALK)
    assert r.status_code == 507 and r.headers["content-type"] == "application/json"
    assert "no space left on device" in r.json()["message"]
    monkeypatch.undo()

    # The run's config.json on a full disk: the row just inserted is removed again.
    monkeypatch.setattr(
        "pathlib.Path.write_text",
        lambda *a, **k: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")),
    )
    r = lab.post("/api/runs", json=WALK)
    assert r.status_code == 507 and "no space left on device" in r.json()["detail"]
    monkeypatch.undo()
    assert len(lab.get("/api/runs").json()["runs"]) == before  # nothing half-made is listed
    r = lab.post("/api/runs", json={**WALK, "params": {"steps": 50, "figures": False}})
    assert r.status_code == 201  # space freed: it works again
    _poll(lab, r.json()["id"], lambda row: row["status"] == "finished")


def test_a_worker_that_dies_writing_a_checkpoint_fails_naming_the_full_disk(lab):
    run_id = lab.post("/api/runs", json={**WALK, "paused": True}).json()["id"]
    _poll(lab, run_id, lambda r: r["status"] == "paused")
    folder = lab.data / "runs" / run_id
    (folder / "checkpoints").mkdir(exist_ok=True)
    (folder / "checkpoints" / ".latest.json.tmp").symlink_to(DEV_FULL)
    (folder / "error.txt").symlink_to(DEV_FULL)  # the disk is full for the traceback too
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    row = _poll(lab, run_id, lambda r: r["status"] not in ("running", "paused"), timeout=60)
    assert row["status"] == "failed", row
    assert "no space left on device" in row["error"]
    assert str(lab.data) not in row["error"]
    assert lab.manager.live_pids() == []


def test_the_pump_survives_an_unwritable_store_without_flooding_the_log(lab, caplog):
    run_id = lab.post("/api/runs", json=WALK).json()["id"]
    row = _poll(lab, run_id, lambda r: r["status"] == "running" and r["pid"])
    store = lab.manager.store
    real = store.update_run

    def full(*args, **kwargs):
        raise sqlite3.OperationalError("database or disk is full")

    caplog.set_level(logging.ERROR, logger="soda.server")
    store.update_run = full  # the disk fills up
    try:
        os.kill(row["pid"], signal.SIGKILL)
        time.sleep(3.0)  # about 150 pump cycles, every one failing to record the death
        pump_errors = [r for r in caplog.records if "run pump" in r.getMessage()]
        assert 1 <= len(pump_errors) <= 2, len(pump_errors)
    finally:
        store.update_run = real  # space freed
    row = _poll(lab, run_id, lambda r: r["status"] == "crashed", timeout=30)
    assert "SIGKILL" in row["error"]


# -- 8a. a server killed under its worker --------------------------------------------------------


def test_an_orphaned_worker_writes_no_checkpoint_the_server_never_heard_of(tmp_path):
    """A worker whose server died exits without a checkpoint: metrics it sent since the last
    one may be lost with the server, and the resumed run must log them again."""
    ctx = mp.get_context("spawn")
    spec = {
        "run_id": "orphan",
        "kind": "walk",
        "map": "tmaze",
        "map_spec": "tmaze",
        "seed": 0,
        "params": {"steps": 1000, "history_every": 1, "figures": False},
        "run_dir": str(tmp_path),
        "resume": False,
        "speed": "max",
        "paused": False,
        "checkpoint_every_s": 3600,
    }
    control, status = ctx.Queue(), ctx.Queue()
    _snap_read, snap_write = ctx.Pipe(duplex=False)  # the snapshot channel's two ends
    # parent_pid names a process that is not its parent: it finds itself orphaned at once.
    proc = ctx.Process(target=worker.main, args=(spec, control, status, snap_write, 1), daemon=True)
    proc.start()
    proc.join(120)
    assert proc.exitcode == 3
    assert latest_checkpoint(tmp_path) is None
    assert not (tmp_path / "checkpoints").exists() or not any((tmp_path / "checkpoints").iterdir())


# -- 8b. a run whose folder was deleted ----------------------------------------------------------


def test_resuming_a_run_whose_folder_was_deleted_is_refused(lab):
    import shutil

    run_id = lab.post("/api/runs", json=WALK).json()["id"]
    _poll(lab, run_id, lambda r: r["progress"].get("checkpoint_step", 0) > 0)
    lab.manager.shutdown()  # as at a server's exit: the run is interrupted
    assert lab.get(f"/api/runs/{run_id}").json()["status"] == "interrupted"
    shutil.rmtree(lab.data / "runs" / run_id)
    r = lab.post(f"/api/runs/{run_id}/resume")
    assert r.status_code == 409 and "deleted" in r.json()["detail"]
    assert lab.get(f"/api/runs/{run_id}").json()["status"] == "interrupted"


# -- a stop or a shutdown while a worker is being spawned -----------------------------------------


def _held_spawn(manager, monkeypatch):
    """Hold every spawn between taking the run off the queue and starting its worker (under
    load a spawn takes seconds): the moment a stop or a shutdown once slipped through."""
    import threading

    entered, release = threading.Event(), threading.Event()
    real = manager._spawn

    def held(*args, **kwargs):
        entered.set()
        release.wait(30)
        return real(*args, **kwargs)

    monkeypatch.setattr(manager, "_spawn", held)
    return entered, release


def test_a_run_stopped_while_its_worker_starts_leaves_no_worker(lab, monkeypatch):
    import threading

    entered, release = _held_spawn(lab.manager, monkeypatch)
    run_id = lab.post("/api/runs", json={**WALK, "paused": True}).json()["id"]
    assert entered.wait(30)  # off the queue, no worker yet
    answer: dict = {}
    stopper = threading.Thread(
        target=lambda: answer.update(lab.post(f"/api/runs/{run_id}/stop").json())
    )
    stopper.start()
    time.sleep(0.3)
    release.set()
    stopper.join(60)
    assert answer.get("status") == "stopped", answer
    time.sleep(1.0)  # a worker spawned after the stop would be alive by now
    assert lab.manager.live_pids() == []
    assert lab.get(f"/api/runs/{run_id}").json()["status"] == "stopped"


def test_a_shutdown_while_a_worker_starts_leaves_no_worker(lab, monkeypatch):
    import threading

    entered, release = _held_spawn(lab.manager, monkeypatch)
    run_id = lab.post("/api/runs", json=WALK).json()["id"]
    assert entered.wait(30)
    threading.Timer(0.3, release.set).start()
    lab.manager.shutdown()
    assert lab.manager.live_pids() == []
    assert lab.get(f"/api/runs/{run_id}").json()["status"] == "interrupted"
