"""Modern agents on the primitive and SODA environments: does the abstraction help them too?

    pip install -e '.[baselines]'      # stable-baselines3 (torch: pip install torch==2.13.0)
    .venv/bin/python benchmarks/baselines.py --budget 100000 --seeds 3 --out runs/baselines

For each algorithm (PPO, DQN; ``sarsa``: the thesis's Sarsa(lambda) navigation agent,
``NavigationAgent``, over A0 or A1; ``random``: a uniform-random policy; the last two need
no SB3) and each env (``soda/TMaze-Short-v0``: primitive A0 steps; ``soda/TMaze-Short-A1-v0``:
SODA's A1 options, one per step), train for ``--budget`` *primitive* steps (the A1 env's
budget counts the primitive steps its options took, so both get the same robot time) over
``--seeds`` seeds (SB3's own step count, which its schedules use, is set to the budget
divided by the env's mean primitive steps per ``step`` under random actions: 1 for A0),
then run ``--eval`` greedy episodes (the A1 env's options keep learning meanwhile). Reported per (algo, env): success
rate and mean episode length in primitive steps (a failure counts its time-out). Writes
``results.json`` and ``baselines.png`` to ``--out``; the table goes in ``docs/gymnasium.md``.
Observations are flattened (``FlattenObservation``) for the MLP policies.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FlattenObservation

import soda  # noqa: F401  (registers the ids)

ENVS = ("soda/TMaze-Short-v0", "soda/TMaze-Short-A1-v0")


class PrimitiveBudget(gym.Wrapper):
    """Counts primitive steps (``info["tau"]`` for SMDP envs, else 1 per step)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.primitive_steps = 0

    def step(self, action: Any) -> Any:
        out = super().step(action)
        self.primitive_steps += int(out[4].get("tau", 1))
        return out


def evaluate(env: gym.Env, act: Any, episodes: int, seed: int) -> dict[str, float]:
    lengths, wins = [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + e)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(act(obs))
            done = term or trunc
        wins.append(bool(term))
        lengths.append(int(info.get("primitive_steps", info.get("steps", 0))))
    return {"success_rate": float(np.mean(wins)), "mean_length": float(np.mean(lengths))}


def sarsa(env_id: str, budget: int, seed: int, episodes: int) -> dict[str, Any]:
    """The thesis's agent (``NavigationAgent``: Sarsa(lambda), Sec. 6.1) over A0 or A1 on
    the same task: learning episodes until ``budget`` primitive steps, then greedy ones
    (``NavigationAgent.greedy_episode``: nothing learned, the options frozen)."""
    from soda.learn.gng import HomeostaticGNG
    from soda.learn.navigation import NavigationAgent
    from soda.learn.smdp_env import default_gng

    inner = gym.make(env_id).unwrapped
    condition = getattr(inner, "condition", "A0")
    gng = HomeostaticGNG.load(default_gng("tmaze"))
    agent = NavigationAgent(inner.grid, inner.task, gng, condition, seed)
    t0 = time.perf_counter()
    while agent.clock < budget:
        agent.run_episode()
    trained = {
        "train_primitive_steps": agent.clock,
        "train_wall_s": round(time.perf_counter() - t0, 1),
    }
    greedy = [agent.greedy_episode(record=False) for _ in range(episodes)]
    wins = [ep.success for ep in greedy]
    lengths = [ep.steps for ep in greedy]
    return {"success_rate": float(np.mean(wins)), "mean_length": float(np.mean(lengths)), **trained}


def train(algo: str, env_id: str, budget: int, seed: int) -> tuple[gym.Env, Any]:
    env = PrimitiveBudget(FlattenObservation(gym.make(env_id)))
    if algo == "random":
        return env, lambda obs: env.action_space.sample()
    try:
        import stable_baselines3 as sb3
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        raise SystemExit("install the baselines extra: pip install -e '.[baselines]'") from None

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return env.primitive_steps < budget

    import torch

    torch.set_num_threads(1)  # one core per run (small MLPs: threads only add overhead)
    model = getattr(sb3, algo.upper())("MlpPolicy", env, seed=seed, verbose=0)
    # SB3's schedules (DQN's epsilon decays over 10% of total_timesteps) run in its own
    # steps: for an SMDP env, budget / (mean tau of random options) decisions.
    model.learn(total_timesteps=max(1, round(budget / mean_tau(env_id, seed))), callback=Stop())
    return env, lambda obs: int(model.predict(obs, deterministic=True)[0])


def mean_tau(env_id: str, seed: int, n: int = 20) -> float:
    """Mean primitive steps per ``step`` of ``env_id`` under random actions (1 for A0)."""
    env = gym.make(env_id)
    env.reset(seed=10_000 + seed)
    taus = []
    for _ in range(n):
        _, _, term, trunc, info = env.step(env.action_space.sample())
        taus.append(int(info.get("tau", 1)))
        if term or trunc:
            env.reset()
    return float(np.mean(taus))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", default="ppo,dqn")
    parser.add_argument("--budget", type=int, default=100_000, help="primitive steps")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--eval", type=int, default=10, help="greedy episodes per seed")
    parser.add_argument("--out", type=Path, default=Path("runs/baselines"))
    parser.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="RESULTS_JSON",
        help="only redraw the figure of a finished run, into --out",
    )
    args = parser.parse_args()
    if args.plot is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        plot(json.loads(args.plot.read_text()), args.out / "baselines.png")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {"budget": args.budget, "seeds": args.seeds, "rows": []}
    for algo in args.algos.split(","):
        for env_id in ENVS:
            per_seed = []
            for seed in range(args.seeds):
                if algo == "sarsa":
                    per_seed.append(sarsa(env_id, args.budget, seed, args.eval))
                    continue
                t0 = time.perf_counter()
                env, act = train(algo, env_id, args.budget, seed)
                trained = {
                    "train_primitive_steps": env.primitive_steps,
                    "train_wall_s": round(time.perf_counter() - t0, 1),
                }
                per_seed.append({**evaluate(env, act, args.eval, seed), **trained})
            row = {
                "algo": algo,
                "env": env_id,
                "success_rate": float(np.mean([r["success_rate"] for r in per_seed])),
                "mean_length": float(np.mean([r["mean_length"] for r in per_seed])),
                "per_seed": per_seed,
            }
            results["rows"].append(row)
            print(f"| {algo} | {env_id} | {row['success_rate']:.2f} | {row['mean_length']:.0f} |")
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(results, args.out / "baselines.png")


def plot(results: dict[str, Any], path: Path) -> None:
    """Success rate and greedy episode length per (algorithm, env), one dot per seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = results["rows"]
    labels = [f"{r['algo']}\n{'A1' if 'A1' in r['env'] else 'A0'}" for r in rows]
    x = np.arange(len(rows))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for ax, key, name in (
        (axes[0], "success_rate", "greedy success rate"),
        (axes[1], "mean_length", "greedy episode length (primitive steps)"),
    ):
        colours = ["tab:orange" if "A1" in r["env"] else "tab:blue" for r in rows]
        ax.bar(x, [r[key] for r in rows], color=colours, alpha=0.6)
        for k, r in enumerate(rows):
            ax.plot([k] * len(r["per_seed"]), [p[key] for p in r["per_seed"]], "k.", ms=4)
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_ylabel(name)
    fig.suptitle(
        f"T-Maze short task, {results['budget']:,} primitive training steps, "
        f"{results['seeds']} seeds (blue: A0 primitive, orange: SODA's A1)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
