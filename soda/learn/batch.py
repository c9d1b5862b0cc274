"""Many A0 navigation agents stepped in lockstep in one compiled call (plumbing for speed).

``run_a0_lockstep(agents)`` runs one episode of every agent: each lockstep round advances
every agent whose episode is still running by ``ROUND_STEPS`` primitive steps
(``nav_kernels._a0_step``: simulator step, winner, Sarsa(lambda) backup and the next
decision), until all have reached their goal or time-out. The agents may differ in everything -- seeds, GNGs, maps,
tasks -- and each keeps its own world, table, traces and random draws, so an agent's
episode is bit-for-bit the one ``NavigationAgent.run_episode`` would have run alone
(``tests/test_batch.py`` pins it). Only Sarsa's state is per agent by nature; what a round
shares is the compiled call, so K agents cost one Python round trip per episode, not K.

Why no matrix product for the winners: the agents' GNGs differ, and a product
``||w||^2 - 2 w.y + ||y||^2`` would not round like ``gng.sqdist``, which would move ties.
Each agent's winner comes from ``features.winner_near``, which computes exact ``sqdist``
distances for only the units the triangle inequality and the segment bound cannot rule
out (measured faster than a SIMD kernel over all units: docs/benchmarks.md).

A1 and TF agents are not batched here: each of their episodes is one compiled call already
(``nav_kernels._options_episode``), and a batch would save only one Python round trip per
episode (docs/benchmarks.md, "The options episode in one compiled call").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit
from numba.typed import List

from soda.learn.nav_kernels import _a0_first, _a0_step
from soda.learn.navigation import CONDITION_A0, Episode, NavigationAgent
from soda.sim.borrowed import borrowed

ROUND_STEPS = 32
"""Primitive steps each agent takes per lockstep round: enough to keep one agent's table
and prototypes in cache for a while (agents never interact, so results do not depend on
it; measured in docs/benchmarks.md)."""


@njit(cache=True)
def _a0_lockstep(agents, results):
    """One episode of each agent in ``agents`` (a typed List of ``_a0_args`` tuples).

    ``results`` (K, 4) float64 receives (steps, reward, success, stalls) per agent.
    """
    k_agents = len(agents)
    code = np.empty(k_agents, np.int64)
    action = np.empty(k_agents, np.int64)
    t = np.zeros(k_agents, np.int64)
    active = np.ones(k_agents, np.bool_)
    for k in range(k_agents):
        code[k], action[k] = _a0_first(agents[k])
        results[k, :] = 0.0
    running = k_agents
    while running > 0:  # one lockstep round: every running agent takes ROUND_STEPS steps
        for k in range(k_agents):
            if not active[k]:
                continue
            ag = borrowed(agents[k])
            for _ in range(ROUND_STEPS):
                t[k] += 1
                code[k], action[k], r, stalled, done, success = _a0_step(
                    ag, t[k], code[k], action[k]
                )
                results[k, 1] += r
                results[k, 3] += stalled
                if done:
                    active[k] = False
                    running -= 1
                    results[k, 0] = t[k]
                    results[k, 2] = success
                    break


def run_a0_lockstep(agents: Sequence[NavigationAgent], record: bool = False) -> list[Episode]:
    """One learning episode of every A0 agent, all stepped in lockstep in one compiled call.

    Returns each agent's ``Episode``, identical to what ``agent.run_episode(record)`` would
    return for it; the agents end in the same state too (tables, traces, clocks, worlds).
    """
    if not agents:
        return []
    if len({id(a) for a in agents}) != len(agents):
        raise ValueError("each agent may appear only once in a lockstep batch")
    for i, a in enumerate(agents):
        if a.condition != CONDITION_A0:
            raise ValueError(
                f"agent {i} is a {a.condition} agent: only A0 agents run in lockstep "
                "(A1 and TF agents run one compiled call per episode, run_episode)"
            )
    args = List()
    for a in agents:
        a.start_episode()
        args.append(a._a0_args(record))
    results = np.zeros((len(agents), 4))
    _a0_lockstep(args, results)
    episodes = []
    for a, ag, (steps, total, success, stalls) in zip(agents, args, results, strict=True):
        episodes.append(a._a0_result(ag, int(steps), float(total), bool(success), int(stalls)))
        a.episodes += 1
    return episodes
