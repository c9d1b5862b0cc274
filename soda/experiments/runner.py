"""Fan independent agents out over cores: a local process pool (default) or Ray.

    results = run_agents(fn, tasks, workers=2)                         # local, spawn context
    results = run_agents(fn, tasks, workers=8, backend="ray")          # local Ray
    results = run_agents(fn, tasks, backend="ray", address="HOST:6379")  # a Ray cluster

``fn(task, report)`` is a module-level function (it is pickled) that runs one agent from
its ``task`` dict and calls ``report(n)`` after every ``n`` finished units of work
(episodes); it returns a picklable result. ``run_agents`` returns the results in the order
of ``tasks``, whatever the backend, the number of workers or the order of completion.

Reproducibility: a task carries everything its agent depends on, its seed included, and
the seed is derived from the experiment's identity (``agent_seed(seed, route, condition,
gng, agent)``) alone, so the same seeds give the same results on every backend and for any
number of workers.

Stop and resume: the task functions checkpoint their agent every N episodes into the task's
own folder and, when started again, skip a finished agent (its result file is there) and
continue an unfinished one from its last checkpoint (``soda.experiments.e6_common``).
Stopping a run (Ctrl-C, a killed job) loses at most the episodes since each agent's last
checkpoint; the runner itself keeps no state. A pool worker whose run was killed (its
parent process is gone) exits at its next ``report`` instead of running its agent on.

Ray (optional: ``pip install '.[ray]'``) is imported only when asked for. Its usage
statistics are switched off, the dashboard is not started, a local instance binds to
127.0.0.1 (it works without a network) and keeps its files in a temporary folder; with
``address`` it joins an existing cluster instead. One task needs one CPU.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_mod
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

BACKENDS = ("local", "ray")

TaskFn = Callable[[dict[str, Any], Callable[[int], None]], Any]
"""``fn(task, report) -> result``; ``report(n)``: n more units of work are done (any
picklable value is passed on as it is: ``e4_features`` reports its ``ExploreProgress``)."""
ProgressFn = Callable[[int, Any], None]
"""``progress(task index, what the task reported)``, called in the calling process."""

CONDITION_CODES = {"A0": 0, "A1": 1, "TF": 2, "A1-oracle": 1}
"""Seed codes; the oracle A1 shares A1's seeds (a paired comparison: same noise, same draws)."""


def agent_seed(seed: int, route: int, condition: str | int, gng: int, agent: int) -> int:
    """The seed of one agent: a 32-bit function of (experiment seed, route index,
    condition, GNG index, agent index) alone (``numpy.random.SeedSequence``)."""
    code = CONDITION_CODES[condition] if isinstance(condition, str) else int(condition)
    key = [int(seed), int(route), code, int(gng), int(agent)]
    return int(np.random.SeedSequence(key).generate_state(1)[0])


def run_agents(
    fn: TaskFn,
    tasks: Sequence[dict[str, Any]],
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: ProgressFn | None = None,
) -> list[Any]:
    """``[fn(task, report) for task in tasks]`` on ``backend`` with ``workers`` processes.

    ``local``: in this process when ``workers == 1``, else a spawn-context process pool.
    ``ray``: Ray tasks (``workers`` CPUs for a local instance; ignored with ``address``).
    Tasks are *submitted* in decreasing ``task.get("cost", 0)`` (long ones first, for load
    balance) but results come back in the order of ``tasks``.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    tasks = list(tasks)
    order = sorted(range(len(tasks)), key=lambda k: -float(tasks[k].get("cost", 0)))
    if backend == "ray":
        return _run_ray(fn, tasks, order, workers, address, progress)
    if address is not None:
        raise ValueError("--address is only meaningful with the ray backend")
    if workers == 1 or len(tasks) <= 1:
        out: list[Any] = [None] * len(tasks)
        for k in order:
            out[k] = fn(tasks[k], _reporter(progress, k))
        return out
    return _run_pool(fn, tasks, order, workers, progress)


# -- local process pool (plumbing) -------------------------------------------------------------


def _reporter(progress: ProgressFn | None, k: int) -> Callable[[int], None]:
    if progress is None:
        return lambda n: None
    return lambda n: progress(k, n)


_progress_queue: Any = None
"""In a pool worker: the run's progress queue (``_init_worker``), or None."""


def _init_worker(q: Any) -> None:
    global _progress_queue
    _progress_queue = q


def _in_worker(fn: TaskFn, index: int, task: dict[str, Any]) -> Any:
    parent = os.getppid()
    q = _progress_queue

    def report(n: int) -> None:
        if os.getppid() != parent:  # the run was killed: an orphan must not go on computing
            os._exit(1)
        if q is not None:
            q.put((index, n))

    return fn(task, report)


def _run_pool(
    fn: TaskFn,
    tasks: list[dict[str, Any]],
    order: list[int],
    workers: int,
    progress: ProgressFn | None,
) -> list[Any]:
    # The progress queue reaches the workers when they start (``initargs``), not through a
    # ``Manager``: a manager is a server process of its own, which outlived a killed run.
    ctx = multiprocessing.get_context("spawn")
    results: list[Any] = [None] * len(tasks)
    q = ctx.Queue() if progress is not None else None
    with ProcessPoolExecutor(
        max_workers=min(workers, len(tasks)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(q,),
    ) as pool:
        futures = {pool.submit(_in_worker, fn, k, tasks[k]): k for k in order}
        pending = set(futures)
        try:
            while pending:
                if q is not None:
                    _drain(q, progress)  # type: ignore[arg-type]
                else:
                    time.sleep(0.05)
                for f in [f for f in pending if f.done()]:
                    pending.discard(f)
                    results[futures[f]] = f.result()  # re-raises a worker's error
        except BaseException:
            for f in pending:
                f.cancel()
            raise
    if q is not None:
        _drain(q, progress)  # type: ignore[arg-type]
        q.close()
    return results


def _drain(q: Any, progress: ProgressFn) -> None:
    while True:
        try:
            k, n = q.get(timeout=0.05)
        except queue_mod.Empty:
            return
        progress(k, n)


# -- Ray (plumbing) ------------------------------------------------------------------------------


def import_ray() -> Any:
    """``ray``, with its usage statistics off; a clear error when it is not installed."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise ImportError(
            "the ray backend needs Ray, which is not installed: pip install '.[ray]' "
            "(or pip install 'ray[default]>=2.6'); the default --backend local needs nothing"
        ) from None
    return ray


def _ray_entry(fn: TaskFn, task: dict[str, Any]) -> Any:
    return fn(task, lambda n: None)


def _run_ray(
    fn: TaskFn,
    tasks: list[dict[str, Any]],
    order: list[int],
    workers: int,
    address: str | None,
    progress: ProgressFn | None,
) -> list[Any]:
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        common = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is not None:
            ray.init(address=address, **common)
        else:
            temp = tempfile.mkdtemp(prefix="soda-ray-")
            ray.init(
                num_cpus=workers,
                _node_ip_address="127.0.0.1",
                _temp_dir=temp,
                **common,
            )
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_entry)
        refs = {remote.remote(fn, tasks[k]): k for k in order}
        results: list[Any] = [None] * len(tasks)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                k = refs[ref]
                results[k] = ray.get(ref)
                if progress is not None:
                    progress(k, int(tasks[k].get("units", 1)))
        return results
    finally:
        if started:
            ray.shutdown()
