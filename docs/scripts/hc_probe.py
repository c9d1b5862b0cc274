"""Instrumented A1 agent: what the HC steps of its actions do (docs/reproduction.md, issue 11).

    python docs/scripts/hc_probe.py GNG.npz EPISODES [stop=signed|abs] [stallstop=1] [seed=N]

Runs one learning agent (top-left -> bottom on the T-Maze) and prints, every 10 episodes,
over the last 3000 finished actions: HC length (median, mean, share stopping at exactly
c_w, share past 100 steps), f gain, share ending on another winner, causes, TF length and
causes, and the agent's funnelling statistics (``soda.learn.action_stats``).
"""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np

from soda.learn.gng import HomeostaticGNG
from soda.learn.hill_climbing import HCParams
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map


def main(argv: list[str]) -> None:
    gng_path, episodes = argv[0], int(argv[1])
    kw = dict(a.split("=") for a in argv[2:])
    grid = load_map("tmaze")
    percept = Percept(HomeostaticGNG.load(gng_path.removesuffix(".npz")))
    task = resolve_task(grid, start="top_left", goal="bottom")
    hp = HCParams(stop=kw.get("stop", "signed"), stop_when_stalled=kw.get("stallstop") == "1")
    agent = NavigationAgent(grid, task, percept, "A1", seed=int(kw.get("seed", 1)), hc_params=hp)
    outcomes = []
    act_steps = agent.act_steps

    def recorded(a, watch, learn=True):
        d = yield from act_steps(a, watch, learn=learn)
        if d.outcome is not None:
            outcomes.append(d.outcome)
        return d

    agent.act_steps = recorded
    for e in range(episodes):
        ep = agent.run_episode()
        if (e + 1) % 10 and e + 1 != episodes:
            continue
        last = outcomes[-3000:]
        hc = [o.hc for o in last if o.hc is not None]
        st = np.array([h.steps for h in hc])
        gain = np.array([h.trace[-1] - h.trace[0] for h in hc])
        print(
            f"episode {e + 1}: {ep.steps} steps, {ep.decisions} decisions | HC: median "
            f"{np.median(st):.0f}, mean {st.mean():.1f}, = c_w {np.mean(st == hp.c_w):.2f}, "
            f"> 100 {np.mean(st > 100):.2f}, f gain median {np.median(gain):.3f}, other winner "
            f"{np.mean([h.final_winner != h.feature for h in hc]):.2f}, "
            f"{dict(Counter(h.cause for h in hc))} | TF: mean "
            f"{np.mean([o.tf.steps for o in last]):.1f}, {dict(Counter(o.tf.cause for o in last))}"
            f" | {agent.stats.summary()}",
            flush=True,
        )


if __name__ == "__main__":
    main(sys.argv[1:])
