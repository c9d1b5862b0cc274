"""The web lab under load: learning throughput with a viewer, and API latency, in one run.

    .venv/bin/python benchmarks/lab_viewer.py [--pairs 4] [--window 6] [--requests 500]

Starts one ``soda serve`` on a free port with a temporary data folder, then measures:

1. **Learning throughput with and without a viewer, side by side in one run.** One
   ``explore`` run at speed ``max`` in the T-Maze, watched by the scene, measured in
   alternating windows of ``--window`` s with the viewer off and on (off/on, on/off, ...,
   ``--pairs`` pairs), so the machine's drifting load hits both alike. Viewers:

   - ``stream``: a websocket client reading the scene through the relay (``/viser/ws``)
     exactly as the browser's client does, without rendering: the server-side cost of a
     viewer at 30 Hz;
   - ``browser``: headless chromium on the lab page; its iframe renders the scene with
     SwiftShader, i.e. on this machine's two cores, which a user's own browser would not
     share with the run.

   Throughput = steps advanced / seconds, from the run's live progress
   (``GET /api/runs/{id}``) timed here. Ratio = on / off (target >= 95 %). "viewer
   updates/s": websocket messages/s the ``stream`` client read (viser batches several
   updates into one message); robot pose changes/s the ``browser`` scene applied.

2. **API latency while two runs use both cores.** ``--requests`` sequential
   ``GET /api/runs`` and as many ``GET /api/health`` from one keep-alive client to
   127.0.0.1: idle, then under two ``explore`` runs at ``max`` (one watched by the scene),
   then also with a ``stream`` viewer. Reported: p50, p99, max in ms (target p99 < 100 ms).

3. **The scene alone**: CPU share of ``LabScene`` in this process at 30 updates/s, with no
   client and with one websocket client (``scene_cpu``).

Prints Markdown tables (for ``docs/benchmarks.md``, "The web lab"). Timings vary with the machine's
other load; the on/off pairing is what makes the ratio meaningful.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--disable-component-update",
    "--disable-sync",
]
POSE_COUNTER_JS = """() => {
  if (window.__sodaPoseChanges !== undefined) return;
  window.__sodaPoseChanges = 0;
  let last = null;
  setInterval(() => {
    const m = window.__viserMutable;
    const n = m && m.nodeRefFromName && m.nodeRefFromName["/robot"];
    if (!n) return;
    const key = n.position.x + "," + n.position.y + "," + n.quaternion.z;
    if (key !== last) { window.__sodaPoseChanges += 1; last = key; }
  }, 4);
}"""


# -- the server ------------------------------------------------------------------------------


@contextlib.contextmanager
def lab_server(*extra: str) -> Iterator[str]:
    """``soda serve --port 0 [extra...]`` in a temporary data folder; yields its base URL."""
    data = Path(tempfile.mkdtemp(prefix="soda-lab-bench-"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "soda.cli", "serve", "--port", "0", "--data", str(data), *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    url = None
    deadline = time.monotonic() + 60
    while url is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        url = m.group(1) if m else None
    if url is None:
        proc.kill()
        raise SystemExit("soda serve did not start")
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
    try:
        yield url.rstrip("/")
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(data, ignore_errors=True)


def start_run(api: httpx.Client, seed: int) -> str:
    body = {"kind": "explore", "map": "tmaze", "seed": seed, "params": {"steps": 50_000_000}}
    r = api.post("/api/runs", json={**body, "speed": "max"})
    r.raise_for_status()
    run_id = r.json()["id"]
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        row = api.get(f"/api/runs/{run_id}").json()
        if row["status"] == "running" and row["progress"].get("steps", 0) > 0:
            return run_id
        time.sleep(0.2)
    raise SystemExit(f"run {run_id} never started")


def steps_now(api: httpx.Client, run_id: str) -> tuple[int, float]:
    """(live steps, the time they were read): the midpoint of the request, this clock."""
    t0 = time.perf_counter()
    steps = int(api.get(f"/api/runs/{run_id}").json()["progress"]["steps"])
    return steps, (t0 + time.perf_counter()) / 2


# -- viewers ---------------------------------------------------------------------------------


class StreamViewer:
    """Reads the scene's websocket through the relay like a browser, without rendering."""

    def __init__(self, base: str, path: str = "/viser/ws") -> None:
        import viser

        self.url = base.replace("http://", "ws://") + path
        self.protocol = f"viser-v{viser.__version__}"
        self.messages = 0
        self.nbytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    async def _run(self) -> None:
        from websockets.asyncio.client import connect

        async with connect(self.url, subprotocols=[self.protocol], max_size=None) as ws:  # type: ignore[list-item]
            while not self._stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=0.25)
                except TimeoutError:
                    continue
                self.messages += 1
                self.nbytes += len(msg)

    def __enter__(self) -> StreamViewer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def count(self) -> int:
        return self.messages


class BrowserViewer:
    """The lab page in a headless chromium tab; counts the pose changes its scene applies.

    The browser process is shared (``shared``); each viewer is one tab, closed on exit.
    """

    def __init__(self, base: str, shared: object) -> None:
        self.base = base
        self.browser = shared

    def __enter__(self) -> BrowserViewer:
        self.page = self.browser.new_page(viewport={"width": 1440, "height": 1000})  # type: ignore[attr-defined]
        self.page.goto(self.base + "/")
        deadline = time.monotonic() + 30
        self.frame = None
        while self.frame is None and time.monotonic() < deadline:
            self.frame = next((f for f in self.page.frames if "/viser/" in f.url), None)
            time.sleep(0.1)
        assert self.frame is not None, "the lab page never loaded the scene"
        self.frame.wait_for_function("() => window.__viserMutable", timeout=30_000)
        self.frame.evaluate(POSE_COUNTER_JS)
        return self

    def __exit__(self, *exc: object) -> None:
        self.page.close()

    def count(self) -> int:
        assert self.frame is not None
        return int(self.frame.evaluate("() => window.__sodaPoseChanges || 0"))


# -- measurements ----------------------------------------------------------------------------


def paired_throughput(
    api: httpx.Client,
    make_viewer,
    pairs: int,
    window: float,
    settle: float,
    seed: int,
    run_cores: set[int] | None = None,
) -> dict[str, list[float]]:
    """One run; ``pairs`` x (viewer off, viewer on) windows, order alternating per pair.

    ``run_cores``: pin the run's worker process to these cores (both windows alike).
    """
    run_id = start_run(api, seed)
    if run_cores is not None:
        pid = api.get(f"/api/runs/{run_id}").json().get("pid")
        if pid:
            os.sched_setaffinity(int(pid), run_cores)
    api.post("/api/scene/watch", json={"run_id": run_id}).raise_for_status()
    out: dict[str, list[float]] = {"off": [], "on": [], "hz": []}
    try:
        time.sleep(2.0)
        for k in range(pairs):
            for state in ("off", "on") if k % 2 == 0 else ("on", "off"):
                viewer = make_viewer() if state == "on" else contextlib.nullcontext()
                with viewer as v:
                    time.sleep(settle if state == "on" else 0.5)
                    s0, t0 = steps_now(api, run_id)
                    c0 = v.count() if v is not None else 0
                    time.sleep(window)
                    s1, t1 = steps_now(api, run_id)
                    c1 = v.count() if v is not None else 0
                out[state].append((s1 - s0) / (t1 - t0))
                if state == "on":
                    out["hz"].append((c1 - c0) / (t1 - t0))
                print(
                    f"  pair {k} viewer {state:3s} {out[state][-1]:10,.0f} steps/s", file=sys.stderr
                )
    finally:
        api.post(f"/api/runs/{run_id}/stop")
    return out


def latency(base: str, api: httpx.Client, n: int) -> dict[str, dict[str, np.ndarray]]:
    """Latency of two endpoints: idle, then with two runs at max, then also watched."""

    def sample(client: httpx.Client) -> dict[str, np.ndarray]:
        out: dict[str, list[float]] = {"/api/runs": [], "/api/health": []}
        for _ in range(n):
            for path, times in out.items():
                t = time.perf_counter()
                client.get(path).raise_for_status()
                times.append(1000 * (time.perf_counter() - t))
        return {k: np.array(v) for k, v in out.items()}

    results: dict[str, dict[str, np.ndarray]] = {}
    with httpx.Client(base_url=base, timeout=30) as client:
        results["idle"] = sample(client)
        runs = [start_run(api, 100), start_run(api, 101)]
        try:
            api.post("/api/scene/watch", json={"run_id": runs[0]}).raise_for_status()
            time.sleep(2.0)
            results["two runs at max"] = sample(client)
            with StreamViewer(base):
                time.sleep(2.0)
                results["two runs at max + scene viewer"] = sample(client)
            busy = [api.get(f"/api/runs/{r}").json()["status"] for r in runs]
            assert busy == ["running", "running"], busy
        finally:
            for r in runs:
                api.post(f"/api/runs/{r}/stop")
    return results


def scene_cpu(seconds: float) -> dict[str, float]:
    """CPU share of one core that ``LabScene`` takes at 30 snapshots/s, in this process.

    Fake snapshots in the backend's format (pose, 180 ranges, Top-n, curves, ...), pushed
    at 100 Hz (the writer applies at most 30 Hz); with no client, then with one websocket
    client on viser's own port.
    """
    from soda_lab.scene.scene import LabScene

    from soda.sim.mapio import load_map

    scene = LabScene()
    scene.set_map(load_map("tmaze"))
    scene.set_prototypes(np.random.default_rng(0).uniform(0.2, 5, (60, 180)), range(60))
    stop = threading.Event()

    def feed() -> None:
        rng = np.random.default_rng(1)
        i = 0
        while not stop.is_set():
            i += 1
            scene.update(
                {
                    "run_id": "bench",
                    "kind": "explore",
                    "map": "tmaze",
                    "steps": i,
                    "episodes": i // 300,
                    "pose": [1 + (i % 800) / 100, 5.0, 0.01 * i],
                    "ranges": rng.uniform(0.3, 5.0, 180).tolist(),
                    "stall": False,
                    "winner": i % 60,
                    "top_n": [(i + k) % 60 for k in range(5)],
                    "gng": {"units": 60, "edges": 120, "error": 0.02},
                    "curves": None,
                    "option": None,
                    "dstates": [[1.0, 5.0], [5.0, 5.0]],
                }
            )
            time.sleep(0.01)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    out: dict[str, float] = {}
    try:
        for label in ("no client", "one client"):
            viewer: contextlib.AbstractContextManager = contextlib.nullcontext()
            if label == "one client":
                viewer = StreamViewer(f"http://127.0.0.1:{scene.port}", path="")
            with viewer:
                time.sleep(1.0)
                c0, w0, f0 = time.process_time(), time.perf_counter(), scene.frames_applied
                time.sleep(seconds)
                c1, w1, f1 = time.process_time(), time.perf_counter(), scene.frames_applied
            out[label] = 100 * (c1 - c0) / (w1 - w0)
            out[label + " Hz"] = (f1 - f0) / (w1 - w0)
    finally:
        stop.set()
        feeder.join(timeout=5)
        scene.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=4, help="off/on window pairs per viewer")
    parser.add_argument("--window", type=float, default=6.0, help="seconds measured per window")
    parser.add_argument("--requests", type=int, default=500, help="requests per endpoint")
    parser.add_argument("--no-browser", action="store_true", help="skip the chromium viewer")
    args = parser.parse_args()

    with contextlib.ExitStack() as stack:
        base = stack.enter_context(lab_server())
        api = stack.enter_context(httpx.Client(base_url=base, timeout=30))
        warm = start_run(api, 999)  # pays numba's first compile outside any window
        api.post(f"/api/runs/{warm}/stop")
        viewers = {"stream": (lambda: StreamViewer(base), 2.0, None)}
        if not args.no_browser and CHROMIUM.exists():
            try:
                from playwright.sync_api import sync_playwright

                pw = stack.enter_context(sync_playwright())
                chromium = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
                stack.callback(chromium.close)
                viewers["browser"] = (lambda: BrowserViewer(base, chromium), 5.0, None)
                if (os.cpu_count() or 1) >= 2 and shutil.which("taskset"):
                    # The browser as it is used: on a machine of its own, here core 1, with
                    # the run's worker alone on core 0 (the server itself stays unpinned).
                    wrapper = Path(tempfile.mkdtemp(prefix="soda-bench-")) / "chromium"
                    wrapper.write_text(f'#!/bin/sh\nexec taskset -c 1 {CHROMIUM} "$@"\n')
                    wrapper.chmod(0o755)
                    pinned = pw.chromium.launch(executable_path=str(wrapper), args=CHROMIUM_ARGS)
                    stack.callback(pinned.close)
                    viewers["browser, own core"] = (lambda: BrowserViewer(base, pinned), 5.0, {0})
            except ImportError:
                pass
        results = {}
        for i, (name, (make, settle, *cores)) in enumerate(viewers.items()):
            print(f"viewer {name}:", file=sys.stderr)
            run_cores = cores[0] if cores else None
            results[name] = paired_throughput(
                api, make, args.pairs, args.window, settle, i, run_cores
            )
        lat = latency(base, api, args.requests)
    cpu_share = scene_cpu(2 * args.window)

    cpu = f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}"
    print(f"{cpu}. Explore run in the T-Maze at speed max; {args.pairs} off/on pairs of")
    print(f"{args.window:.0f} s windows per viewer, one run per viewer.\n")
    print(
        "| viewer | steps/s off | steps/s on | on / off | on / off per pair (min-max) | viewer updates/s |"
    )
    print("|---|---|---|---|---|---|")
    for name, r in results.items():
        off, on = float(np.mean(r["off"])), float(np.mean(r["on"]))
        per = np.array(r["on"]) / np.array(r["off"])
        print(
            f"| {name} | {off:,.0f} | {on:,.0f} | {100 * on / off:.1f} % | "
            f"{100 * per.min():.0f}-{100 * per.max():.0f} % | {np.mean(r['hz']):.1f} |"
        )
    print(f"\nAPI latency, {args.requests} sequential requests per endpoint and condition:\n")
    print("| condition | endpoint | p50 ms | p99 ms | max ms |")
    print("|---|---|---|---|---|")
    for cond, per_path in lat.items():
        for path, t in per_path.items():
            p50, p99 = np.percentile(t, 50), np.percentile(t, 99)
            print(f"| {cond} | GET {path} | {p50:.1f} | {p99:.1f} | {t.max():.1f} |")
    print(f"\nLabScene alone (in this process), {2 * args.window:.0f} s each:\n")
    print("| scene | CPU, % of one core | updates applied/s |")
    print("|---|---|---|")
    for label in ("no client", "one client"):
        print(f"| {label} | {cpu_share[label]:.1f} | {cpu_share[label + ' Hz']:.1f} |")


if __name__ == "__main__":
    main()
