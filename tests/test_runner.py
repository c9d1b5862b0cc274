"""The local pool's workers do not outlive a killed run (``runner._in_worker``)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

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
        run_agents(work, [{"pidfile": p} for p in sys.argv[1:]], workers=2)
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has exited (nobody reaped it yet)


def test_pool_workers_exit_when_the_run_is_killed(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    pidfiles = [tmp_path / "w0.pid", tmp_path / "w1.pid"]
    proc = subprocess.Popen([sys.executable, str(script), *map(str, pidfiles)])
    try:
        deadline = time.monotonic() + 120
        while not all(p.is_file() and p.read_text() for p in pidfiles):
            assert proc.poll() is None and time.monotonic() < deadline, "workers never started"
            time.sleep(0.1)
        pids = [int(p.read_text()) for p in pidfiles]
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
