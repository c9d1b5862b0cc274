"""The Gymnasium ids of SODA Lab, registered by ``import soda`` (no simulator is imported).

Primitive environments (``soda.sim.env``, one primitive step per ``step``, actions A0):

    soda/TMaze-v0           T-Maze, top_left -> top_right, 10,000-step time-out   (Sec. 6.1)
    soda/TMaze-Short-v0     T-Maze, top_left -> junction, 1,000-step time-out     (ours)
    soda/ACES4-v0           ACES 4th-floor-like map, 10 m bins, 30,000 steps      (Sec. 6.3)

SMDP environments over SODA's own abstraction (``soda.learn.smdp_env``, one high-level
action per ``step``, state = the winner with stall and compass):

    soda/TMaze-A1-v0        A1 = TF then HC (Sec. 3.1 step 5) on soda/TMaze-v0's task
    soda/TMaze-TF-v0        TF alone (the ablation of Sec. 6.2)
    soda/TMaze-Short-A1-v0  A1 on soda/TMaze-Short-v0's task
    soda/ACES4-A1-v0        A1 on soda/ACES4-v0's task

The SMDP ids are registered ``nondeterministic``: their options learn as they run
(``learn=True``), so the same seed and actions replay the first observation but not the
later steps. Every id registers ``max_episode_steps`` (so tools read the time-out off ``spec``): the
primitive time-out. The environments truncate themselves at that many *primitive* steps
(the vector env too); the ``TimeLimit`` wrapper ``gymnasium.make`` adds for the spec counts
``step`` calls, which an SMDP env makes fewer of, so it never cuts an episode sooner.

``gymnasium.make("soda:soda/TMaze-v0")`` imports ``soda`` first, for a caller that has not.
"""

from __future__ import annotations

from typing import Any

SHORT_TASK = {"start": "top_left", "goal": "junction", "max_steps": 1_000}
"""The short T-Maze task: 4.1 m straight ahead from the top-left end to the junction (about
165 forward steps at 25 mm), so a 100,000-step training budget sees 100 episodes or more."""

ACES = {"map": "aces4", "xy_bin": 10.0, "max_steps": 30_000}
"""Sec. 6.3: the ACES map, its 10 m position bins and 30,000-step time-out."""

_NAV = ("soda.sim.env:SodaNavEnv", "soda.sim.env:SodaNavVectorEnv")
_SMDP = ("soda.learn.smdp_env:SodaOptionEnv", None)
TMAZE = {"map": "tmaze", "max_steps": 10_000}
"""Sec. 6.1: the T-Maze's first task (top_left -> top_right) and 10,000-step time-out."""

ENV_IDS: dict[str, tuple[tuple[str, str | None], dict[str, Any]]] = {
    "soda/TMaze-v0": (_NAV, dict(TMAZE)),
    "soda/TMaze-Short-v0": (_NAV, {**TMAZE, **SHORT_TASK}),
    "soda/ACES4-v0": (_NAV, dict(ACES)),
    "soda/TMaze-A1-v0": (_SMDP, {**TMAZE, "condition": "A1"}),
    "soda/TMaze-TF-v0": (_SMDP, {**TMAZE, "condition": "TF"}),
    "soda/TMaze-Short-A1-v0": (_SMDP, {**TMAZE, **SHORT_TASK, "condition": "A1"}),
    "soda/ACES4-A1-v0": (_SMDP, {**ACES, "condition": "A1"}),
}
"""id -> ((single, vector) entry points, keyword arguments); ``max_steps`` is the primitive
time-out and the spec's ``max_episode_steps``."""


def register_envs() -> None:
    """Register ``ENV_IDS`` with Gymnasium (idempotent; ``import soda`` runs it)."""
    import gymnasium as gym

    for env_id, entry in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        (single, vector), kwargs = entry
        gym.register(
            id=env_id,
            entry_point=single,
            vector_entry_point=vector,
            kwargs=dict(kwargs),
            max_episode_steps=int(kwargs["max_steps"]),
            # The options keep learning (learn=True): a seed does not replay later steps.
            nondeterministic=(single, vector) == _SMDP,
        )
