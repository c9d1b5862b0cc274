"""Pins of the options agents' episodes (A1, TF), recorded before the option engine was made
faster (issue 15 item 2): the same steps, rewards, decisions and learned tables, bit for bit.

The digests were computed on the code before the change (commit 8c84b5f) and kept: a speed-up
that moved any draw, tie or float would change them.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from soda.experiments.nav_commands import _benchmark_features
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import NavigationAgent
from soda.learn.options import Percept
from soda.sim.env import resolve_task


def _digest(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


@pytest.fixture(scope="module")
def grown(tmaze):
    return Percept(explore(tmaze, ExploreConfig(steps=20_000, seed=3)).gng)


@pytest.fixture(scope="module")
def built(tmaze):
    return Percept(_benchmark_features(tmaze, 91, 0))


def _episodes_digest(tmaze, percept, condition: str, seed: int) -> str:
    task = resolve_task(tmaze, start="top_left", goal="bottom", max_steps=1500)
    agent = NavigationAgent(tmaze, task, percept, condition, seed=seed)
    eps = [agent.run_episode(record=True) for _ in range(3)]
    options = [("tf", key, opt.learner) for key, opt in agent.tf.items()]
    if agent.hc is not None:
        options += [("hc", key, opt.learner) for key, opt in agent.hc.items()]
    nav = agent.navigation_learner
    return _digest(
        {
            "eps": [(e.steps, e.decisions, e.reward, e.success, e.stalls) for e in eps],
            "actions": [e.trace.decision_actions.tolist() for e in eps],
            "winners": [e.trace.decision_winners.tolist() for e in eps],
            "hc_steps": [e.trace.hc_steps.tolist() for e in eps],
            "poses": np.round(eps[2].trace.poses, 12).tolist(),
            "nav_q": np.round(nav._q[: nav.n_states()], 12).tolist(),
            "options": [
                (
                    kind,
                    str(key),
                    learner.steps,
                    np.round(learner._q[: learner.n_states()], 12).tolist(),
                )
                for kind, key, learner in options
            ],
        }
    )


@pytest.mark.parametrize(
    ("condition", "features", "want"),
    [
        ("A1", "grown", "4ea061e3a67d3d35"),
        ("TF", "grown", "2ef4989e9465f0bc"),
        ("A1", "built", "41206e685a607fa0"),
        ("TF", "built", "2b5ea2205d21f7d1"),
    ],
)
def test_options_episodes_are_unchanged_bit_for_bit(tmaze, request, condition, features, want):
    percept = request.getfixturevalue(features)
    got = _episodes_digest(tmaze, percept, condition, seed=7)
    assert got == want  # recorded on the code before the options were made faster
