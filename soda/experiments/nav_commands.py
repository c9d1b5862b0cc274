"""``soda experiment tmaze|ablation|aces``: the Chapter-6 navigation experiments, and
``soda bench agent``: the learning agent's speed.

    soda experiment tmaze    --scale quick|full --seed S --out DIR [--workers N]
                             [--backend local|ray] [--address ADDR] [--routes A-B,...]
                             [--conditions A0,A1[,TF]] [--hc-stop signed|abs]
                             [--gngs N] [--agents N] [--episodes N]
    soda experiment ablation --scale quick|full ...   (E6.2, A1 vs TF-only vs A0)
    soda experiment aces     --scale quick|full ...   (E6.3, aces4, A0 vs A1)
    soda experiment a2 --map tmaze|aces4 --scale quick|full ...   (A2 over A1, Sec. 7.2.2)
    soda bench agent --kind A0|A1|TF [--map tmaze] [--steps N] [--json]

``tmaze`` is E6.1 (``e6_1_tmaze``), ``ablation`` E6.2 (``e6_2_ablation``), ``aces`` E6.3
(``e6_3_aces``), ``a2`` the A2 layer of places, paths and gateways (``a2_places``; there
``--gngs/--agents`` set phase 1's A1 agents, ``--episodes`` phase 2's, ``--conditions``
with A0 adds A0 agents, and with A1-oracle builds A2 on the oracle A1 instead of A1).
``--scale full`` is the thesis's size, ``quick`` a few minutes on two cores (what CI runs). The GNGs are trained from the seed and cached in ``DIR/gngs``; every agent
checkpoints in ``DIR/agents``, so the same command run again resumes an interrupted run
(finished agents are read back, unfinished ones continue from their last checkpoint).
``--gngs/--agents/--episodes`` run a stated reduced scale; the same command with larger
numbers (or ``--scale full`` alone) later reuses every GNG and agent and extends them.
``--workers N`` runs N agents at a time; the results depend on neither it nor the backend.
Writes ``DIR/results.json``, ``DIR/episodes.csv`` and the figures; prints the summary.

Plumbing: ``add_navigation_parser(subparsers)`` adds the three experiments to ``soda``'s
``experiment`` command: if another module (``commands.add_experiment_parser``, E5's tf|hc)
already registered ``experiment``, they are added to its choices and its function
dispatches to ours for them; otherwise ``experiment`` is created here.
``add_bench_agent_parser(bench_subparsers)`` adds ``agent`` under ``soda bench``.
``main(argv)`` runs the experiments alone (``python -m soda.experiments.nav_commands tmaze
--scale quick --out DIR``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from soda.argtypes import add_hc_stop, non_negative_int, positive_int

NAV_EXPERIMENTS = ("tmaze", "ablation", "aces", "a2")
A2_MAPS = ("tmaze", "aces4")
SCALE_CHOICES = ("quick", "full", "tiny")
"""``tiny`` (hidden from --help) is the smoke tests' size."""


def _routes(text: str) -> list[tuple[str, str]]:
    out = []
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        if not sep or not a or not b:
            raise argparse.ArgumentTypeError(f"routes are START-GOAL[,START-GOAL...], got '{text}'")
        out.append((a, b))
    return out


def _conditions(text: str) -> tuple[str, ...]:
    from soda.learn.navigation import CONDITIONS  # lazily: `soda --help` stays fast

    conds = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in conds if c not in (*CONDITIONS, "A2")]
    if bad or not conds:
        raise argparse.ArgumentTypeError(
            f"conditions are a comma list of {', '.join(CONDITIONS)} (a2: A2); got '{text}'"
        )
    return conds


def _add_options(p: argparse.ArgumentParser) -> None:
    """Our options, skipping those ``p`` already has (when extending E5's parser)."""
    have = set(p._option_string_actions)

    def add(flag: str, **kw: Any) -> None:
        if flag not in have:
            p.add_argument(flag, **kw)

    add(
        "--scale",
        choices=SCALE_CHOICES,
        default="quick",
        metavar="{quick,full}",
        help="full: the thesis's size; quick: a few minutes on two cores (default)",
    )
    add("--seed", type=non_negative_int, default=0, help="experiment seed")
    add("--out", required=True, type=Path, help="output folder (also the resume point)")
    add(
        "--workers",
        type=positive_int,
        default=1,
        help="agents run at a time (results do not depend on it)",
    )
    add(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool (default); ray: Ray tasks (pip install '.[ray]')",
    )
    add(
        "--address",
        default=None,
        metavar="ADDR",
        help="with --backend ray: join the Ray cluster at ADDR (default: start one locally)",
    )
    add(
        "--routes",
        type=_routes,
        default=None,
        metavar="A-B,...",
        help="navigation experiments: only these start-goal routes, e.g. top_left-bottom",
    )
    add(
        "--conditions",
        type=_conditions,
        default=None,
        metavar="A0,A1,TF",
        help="navigation experiments: run these conditions instead of the experiment's "
        "(A1-oracle: A1 with the sampling climber as its HC step; a2: A1-oracle is the A1 "
        "layer under A2, A0 adds A0 agents)",
    )
    for flag, what in (
        ("--gngs", "GNGs (feature sets)"),
        ("--agents", "agents per GNG and condition"),
        ("--episodes", "episodes per agent"),
    ):
        add(
            flag,
            type=positive_int,
            default=None,
            metavar="N",
            help=f"navigation experiments: {what} instead of the scale's (a reduced run "
            "re-run with the full scale's numbers continues where it stopped)",
        )
    add(
        "--map",
        choices=A2_MAPS,
        default="tmaze",
        help="a2: the map (tmaze: top-left -> bottom; aces4: its task)",
    )
    add(
        "--log-lengths",
        action="store_true",
        help="a2: split A1 actions into long and short by k-means on log length",
    )
    add(
        "--moving-lengths",
        action="store_true",
        help="a2: an A1 action's length is the steps in which the robot moved (its stall bit "
        "off), not all its primitive steps",
    )
    add(
        "--path-options",
        choices=("segment", "direction"),
        default=None,
        help="a2: one option per path segment (default), or one per start gateway and "
        "progress vector, reaching any of its segments' end gateways",
    )
    add(
        "--bootstrap",
        action="store_true",
        help="a2: seed the A2 options and the A2 learner from the recorded A1 episodes the "
        "abstraction was built from (certainty-equivalent values), instead of learning from "
        "nothing",
    )
    add(
        "--a1-actions",
        action="store_true",
        help="a2: the four A1 actions are A2 actions in every state, beside the gateway and "
        "path options (default: only where no option can start)",
    )
    add(
        "--a0-options",
        action="store_true",
        help="a2: after phase 2, a phase 3 of --episodes more episodes of each A2 agent over "
        "A1 and of a copy whose options are re-learned over A0, bootstrapped from the "
        "primitive steps of its last phase-2 episodes (Sec. 7.2.2's last paragraph); "
        "results.json's phase3_summary",
    )
    add(
        "--nodes",
        choices=("winner", "state"),
        default=None,
        help="a2: name a distinctive state by its winner (default, as the thesis) or by the "
        "navigation state without its stall bit (compass[, position bins], winner)",
    )
    add(
        "--abstraction-from",
        choices=("gng", "agent"),
        default=None,
        help="a2: build each A2 agent's places from the recorded episodes of all its GNG's "
        "A1 agents (default) or of its own A1 agent only",
    )
    add(
        "--record-successes",
        action="store_true",
        help="a2: phase 1 also records every successful A1 episode, and the abstraction is "
        "built from all of them (not only from those among the last recorded ones)",
    )
    add(
        "--phase1-episodes",
        type=positive_int,
        default=None,
        metavar="N",
        help="a2: A1 episodes before the abstraction is built instead of the scale's "
        "(--episodes is then phase 2's)",
    )
    add(
        "--gng-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="navigation experiments: exploration steps per GNG instead of the scale's",
    )
    add_hc_stop(add)


def configure(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The navigation experiments' arguments on a fresh parser ``p``."""
    p.add_argument(
        "which",
        choices=NAV_EXPERIMENTS,
        help="tmaze: E6.1 (Sec. 6.1); ablation: E6.2 (Sec. 6.2); aces: E6.3 (Sec. 6.3); "
        "a2: places, paths and gateways over A1 (Sec. 7.2.2)",
    )
    _add_options(p)
    p.set_defaults(func=cmd_navigation)
    return p


def add_navigation_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register tmaze|ablation|aces under ``soda experiment`` (see the module docstring)."""
    existing = subparsers.choices.get("experiment") if hasattr(subparsers, "choices") else None
    if existing is None:
        p = subparsers.add_parser(
            "experiment",
            help="thesis Ch. 6 experiments: tmaze (E6.1), ablation (E6.2), aces (E6.3)",
            description=__doc__.split("\n\n")[0] if __doc__ else None,
        )
        return configure(p)
    which = next(a for a in existing._actions if a.dest == "which")
    which.choices = tuple(which.choices or ()) + tuple(
        e for e in NAV_EXPERIMENTS if e not in (which.choices or ())
    )
    which.help = (
        (which.help or "")
        + "; tmaze: E6.1, ablation: E6.2, aces: E6.3 (Ch. 6); a2: A2 places, paths and gateways (Sec. 7.2.2)"
    )
    # The line `soda --help` shows for the command lists every experiment.
    for listed in getattr(subparsers, "_choices_actions", ()):
        if listed.dest == "experiment":
            listed.help = (
                "thesis experiments: tf (E5.1), hc (E5.2) of Ch. 5; tmaze (E6.1), "
                "ablation (E6.2), aces (E6.3) of Ch. 6; a2 (A2 places, Sec. 7.2.2)"
            )
    _add_options(existing)
    other = existing.get_default("func")

    def dispatch(args: argparse.Namespace) -> int:
        if args.which in NAV_EXPERIMENTS:
            return cmd_navigation(args)
        return other(args)

    existing.set_defaults(func=dispatch)
    return existing


# -- the command ---------------------------------------------------------------------------------


def run_experiment(args: argparse.Namespace, progress: Any = None) -> dict[str, Any]:
    """Run the experiment ``args`` names (no printing); returns its results."""
    from dataclasses import replace

    from soda.experiments import a2_places, e6_1_tmaze, e6_2_ablation, e6_3_aces

    if args.which == "a2":
        runner, cfg = a2_places.run_a2_experiment, a2_config(args)
    else:
        mod = {"tmaze": e6_1_tmaze, "ablation": e6_2_ablation, "aces": e6_3_aces}[args.which]
        cfg = mod.SCALES[args.scale]
        if getattr(args, "routes", None):
            cfg = replace(cfg, routes=tuple(args.routes))
        if getattr(args, "conditions", None):
            cfg = replace(cfg, conditions=tuple(args.conditions))
        for field in ("gngs", "agents", "episodes", "gng_steps"):
            if getattr(args, field, None):
                cfg = replace(cfg, **{field: getattr(args, field)})
        if getattr(args, "hc_stop", None):
            cfg = replace(cfg, hc=replace(cfg.hc, stop=args.hc_stop))
        if getattr(args, "gng", None):
            raise ValueError("--gng is for the Ch. 5 experiments; navigation trains its own GNGs")
        runner = {
            "tmaze": e6_1_tmaze.run_tmaze_experiment,
            "ablation": e6_2_ablation.run_ablation_experiment,
            "aces": e6_3_aces.run_aces_experiment,
        }[args.which]
    return runner(
        cfg,
        args.out,
        seed=args.seed,
        workers=args.workers,
        backend=args.backend,
        address=args.address,
        scale=args.scale,
        progress=progress,
    )


def a2_config(args: argparse.Namespace) -> Any:
    """The ``A2ExperimentConfig`` of ``soda experiment a2``'s arguments: the map's scale,
    then each flag given over it."""
    from dataclasses import replace

    from soda.experiments import a2_places

    cfg = a2_places.SCALES[args.map][args.scale]
    p1 = cfg.phase1
    for field in ("gngs", "agents", "gng_steps"):
        if getattr(args, field, None):
            p1 = replace(p1, **{field: getattr(args, field)})
    if getattr(args, "hc_stop", None):
        p1 = replace(p1, hc=replace(p1.hc, stop=args.hc_stop))
    if getattr(args, "routes", None):
        p1 = replace(p1, routes=tuple(args.routes[:1]))
    if getattr(args, "phase1_episodes", None):
        p1 = replace(p1, episodes=args.phase1_episodes)
    if getattr(args, "record_successes", False):
        p1 = replace(p1, record_successes=True)
    cfg = replace(cfg, phase1=p1)
    if getattr(args, "episodes", None):
        cfg = replace(cfg, episodes=args.episodes)
    conds = getattr(args, "conditions", None) or ()
    if conds and not set(conds) <= {"A0", "A1", "A1-oracle", "A2"}:
        raise ValueError(
            f"a2 runs A2 and A1 or A1-oracle (and A0 if asked), not {', '.join(conds)}"
        )
    if {"A1", "A1-oracle"} <= set(conds):
        raise ValueError("a2 builds on one A1 layer: give A1 or A1-oracle, not both")
    if "A1-oracle" in conds:  # phase 1, the A1 row and the A2 agents' A1 layer
        cfg = replace(cfg, phase1=replace(cfg.phase1, conditions=("A1-oracle",)))
    if getattr(args, "path_options", None):
        cfg = replace(cfg, a2=replace(cfg.a2, path_options=args.path_options))
    if getattr(args, "bootstrap", False):
        cfg = replace(cfg, a2=replace(cfg.a2, bootstrap=True))
    if getattr(args, "a1_actions", False):
        cfg = replace(cfg, a2=replace(cfg.a2, a1_actions=True))
    return replace(
        cfg,
        a0="A0" in conds,
        log_lengths=bool(getattr(args, "log_lengths", False)),
        moving_lengths=bool(getattr(args, "moving_lengths", False)),
        nodes=getattr(args, "nodes", None) or "winner",
        abstraction_from=getattr(args, "abstraction_from", None) or "gng",
        a0_options=bool(getattr(args, "a0_options", False)),
    )


def cmd_navigation(args: argparse.Namespace) -> int:
    """Run E6.1, E6.2 or E6.3; print the summary table."""
    from rich.console import Console

    from soda.progress import ExperimentBar, progress_bar

    label = {
        "tmaze": "E6.1 T-Maze",
        "ablation": "E6.2 ablation",
        "aces": "E6.3 ACES",
        "a2": "A2 over A1",
    }[args.which]
    with progress_bar() as bar:
        res = run_experiment(args, ExperimentBar(bar, label))
    out = Console(width=max(Console().width, 160))
    c = res["config"].get("phase1", res["config"])
    title = (
        f"{res['experiment']}, scale {args.scale} ({c['gngs']} GNGs x {c['agents']} agents x "
        f"{c['episodes']} episodes), seed {args.seed}"
    )
    cols = [
        "route",
        "condition",
        "agents",
        "episodes",
        "final_mean_steps",
        "final_sem_steps",
        "success_rate_last_100",
        "abstract_actions_per_success",
        "transition_entropy_bits",
        "visited_states",
    ]
    cols += [k for k in ("a1_actions_per_success", "episodes_to_90") if k in res["summary"][0]]
    out.print(_table(title, cols, res["summary"]))
    if res.get("phase3_summary"):
        out.print(_table("phase 3: A2 over A1 and over A0", cols, res["phase3_summary"]))
    out.print(f"must-show: {json.dumps(res['must_show'])}")
    out.print(
        f"{res['wall_s']:.0f} s; wrote {args.out}/results.json, episodes.csv and "
        f"{', '.join(res['figures'])}"
    )
    return 0


def _table(title: str, cols: list[str], rows: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    table = Table(title=title)
    for c in cols:
        table.add_column(c, justify="left" if c in ("route", "condition") else "right")
    for row in rows:
        table.add_row(*(_fmt(row.get(c)) for c in cols))
    return table


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 100 else f"{v:.0f}"
    return str(v)


# -- soda bench agent ------------------------------------------------------------------------------

SIM_CHUNK = 2_000
"""Steps of one simulator run between the agents' episodes in ``bench_agent``: 6-9 ms, so
both halves see the vCPU's speed of the same moment; a call from Python costs about 5 us
(0.1 % of a run)."""


def bench_agent(
    kind: str = "A0",
    map_name: str = "tmaze",
    steps: int = 100_000,
    seed: int = 0,
    gng_steps: int = 100_000,
    reference: bool = False,
    units: int | None = None,
    agents: int = 1,
    gng: str | None = None,
) -> dict[str, Any]:
    """Primitive steps per second of learning navigation agents (episodes from the map's
    first task, learning on, options untrained at the start) and, in the same process, of
    the simulator alone (``BatchWorld.rollout`` of random A0 actions, a quarter as many
    steps, in runs of ``SIM_CHUNK`` steps after every agent's episode, or every lockstep
    round of A0 agents).

    The two are interleaved that finely because this VM's vCPU changes speed within a
    second or two (a pinned simulator loop: 2.4 to 4.7 us a step over 15 s): timed in
    blocks of a whole round of agents and then 20,000 simulator steps, the same command
    twice gave ``ratio_to_sim`` 0.84 and 0.52 (docs/benchmarks.md, "The bench agent's
    two halves, interleaved").

    ``units=None`` grows the GNG on the map (``explore``, ``gng_steps`` steps); ``units=N``
    builds an N-unit feature map for the benchmark instead: N distinct scans of a random
    A0 walk as prototypes (a homeostatic GNG on a small map stops growing far below the
    thesis's 66-91 units). ``gng=PATH`` loads a saved GNG instead (``soda explore``'s
    ``gng.npz``; e.g. ``--error-threshold 0.00125`` grows 91 units on the T-Maze, spread
    over the whole map where the built prototypes all lie within the first few metres of
    one corridor). ``agents=K`` runs K agents (seeds ``seed .. seed + K - 1``) on
    that GNG: A0 agents in lockstep (``batch.run_a0_lockstep``, one compiled call per
    episode round), A1 and TF agents one after the other (one compiled call per episode,
    ``nav_kernels._options_episode``). ``steps`` counts all agents' primitive steps
    together. ``reference=True`` runs the agents' readable Python steppers instead.
    Times are CPU seconds of this process (``time.process_time``), so other processes on
    the machine matter less; ``wall_steps_per_s`` is also given.
    """
    import numpy as np

    from soda.learn.batch import run_a0_lockstep
    from soda.learn.explore import ExploreConfig, explore
    from soda.learn.navigation import COMPILED_CONDITIONS, NavigationAgent
    from soda.learn.options import Percept
    from soda.sim.env import resolve_task
    from soda.sim.mapio import load_map
    from soda.sim.motor import A0
    from soda.sim.world import BatchWorld

    if agents < 1:
        raise ValueError(f"agents must be at least 1, got {agents}")
    if gng is not None and units is not None:
        raise ValueError("give either units (a feature map built for the benchmark) or gng")
    grid = load_map(map_name)
    if gng is not None:
        from soda.learn.gng import HomeostaticGNG

        percept = Percept(HomeostaticGNG.load(gng))
        gng_source = f"loaded: {gng}"
    elif units is None:
        percept = Percept(explore(grid, ExploreConfig(steps=gng_steps, seed=seed)).gng)
        gng_source = f"grown: Homeostatic-GNG after {gng_steps} exploration steps"
    else:
        percept = Percept(_benchmark_features(grid, units, seed))
        gng_source = f"built: {units} distinct scans of a random A0 walk as prototypes"
    task = resolve_task(grid)  # the map's own time-out (ACES: 30,000, Sec. 6.3)
    team = [NavigationAgent(grid, task, percept, kind, seed + i) for i in range(agents)]
    lockstep = kind == "A0" and not reference

    if lockstep:
        blocks = [lambda: run_a0_lockstep(team)]
    else:
        blocks = [lambda a=agent: a.run_episode(reference=reference) for agent in team]

    def clock() -> int:
        return sum(agent.clock for agent in team)

    world = BatchWorld(grid, 1, seed)  # the simulator alone, same map, same process
    world.reset(np.array([task.start]))
    rng = np.random.default_rng(seed)
    vel = world.motor.velocities(A0)[rng.integers(0, 4, size=(20_000,))][:, None, :]
    chunks = [np.ascontiguousarray(vel[i : i + SIM_CHUNK]) for i in range(0, len(vel), SIM_CHUNK)]
    world.rollout(vel[:100])
    for block in blocks:  # compiles the kernels (cached on disk)
        block()
    # Agent episodes and simulator runs alternate, so the vCPU's changing speed and
    # drifting load hit both rates alike.
    cpu = wall = sim_cpu = 0.0
    s0 = clock()
    rounds = sim_steps = 0
    while clock() - s0 < steps:
        for block in blocks:
            c0, w0 = time.process_time(), time.perf_counter()
            block()
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
            while sim_steps < (clock() - s0) // 4:  # a quarter of the agents' steps
                chunk = chunks[(sim_steps // SIM_CHUNK) % len(chunks)]
                c1 = time.process_time()
                world.rollout(chunk)
                sim_cpu += time.process_time() - c1
                sim_steps += len(chunk)
        rounds += 1
    done = clock() - s0
    if reference:
        path = "python reference" if kind == "A0" else "python options"
    elif kind == "A0":
        path = "compiled, lockstep" if agents > 1 else "compiled"
    else:
        path = "compiled" if kind in COMPILED_CONDITIONS else "python options"
    return {
        "kind": kind,
        "map": map_name,
        "path": path,
        "units": percept.features.n_units,
        "gng": gng_source,
        "agents": agents,
        "steps": int(done),
        "episodes": rounds * agents,
        "steps_per_s": done / cpu,
        "wall_steps_per_s": done / wall,
        "us_per_step": 1e6 * cpu / done,
        "sim_steps_per_s": sim_steps / sim_cpu,
        "sim_us_per_step": 1e6 * sim_cpu / sim_steps,
        "ratio_to_sim": (done / cpu) / (sim_steps / sim_cpu),
    }


def _benchmark_features(grid: Any, units: int, seed: int) -> Any:
    """A ``units``-unit feature map for speed measurements: distinct scans of a random A0
    walk as prototypes, sigma their mean nearest-neighbour distance (eq. 3.1 needs one)."""
    import numpy as np

    from soda.learn.features import FeatureMap, _sqdists
    from soda.sim.motor import A0
    from soda.sim.poses import default_start
    from soda.sim.world import BatchWorld

    if units < 2:
        raise ValueError(f"units must be at least 2, got {units}")
    world = BatchWorld(grid, seed=seed)
    world.reset(np.array([default_start(grid)]))
    rng = np.random.default_rng(seed)
    walk = 200 * units
    scans = world.rollout(world.motor.velocities(A0)[rng.integers(0, 4, (walk, 1))], record=True)
    pool = np.unique(scans[:, 0].astype(np.float64), axis=0)
    if pool.shape[0] < units:
        raise ValueError(f"a {walk}-step walk gave only {pool.shape[0]} distinct scans")
    weights = pool[rng.choice(pool.shape[0], units, replace=False)]
    d2 = _sqdists(weights, weights)
    np.fill_diagonal(d2, np.inf)
    return FeatureMap(weights, np.arange(units), float(np.sqrt(d2.min(axis=1)).mean()))


def add_bench_agent_parser(bench_subparsers: Any) -> argparse.ArgumentParser:
    """``soda bench agent --kind A0|A1|TF [--map M] [--steps N] [--units N | --gng PATH]
    [--agents K] [--json]``."""
    p = bench_subparsers.add_parser(
        "agent", help="navigation agent speed (steps/s) vs the simulator"
    )
    p.add_argument("--kind", choices=("A0", "A1", "TF"), default="A0")
    p.add_argument("--map", default="tmaze")
    p.add_argument("--steps", type=positive_int, default=100_000)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument(
        "--units",
        type=positive_int,
        default=None,
        help="a feature map of N units built for the benchmark (default: grow a GNG)",
    )
    p.add_argument(
        "--gng",
        default=None,
        metavar="PATH",
        help="a saved GNG (soda explore's gng.npz) instead of growing or building one",
    )
    p.add_argument(
        "--agents",
        type=positive_int,
        default=1,
        help="K agents; A0 agents run in lockstep in one compiled call",
    )
    p.add_argument(
        "--reference",
        action="store_true",
        help="the readable Python steppers instead of the compiled episode kernels",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench_agent)
    return p


def cmd_bench_agent(args: argparse.Namespace) -> int:
    r = bench_agent(
        args.kind,
        args.map,
        args.steps,
        args.seed,
        reference=args.reference,
        units=args.units,
        agents=args.agents,
        gng=args.gng,
    )
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"{r['agents']} {r['kind']} agent(s) on {r['map']} ({r['path']}, {r['units']} units, "
            f"{r['gng']}): {r['steps_per_s']:,.0f} steps/s ({r['us_per_step']:.1f} us/step); "
            f"simulator alone {r['sim_steps_per_s']:,.0f} steps/s; ratio {r['ratio_to_sim']:.2f}"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the command alone: ``python -m soda.experiments.nav_commands tmaze --out DIR``."""
    parser = configure(
        argparse.ArgumentParser(prog="soda experiment", description=__doc__.split("\n\n")[0])
    )
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, ImportError, OSError) as exc:
        print(f"soda experiment: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
