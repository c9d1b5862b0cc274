"""The local pool's workers do not outlive a killed run (``runner._in_worker``)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

SCRIPT = textwrap.dedent(
    """
    import os, sys, time
    from soda.experiments.runner import run_agents

    def work(task, report):
        with open(task["pidfile"], "w") as f:
            f.write(str(os.getpid()))
        while True:  # an agent that would run for ever, reporting its episodes
            time.sleep(0.02)
            report(1)

    if __name__ == "__main__":
        progress = (lambda k, n: None) if os.environ.get("PROGRESS") else None
        run_agents(work, [{"pidfile": p} for p in sys.argv[1:]], workers=2, progress=progress)
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has exited (nobody reaped it yet)


def _children(pid: int) -> list[int]:
    """Every live process whose parent is ``pid``."""
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if int(fields[1]) == pid and fields[0] not in ("Z", "X"):
            kids.append(int(stat.parent.name))
    return kids


@pytest.mark.parametrize("with_progress", [False, True])
def test_pool_workers_exit_when_the_run_is_killed(tmp_path, with_progress):
    """Every process the run started goes: its workers, and any helper of the pool (a
    ``multiprocessing.Manager`` serving the progress queue once outlived a killed run)."""
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    pidfiles = [tmp_path / "w0.pid", tmp_path / "w1.pid"]
    argv = [sys.executable, str(script), *map(str, pidfiles)]
    proc = subprocess.Popen(argv, env=os.environ | {"PROGRESS": "1" if with_progress else ""})
    try:
        deadline = time.monotonic() + 120
        while not all(p.is_file() and p.read_text() for p in pidfiles):
            assert proc.poll() is None and time.monotonic() < deadline, "workers never started"
            time.sleep(0.1)
        pids = sorted(set(_children(proc.pid)) | {int(p.read_text()) for p in pidfiles})
        assert all(_alive(pid) for pid in pids)
    finally:
        proc.kill()  # SIGKILL: the run cannot clean up after itself
        proc.wait()
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    survivors = [pid for pid in pids if _alive(pid)]
    for pid in survivors:
        os.kill(pid, 9)
    assert not survivors, "pool workers kept running after their run was killed"
