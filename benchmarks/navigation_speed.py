"""Navigation agent speed: primitive steps per second of learning agents vs the simulator.

    .venv/bin/python benchmarks/navigation_speed.py [--steps N] [--maps tmaze,aces4]
                                                    [--profile] [--runner]

Per map, in one process (CPU seconds of this process, ``time.process_time``, so other
jobs on the machine distort the numbers less; wall-clock steps/s are printed beside):

1. the simulator alone: ``BatchWorld.rollout`` of random A0 actions (the ceiling);
2. the A0 agent written plainly over ``SarsaLambda`` (``a0_episode_reference``: one
   ``world.step``, one winner search, one ``select`` and one ``update`` per step) -- "before";
3. the A0 agent's compiled episode kernel (``_a0_episode``) -- "after", the same numbers
   bit for bit (``tests/test_navigation.py``);
4. the A1 (TF + HC) and TF-only agents: the options' Python loops (``TFOptions``,
   ``HCOptions``) with the goal test after every step.

Every agent learns from scratch (options untrained), episodes from the map's first task.
``--profile`` prints cProfile's top entries for the Python A0 loop and the A1 agent.
``--runner`` times the runner on 4 A0 agents (``--runner-agents``): the local pool with 1 and
2 workers and, where Ray is installed, a local 2-CPU Ray instance (wall clock, spawn, Ray
start-up and numba start-up included), and checks that all give the same episodes.
Prints Markdown tables for ``docs/benchmarks.md`` ("The navigation agent").
"""

from __future__ import annotations

import argparse
import cProfile
import io
import platform
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np

from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map
from soda.sim.motor import A0


def run_agent(
    agent: NavigationAgent, steps: int, reference: bool = False
) -> tuple[int, float, float]:
    """Episodes until ``steps`` primitive steps: (steps, CPU s, wall s)."""
    c0, w0, s0 = time.process_time(), time.perf_counter(), agent.clock
    while agent.clock - s0 < steps:
        agent.run_episode(reference=reference)
    return agent.clock - s0, time.process_time() - c0, time.perf_counter() - w0


def sim_alone(agent: NavigationAgent, steps: int) -> float:
    world = agent.world
    world.reset(np.array([agent.task.start]))
    rng = np.random.default_rng(0)
    vel = world.motor.velocities(A0)[rng.integers(0, 4, size=(steps,))][:, None, :]
    world.rollout(vel[:100])
    c0 = time.process_time()
    world.rollout(vel)
    return steps / (time.process_time() - c0)


def bench_map(map_name: str, steps: int, profile: bool) -> list[dict]:
    grid = load_map(map_name)
    gng = explore(grid, ExploreConfig(steps=500_000)).gng
    percept = Percept(gng)
    task = resolve_task(grid)  # the map's own time-out (ACES: 30,000, Sec. 6.3)
    rows = []
    warm = NavigationAgent(grid, task, percept, "A0", 0)
    warm.run_episode()  # compile (cached on disk)
    sim = sim_alone(warm, 50_000)
    for label, kind, ref, n in (
        ("A0, Python loop over SarsaLambda (before)", "A0", True, max(steps // 5, 10_000)),
        ("A0, compiled episode kernel (after)", "A0", False, steps),
        ("A1 (TF + HC), Python option loops", "A1", False, steps),
        ("TF only, Python option loops", "TF", False, steps),
    ):
        agent = NavigationAgent(grid, task, percept, kind, 1)
        done, cpu, wall = run_agent(agent, n, ref)
        rows.append(
            {
                "map": map_name,
                "units": gng.n_units,
                "agent": label,
                "steps": done,
                "steps_per_s": done / cpu,
                "wall_steps_per_s": done / wall,
                "us_per_step": 1e6 * cpu / done,
                "sim_steps_per_s": sim,
                "ratio": (done / cpu) / sim,
            }
        )
    if profile:
        for kind, ref in (("A0", True), ("A1", False)):
            agent = NavigationAgent(grid, task, percept, kind, 2)
            pr = cProfile.Profile()
            pr.enable()
            run_agent(agent, 20_000, ref)
            pr.disable()
            s = io.StringIO()
            pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(10)
            print(f"\n### cProfile, {kind} {'Python loop' if ref else ''} on {map_name}\n")
            print("```\n" + "\n".join(s.getvalue().splitlines()[:30]) + "\n```")
    return rows


def bench_runner(
    episodes: int = 30, agents: int = 4, ray_address: str | None = None
) -> list[tuple[str, int, float, bool]]:
    """Wall seconds of ``agents`` A0 agents x ``episodes`` through ``run_agents``: the local
    pool with 1 and 2 workers and, when Ray is importable, a local 2-CPU Ray instance
    (started and stopped inside the timing, as ``--backend ray`` does) and, with
    ``ray_address``, the Ray cluster already running there (``ray start --head``: its start
    is outside the timing, as on a real cluster). Returns (backend, workers, seconds, same
    results as the 1-worker run) rows."""
    from soda.experiments.e6_common import run_agent_task
    from soda.experiments.runner import agent_seed, run_agents

    try:
        import ray  # noqa: F401

        backends = [("local", 1, None), ("local", 2, None), ("ray", 2, None)]
        if ray_address:
            backends.append(("ray", 2, ray_address))
    except ImportError:
        backends = [("local", 1, None), ("local", 2, None)]
    grid = load_map("tmaze")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "gng"
        explore(grid, ExploreConfig(steps=100_000)).gng.save(base)
        out = []
        reference = None
        for backend, workers, address in backends:
            tasks = [
                {
                    "key": f"a{k}",
                    "dir": f"{tmp}/{backend}{workers}{'c' if address else ''}/a{k}",
                    "route": "r",
                    "route_index": 0,
                    "map": "tmaze",
                    "start": "top_left",
                    "goal": "bottom",
                    "max_steps": 10_000,
                    "condition": "A0",
                    "gng_index": 0,
                    "agent_index": k,
                    "seed": agent_seed(0, 0, "A0", 0, k),
                    "gng": str(base) + ".npz",
                    "gng_sha1": "",
                    "episodes": episodes,
                    "record_last": 0,
                    "checkpoint_every": 1000,
                    "nav": {},
                    "tf": {},
                    "hc": {},
                }
                for k in range(agents)
            ]
            t0 = time.perf_counter()
            results = run_agents(
                run_agent_task, tasks, workers=workers, backend=backend, address=address
            )
            wall = time.perf_counter() - t0
            logs = [r["log"] for r in results]
            reference = logs if reference is None else reference
            name = f"{backend} (cluster at {address}, started before)" if address else backend
            out.append((name, workers, wall, logs == reference))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--maps", default="tmaze,aces4")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--runner", action="store_true")
    ap.add_argument("--runner-episodes", type=int, default=30)
    ap.add_argument("--runner-agents", type=int, default=4)
    ap.add_argument(
        "--ray-address",
        default=None,
        help="with --runner: also time a running Ray cluster (e.g. auto after `ray start --head`)",
    )
    args = ap.parse_args()
    print(f"python {platform.python_version()}, {platform.machine()}, {time.strftime('%Y-%m-%d')}")
    rows = []
    for m in args.maps.split(","):
        rows += bench_map(m, args.steps, args.profile)
    print(
        "\n| map | GNG units | agent | steps | steps/s (CPU) | us/step | wall steps/s | "
        "simulator alone steps/s | ratio to simulator |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['map']} | {r['units']} | {r['agent']} | {r['steps']:,} | "
            f"{r['steps_per_s']:,.0f} | {r['us_per_step']:.1f} | {r['wall_steps_per_s']:,.0f} | "
            f"{r['sim_steps_per_s']:,.0f} | {r['ratio']:.2f} |"
        )
    if args.runner:
        res = bench_runner(args.runner_episodes, args.runner_agents, args.ray_address)
        t1 = res[0][2]
        print(
            f"\n| backend | workers | wall s ({args.runner_agents} A0 agents x "
            f"{args.runner_episodes} episodes, time-out 10,000) | speed-up | same results |"
        )
        print("|---|---|---|---|---|")
        for backend, w, t, same in res:
            print(f"| {backend} | {w} | {t:.1f} | {t1 / t:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
