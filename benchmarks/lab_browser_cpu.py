"""Where a watching browser's CPU goes: chromium's CPU per process type, per condition.

    .venv/bin/python benchmarks/lab_browser_cpu.py [--window 8]

``benchmarks/lab_viewer.py`` found that a headless chromium watching the lab on this
2-core machine costs learning about a third of its speed, while a non-rendering websocket
viewer costs nothing. This asks why, in one run: it starts ``soda serve --scene-hz HZ`` for
HZ in 30, 3 and 1, an ``explore`` run at speed ``max`` in the T-Maze, and opens the lab page
in headless chromium (SwiftShader: software WebGL) at 1440 x 1000 and at 400 x 300. For
each condition it reports, over ``--window`` seconds: chromium's CPU (% of one core) split
by process type (``gpu-process`` is where SwiftShader draws the WebGL scene, ``renderer``
runs the page's and viser's JavaScript), the frames the scene drew per second
(requestAnimationFrame callbacks in the scene's frame) and the run's steps/s. A page with
no run shows the idle cost.

Plumbing shared with ``lab_viewer.py`` (``lab_server``, ``start_run``, chromium flags).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_viewer import CHROMIUM, CHROMIUM_ARGS, lab_server, start_run

COUNT_FRAMES_JS = """(() => { window.__frames = 0; const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((t) => { window.__frames++; cb(t); }); })()"""


MARKER = f"--soda-bench-{os.getpid()}"  # an ignored flag that finds our browser process


def chromium_cpu() -> dict[str, float]:
    """CPU seconds so far of our chromium's process tree, summed per ``--type`` (plumbing;
    other chromiums on the machine are left out)."""
    tick = os.sysconf("SC_CLK_TCK")
    procs: dict[int, tuple[int, str, float]] = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        procs[int(pid)] = (int(fields[1]), cmd, (float(fields[11]) + float(fields[12])) / tick)
    todo = [pid for pid, (_, cmd, _) in procs.items() if MARKER in cmd and "--type=" not in cmd]
    out: dict[str, float] = {}
    seen: set[int] = set()
    while todo:
        pid = todo.pop()
        if pid in seen or pid not in procs:
            continue
        seen.add(pid)
        _, cmd, cpu = procs[pid]
        kind = cmd.split("--type=")[1].split()[0] if "--type=" in cmd else "browser"
        out[kind] = out.get(kind, 0.0) + cpu
        todo += [c for c, (ppid, _, _) in procs.items() if ppid == pid]
    return out


def measure(browser, base, api, run_id, size, window) -> dict[str, float]:
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.add_init_script(COUNT_FRAMES_JS)
    page.goto(base + "/")
    time.sleep(4)  # the scene loads and settles
    frame = next((f for f in page.frames if "/viser/" in f.url), page.main_frame)
    f0 = frame.evaluate("() => window.__frames || 0")
    c0, t0 = chromium_cpu(), time.perf_counter()
    s0 = api.get(f"/api/runs/{run_id}").json()["progress"]["steps"] if run_id else 0
    time.sleep(window)
    c1, t1 = chromium_cpu(), time.perf_counter()
    s1 = api.get(f"/api/runs/{run_id}").json()["progress"]["steps"] if run_id else 0
    f1 = frame.evaluate("() => window.__frames || 0")
    page.close()
    dt = t1 - t0
    row = {k: 100 * (c1[k] - c0.get(k, 0.0)) / dt for k in c1}
    row["frames_per_s"] = (f1 - f0) / dt
    row["steps_per_s"] = (s1 - s0) / dt
    return row


def main() -> None:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window", type=float, default=8.0, help="seconds per condition")
    args = parser.parse_args()
    print(
        "| scene updates/s (max) | run | viewport | chromium total % | gpu-process % | renderer % | scene frames/s | run steps/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=[*CHROMIUM_ARGS, MARKER])
        for hz in (30, 3, 1):
            with (
                lab_server("--scene-hz", str(hz)) as base,
                httpx.Client(base_url=base, timeout=10) as api,
            ):
                conditions = [(None, (1440, 1000))] if hz == 30 else []
                run_id = start_run(api, 1)
                conditions += [(run_id, (1440, 1000)), (run_id, (400, 300))]
                for rid, size in conditions:
                    r = measure(browser, base, api, rid, size, args.window)
                    total = sum(v for k, v in r.items() if k not in ("frames_per_s", "steps_per_s"))
                    print(
                        f"| {hz} | {'explore at max' if rid else 'none'} | {size[0]} x {size[1]} | "
                        f"{total:.0f} | {r.get('gpu-process', 0):.0f} | {r.get('renderer', 0):.0f} | "
                        f"{r['frames_per_s']:.1f} | {r['steps_per_s']:,.0f} |",
                        flush=True,
                    )
        browser.close()


if __name__ == "__main__":
    main()
