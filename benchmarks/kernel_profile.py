"""Where a compiled episode's time goes: Linux ``perf`` samples by compiled function.

    .venv/bin/python benchmarks/kernel_profile.py [--kind TF|A1|A0] [--units 91] [--agents 16]

cProfile sees a compiled episode as one call, and ``perf`` alone sees numba's code as bare
addresses. This names them: it compiles the kernels afresh (a temporary numba cache, so
their LLVM modules are in memory, about two minutes), writes ``/tmp/perf-PID.map`` (the
file ``perf report`` reads for code it cannot name) from every compiled function of the
episode kernels, then runs ``perf record`` on itself while the agents of ``soda bench agent
--units N --agents K`` run their episodes. It prints each function's share of the samples,
and who called numba's reference counting (``NRT_incref``/``NRT_decref``, leaf functions:
the caller is the return address on the sampled stack). ``--annotate NAME`` also prints
the machine code of the compiled function NAME (a printed name, e.g.
``soda.learn.features.top_n_near``) with each instruction's samples, its hottest stretches
first (read from the process's memory and disassembled by ``objdump``). Needs ``perf``
(Debian's ``linux-perf``); not part of the tests.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time

os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="soda-profile-")  # before numba loads


def _readable(name: str) -> str:
    """``_ZN4soda3sim5world10step_batchB3v63B...`` -> ``soda.sim.world.step_batch``."""
    if not name.startswith("_ZN"):
        return name
    parts, i = [], 3
    while i < len(name) and name[i].isdigit():
        j = i
        while name[j].isdigit():
            j += 1
        n = int(name[i:j])
        parts.append(name[j : j + n])
        i = j + n
    return ".".join(parts) or name


def _symbols(dispatchers) -> list[tuple[int, int, str]]:
    """(address, size, short name) of every function compiled for ``dispatchers``."""
    starts = set()
    for disp in dispatchers:
        for cres in disp.overloads.values():
            lib = cres.library
            for f in lib._final_module.functions:
                if not f.is_declaration:
                    addr = lib.get_pointer_to_function(f.name)
                    if addr:
                        starts.add((addr, _readable(f.name)))
    ordered = sorted(starts)
    ends = [a for a, _ in ordered[1:]] + [ordered[-1][0] + 65536]
    return [(a, end - a, name) for (a, name), end in zip(ordered, ends, strict=True)]


def _callers(data_path: str, syms: list[tuple[int, int, str]]) -> collections.Counter:
    """Samples in NRT_incref/decref by the compiled function they return to."""
    starts = [s[0] for s in syms]

    def name(ip: int) -> str:
        i = bisect.bisect_right(starts, ip) - 1
        return syms[i][2] if i >= 0 and ip < syms[i][0] + syms[i][1] else "?"

    raw = open(data_path, "rb").read()
    dump = subprocess.run(
        ["perf", "report", "-D", "-i", data_path], capture_output=True, text=True
    ).stdout
    out: collections.Counter = collections.Counter()
    record = None
    for line in dump.splitlines():
        m = re.match(
            r"\d+ (0x[0-9a-f]+) \[0x[0-9a-f]+\]: PERF_RECORD_SAMPLE.*: (0x[0-9a-f]+)", line
        )
        if m:
            record = (int(m.group(1), 16), int(m.group(2), 16))
            continue
        m = re.match(r"\.\.\. ustack: size \d+, offset (0x[0-9a-f]+)", line)
        if m and record:
            where = name(record[1])
            if where in ("NRT_incref", "NRT_decref"):
                for slot in (0, 8):  # the return address, after at most one push
                    caller = name(
                        struct.unpack_from("<Q", raw, record[0] + int(m.group(1), 16) + slot)[0]
                    )
                    if caller != "?":
                        break
                out[caller] += 1
            record = None
    return out


def _annotate(data_path: str, syms: list[tuple[int, int, str]], name: str) -> None:
    """Print function ``name``'s instructions with their samples: the 12 hottest windows of
    24 instructions, hottest first (from the live code bytes, disassembled by objdump)."""
    import ctypes

    found = [s for s in syms if s[2] == name]
    if not found:
        print(f"\nno compiled function named {name}")
        return
    addr, size, _ = max(found, key=lambda s: s[1])
    size = min(size, 65536)
    code = os.path.join(os.environ["NUMBA_CACHE_DIR"], "code.bin")
    with open(code, "wb") as fh:
        fh.write(ctypes.string_at(addr, size))
    asm = subprocess.run(
        ["objdump", "-D", "-b", "binary", "-mi386:x86-64", f"--adjust-vma={addr:#x}", code],
        capture_output=True,
        text=True,
    ).stdout
    lines = []
    for line in asm.splitlines():
        m = re.match(r"\s*([0-9a-f]+):\s+(?:[0-9a-f]{2} )+\s*(.*)", line)
        if m:
            lines.append((int(m.group(1), 16), m.group(2).strip()))
    ips = subprocess.run(
        ["perf", "script", "-i", data_path, "-F", "ip", "--hide-call-graph"],
        capture_output=True,
        text=True,
    ).stdout.split()
    hits: collections.Counter = collections.Counter()
    for ip in ips:
        v = int(ip, 16) if re.fullmatch("[0-9a-f]+", ip) else -1
        if addr <= v < addr + size:
            hits[v] += 1
    total = sum(hits.values())
    print(f"\n{name}: {total} samples at {addr:#x}")
    counts = [hits.get(a, 0) for a, _ in lines]
    window = 24
    sums = [sum(counts[i : i + window]) for i in range(len(lines))]
    shown: set[int] = set()
    for _ in range(12):
        i = max(
            (k for k in range(len(lines)) if k not in shown), key=lambda k: sums[k], default=None
        )
        if i is None or sums[i] == 0:
            break
        print(f"--- {sums[i]} samples ({100 * sums[i] / max(total, 1):.1f} %)")
        for k in range(i, min(i + window, len(lines))):
            print(f"{counts[k]:6d}  {lines[k][0] - addr:6x}  {lines[k][1]}")
        shown.update(range(max(0, i - window + 1), i + window))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="TF", choices=("TF", "A1", "A0"))
    ap.add_argument("--units", type=int, default=91)
    ap.add_argument("--agents", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--annotate", metavar="NAME", help="a compiled function to annotate")
    args = ap.parse_args()

    from soda.experiments.nav_commands import _benchmark_features
    from soda.learn import batch, nav_kernels
    from soda.learn.navigation import NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map

    grid = load_map("tmaze")
    percept = Percept(_benchmark_features(grid, args.units, 0))
    task = resolve_task(grid)
    team = [NavigationAgent(grid, task, percept, args.kind, s) for s in range(args.agents)]

    def episodes() -> None:
        if args.kind == "A0":
            batch.run_a0_lockstep(team)
        else:
            for agent in team:
                agent.run_episode()

    episodes()  # compiles
    kernels = [
        nav_kernels._options_episode_parts,
        nav_kernels._a0_episode_parts,
        batch._a0_lockstep,
    ]
    syms = _symbols(k for k in kernels if k.overloads)
    with open(f"/tmp/perf-{os.getpid()}.map", "w") as fh:
        fh.writelines(f"{a:x} {n:x} {name}\n" for a, n, name in syms)
    data = os.path.join(os.environ["NUMBA_CACHE_DIR"], "perf.data")
    perf = subprocess.Popen(
        [
            "perf",
            "record",
            "-q",
            "-F",
            "2000",
            "--call-graph",
            "dwarf,4096",
            "-p",
            str(os.getpid()),
            "-o",
            data,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < args.seconds:
        episodes()
    perf.terminate()
    perf.wait()
    report = subprocess.run(
        ["perf", "report", "-i", data, "--no-children", "--sort", "sym", "-g", "none", "--stdio"],
        capture_output=True,
        text=True,
    ).stdout
    print(f"{args.kind}, {args.units} units, {args.agents} agents: share of perf samples")
    for line in report.splitlines():
        m = re.match(r"\s+([\d.]+)%\s+\[\.\]\s+(\S+)", line)
        if m and float(m.group(1)) >= 0.5:
            print(f"{float(m.group(1)):6.2f} %  {_readable(m.group(2))}")
    counts = _callers(data, syms)
    total = sum(counts.values())
    print(f"\nreference counting by caller ({total} samples):")
    for caller, n in counts.most_common(8):
        print(f"{n:6d}  {caller}")
    if args.annotate:
        _annotate(data, syms, args.annotate)


if __name__ == "__main__":
    try:
        sys.exit(main())
    finally:  # the temporary cache (kernels, perf.data) and the symbol map go with the run
        shutil.rmtree(os.environ["NUMBA_CACHE_DIR"], ignore_errors=True)
        if os.path.exists(f"/tmp/perf-{os.getpid()}.map"):
            os.remove(f"/tmp/perf-{os.getpid()}.map")
