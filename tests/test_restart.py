"""Checkpoints and restarts: a resumed run continues bit for bit; a killed server loses nothing.

1. In process: a run checkpointed part way and restored into a fresh object ends with the
   same GNG, world state and metrics as one that never stopped (and as
   ``soda.learn.explore.explore``), whatever the chunk sizes.
2. A real ``soda serve`` subprocess: start a run, wait for a scheduled checkpoint, SIGKILL
   the server; its worker dies too; after a restart the run is listed ``interrupted``,
   ``resume`` continues from the checkpoint's step (never from 0) and ends bit-identical to
   an uninterrupted run; a run that had finished before the kill is intact.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from soda_lab.params import ExploreParams, WalkParams
from soda_lab.runs.worker import ExploreRun, WalkRun, latest_checkpoint, write_checkpoint
from soda_lab.store import Store

from soda.learn.explore import explore
from soda.learn.gng import HomeostaticGNG
from soda.sim.mapio import load_map


def _same_gng(a: HomeostaticGNG, b: HomeostaticGNG) -> bool:
    sa, sb = a.state(), b.state()
    return sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


def _metrics(rows):
    return [(r["step"], r["key"], r["value"]) for r in rows if r["key"] != "wall_s"]


def test_explore_resume_is_bit_identical(tmp_path):
    grid = load_map("tmaze")
    params = ExploreParams(steps=7000, history_every=2000, chunk=2000, figures=False)
    whole = ExploreRun("a", grid, 5, params, tmp_path / "a")
    for n in (1, 3, 999, 2500, 4000):  # odd chunks: results must not depend on them
        whole.step_chunk(n)
    assert whole.done()

    part = ExploreRun("b", grid, 5, params, tmp_path / "b")
    for n in (1, 1500, 1700):
        part.step_chunk(n)
    first_rows = part.take_metrics()
    assert write_checkpoint(part) == 3201
    folder, step = latest_checkpoint(tmp_path / "b")
    assert step == 3201 and folder.name == "step-000000003201"
    again = ExploreRun("b", grid, 5, params, tmp_path / "b")
    again.restore(folder)
    assert again.steps == 3201
    while not again.done():
        again.step_chunk(1234)

    assert _same_gng(whole.gng, again.gng)
    assert np.array_equal(whole.world.poses, again.world.poses)
    assert np.array_equal(whole.world.steps, again.world.steps)
    rows = whole.take_metrics()
    assert _metrics(rows) == _metrics(first_rows + again.take_metrics())
    ref = explore(grid, params.to_config(5))
    assert _same_gng(ref.gng, whole.gng)
    # The lab's run is the library's explorer: the same history, record for record.
    for key in ("units", "quantisation_error", "growth_statistic"):
        assert [r["value"] for r in rows if r["key"] == key] == ref.history[key]
    assert [r["step"] for r in rows if r["key"] == "units"] == ref.history["step"]
    assert np.allclose(ref.trail, np.array(whole.trail))
    for run in (whole, again):
        run.finish("finished")
    assert (tmp_path / "b" / "gng.npz").is_file() and (tmp_path / "b" / "explore.json").is_file()


def test_walk_resume_is_bit_identical(tmp_path):
    grid = load_map("tmaze")
    params = WalkParams(steps=3000, figures=False)
    whole = WalkRun("a", grid, 2, params, tmp_path / "a")
    whole.step_chunk(3000)
    part = WalkRun("b", grid, 2, params, tmp_path / "b")
    part.step_chunk(1111)
    write_checkpoint(part)
    again = WalkRun("b", grid, 2, params, tmp_path / "b")
    again.restore(latest_checkpoint(tmp_path / "b")[0])
    again.step_chunk(5000)
    assert again.steps == 3000 and again.stalls == whole.stalls
    assert np.array_equal(whole.world.poses, again.world.poses)


def test_checkpoint_of_a_gng_not_yet_started(tmp_path):
    # One step walked: the GNG waits for its second scan; the checkpoint keeps the first.
    grid = load_map("tmaze")
    params = ExploreParams(steps=3000, figures=False)
    part = ExploreRun("c", grid, 0, params, tmp_path)
    part.step_chunk(1)
    assert part.gng is None
    write_checkpoint(part)
    again = ExploreRun("c", grid, 0, params, tmp_path)
    again.restore(latest_checkpoint(tmp_path)[0])
    again.step_chunk(2999)
    whole = ExploreRun("d", grid, 0, params, tmp_path / "d")
    whole.step_chunk(3000)
    assert _same_gng(whole.gng, again.gng)


# -- the real server ----------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(data: Path, port: int) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "soda.cli",
        "serve",
        "--port",
        str(port),
        "--data",
        str(data),
        "--checkpoint-every",
        "0.5",
        "--no-scene",
    ]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_up(proc: subprocess.Popen, url: str, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"server exited: {proc.stdout.read()}")
        try:
            if httpx.get(url + "/api/health", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError("server did not come up")


def _poll(client: httpx.Client, run_id: str, pred, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        row = client.get(f"/api/runs/{run_id}").json()
        if pred(row):
            return row
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out; last row {row}")
        time.sleep(0.05)


def _pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture
def servers():
    started: list[subprocess.Popen] = []
    workers: list[int] = []
    yield started, workers
    for proc in started:  # only the processes this test started, by their pid
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stdout:
            proc.stdout.close()
    for pid in workers:
        if _pid_alive(pid):
            os.kill(pid, signal.SIGKILL)


def test_sigkill_restart_resume(tmp_path, servers):
    started, workers = servers
    data = tmp_path / "data"
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    first = _serve(data, port)
    started.append(first)
    _wait_up(first, url)

    # A second server on the same port fails at once, saying why.
    busy = subprocess.run(
        [
            sys.executable,
            "-m",
            "soda.cli",
            "serve",
            "--port",
            str(port),
            "--data",
            str(tmp_path / "other"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert busy.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in busy.stderr

    steps = 30_000
    with httpx.Client(base_url=url, timeout=30) as c:
        done_id = c.post(
            "/api/runs",
            json={"kind": "walk", "speed": "max", "params": {"steps": 500, "figures": False}},
        ).json()["id"]
        _poll(c, done_id, lambda r: r["status"] == "finished")
        run_id = c.post(
            "/api/runs",
            json={
                "kind": "explore",
                "seed": 7,
                "speed": "x10",
                "params": {"steps": steps, "history_every": 5000, "figures": False},
            },
        ).json()["id"]
        row = _poll(c, run_id, lambda r: r["progress"].get("checkpoint_step", 0) > 0)
        worker_pid = row["pid"]
        workers.append(worker_pid)
        assert worker_pid and _pid_alive(worker_pid)

    first.send_signal(signal.SIGKILL)
    first.wait(10)
    # The worker notices its parent is gone and exits by itself.
    deadline = time.monotonic() + 10
    while _pid_alive(worker_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _pid_alive(worker_pid), "the worker outlived the killed server"
    ckpt = latest_checkpoint(data / "runs" / run_id)
    assert ckpt is not None
    ckpt_step = ckpt[1]
    assert 0 < ckpt_step < steps

    second = _serve(data, port)
    started.append(second)
    _wait_up(second, url)
    with httpx.Client(base_url=url, timeout=30) as c:
        runs = {r["id"]: r for r in c.get("/api/runs").json()["runs"]}
        assert runs[run_id]["status"] == "interrupted"
        # The orphaned worker wrote no checkpoint of its own (its last metrics died with the
        # server): the newest on disk is one the server recorded, or one written just
        # before the kill whose message it had no time to read.
        assert 0 < runs[run_id]["progress"]["checkpoint_step"] <= ckpt_step
        assert runs[done_id]["status"] == "finished" and runs[done_id]["progress"]["steps"] == 500
        assert c.post(f"/api/runs/{run_id}/pause").status_code == 409  # resume first

        r = c.post(f"/api/runs/{run_id}/resume")
        assert r.status_code == 200 and r.json()["progress"]["steps"] == ckpt_step
        assert r.json()["progress"]["checkpoint_step"] == ckpt_step
        row = _poll(c, run_id, lambda r: r["status"] == "running" and r["pid"])
        workers.append(row["pid"])
        # Still at x10: every step count seen until it has moved on is at or past the
        # checkpoint (a worker that started from 0 would show small counts first).
        seen = [row["progress"]["steps"]]
        deadline = time.monotonic() + 30
        while seen[-1] < ckpt_step + 20 and time.monotonic() < deadline:
            time.sleep(0.05)
            seen.append(c.get(f"/api/runs/{run_id}").json()["progress"]["steps"])
        assert min(seen) >= ckpt_step and seen[-1] >= ckpt_step + 20, seen
        assert c.post(f"/api/runs/{run_id}/speed", json={"speed": "max"}).status_code == 200
        row = _poll(c, run_id, lambda r: r["status"] in ("finished", "failed"))
        assert row["status"] == "finished", row
        assert row["progress"]["steps"] == steps
        units = c.get(f"/api/runs/{run_id}/metrics?key=units").json()["series"]["units"]
        assert units["step"] == [5000, 10000, 15000, 20000, 25000, 30000]  # no duplicates
        live_id = c.post(
            "/api/runs", json={"kind": "explore", "params": {"figures": False}}
        ).json()["id"]
        row = _poll(c, live_id, lambda r: r["progress"]["steps"] > 0)
        workers.append(row["pid"])

    # Graceful stop (SIGTERM): uvicorn shuts the app down (live runs checkpoint and become
    # interrupted), then re-raises the signal.
    second.send_signal(signal.SIGTERM)
    assert second.wait(30) in (0, -signal.SIGTERM)
    assert not _pid_alive(row["pid"])
    store = Store(data)
    try:
        live = store.get_run(live_id)
        assert live["status"] == "interrupted" and live["pid"] is None
        found = latest_checkpoint(data / "runs" / live_id)
        assert found is not None and found[1] == live["progress"]["steps"] > 0
    finally:
        store.close()

    # The resumed run ends exactly as an uninterrupted one.
    grid = load_map("tmaze")
    ref = explore(grid, ExploreParams(steps=steps, history_every=5000).to_config(7))
    assert _same_gng(ref.gng, HomeostaticGNG.load(data / "runs" / run_id / "gng"))
    store = Store(data)
    try:
        assert store.get_run(run_id)["status"] == "finished"
        assert store.get_run(done_id)["status"] == "finished"
    finally:
        store.close()
