"""The demo answers' pieces: rounding, thinning, and why an option stopped, in words."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from soda_lab.models import Pose

from soda.learn.options import (
    CAUSE_K_MARKOV,
    CAUSE_LEFT_NEIGHBOURHOOD,
    CAUSE_NO_IMPROVEMENT,
    CAUSE_NOT_INITIATED,
    CAUSE_STALL_LIMIT,
    CAUSE_TIMEOUT,
    CAUSE_WINNER_CHANGED,
    OptionResult,
)
from soda.sim.motor import A0_NAMES

MAX_TRACE_POINTS = 4000
"""Longer traces are thinned (every k-th point, the last always kept) before sending."""
ACTION_WORDS = ("forward", "backward", "turn left", "turn right")
"""A0 in words for a class (``A0_NAMES`` order)."""

CAUSE_WORDS = {
    CAUSE_NO_IMPROVEMENT: "no_improvement",
    CAUSE_K_MARKOV: "k_markov",
    CAUSE_WINNER_CHANGED: "winner_changed",
    CAUSE_TIMEOUT: "timeout",
    CAUSE_STALL_LIMIT: "stall_limit",
    CAUSE_NOT_INITIATED: "not_initiated",
    CAUSE_LEFT_NEIGHBOURHOOD: "left_neighbourhood",
}
"""An option's stop cause as the API's ``cause``."""
HC_STOP_WORDS = {
    CAUSE_K_MARKOV: "it levelled off",
    CAUSE_LEFT_NEIGHBOURHOOD: "it left its unit's region",
    CAUSE_NO_IMPROVEMENT: "no move helped",
    CAUSE_TIMEOUT: "safety cap",
}
"""Short words for why an HC step of an A1 action stopped (the policy table's labels)."""
TF_STOP_WORDS = {
    CAUSE_STALL_LIMIT: "stalled against a wall",
    CAUSE_TIMEOUT: "safety cap",
    CAUSE_NOT_INITIATED: "could not start",
}


def rounded(x: float, nd: int = 4) -> float | None:
    """A finite float rounded for JSON, else None."""
    x = float(x)
    return round(x, nd) if math.isfinite(x) else None


def thin(n: int) -> np.ndarray:
    """Indices 0..n-1 thinned to at most MAX_TRACE_POINTS, the last kept."""
    if n <= MAX_TRACE_POINTS:
        return np.arange(n)
    k = math.ceil(n / MAX_TRACE_POINTS)
    idx = np.arange(0, n, k)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def steps_text(n: int) -> str:
    return f"{n} step" if n == 1 else f"{n} steps"


def explain(res: OptionResult, params_cap: int) -> str:
    """Why an option stopped, in words for a class."""
    c = res.cause
    u = res.feature
    if res.kind.startswith("TF"):
        a = ACTION_WORDS[res.action or 0]
        name = f"TF_{res.action},{u}"
        if c == CAUSE_WINNER_CHANGED:
            return (
                f"the winner changed from unit {u} to unit {res.final_winner}: {name} "
                f"(drive {a} inside unit {u}'s region) reached the edge of that region and "
                "ended there (eq. 3.5)."
            )
        if c == CAUSE_STALL_LIMIT:
            return (
                f"stalled against a wall: {name} pushed {a} for 10 steps in a row without "
                f"moving, still inside unit {u}'s region, so it gave up."
            )
        if c == CAUSE_NOT_INITIATED:
            return f"{name} could not start: unit {u} is not the winner here."
        return (
            f"timeout: {name} drove {a} for {res.steps} steps (the safety cap) without leaving "
            f"unit {u}'s region."
        )
    if c == CAUSE_NO_IMPROVEMENT:
        return (
            f"no improvement: every one of the 4 primitive actions (tried and undone) lowered "
            f"unit {u}'s activation, so the robot is on a local maximum of it: a distinctive "
            "state (Table 3.2)."
        )
    if c == CAUSE_K_MARKOV:
        return (
            f"the activation of unit {u} barely changed any more: over the last 10 steps it "
            "moved by less than 0.005 per step on average (the k-Markov test, eq. 3.12), so "
            "the option ended; the check below says whether this is really the top."
        )
    if c == CAUSE_NOT_INITIATED:
        return f"HC_{u} could not start: unit {u} is not the winner here."
    return f"timeout: the climb used its {params_cap} primitive steps (the safety cap) and stopped."


def option_out(res: OptionResult, cap: int, extra: dict[str, Any]) -> dict[str, Any]:
    """One option run as the demo answers it: its poses (``Pose`` rows), trace and cause."""
    assert res.poses is not None
    idx = thin(len(res.trace))
    return {
        "kind": res.kind,
        "feature": res.feature,
        "action": res.action,
        "action_name": None if res.action is None else A0_NAMES[res.action],
        "steps": res.steps,
        "sampling_steps": res.sampling_steps,
        "cause": CAUSE_WORDS.get(res.cause, res.cause),
        "cause_text": explain(res, cap),
        "start_pose": Pose.of(res.start_pose),
        "end_pose": Pose.of(res.end_pose),
        "end_pose_exact": [float(v) for v in res.end_pose],
        "start_winner": int(res.winners[0]),
        "end_winner": res.final_winner,
        "final_activation": rounded(res.final_activation, 6),
        "max_activation": rounded(res.max_activation, 6),
        "stalls": int(res.stalls.sum()),
        "index": idx.tolist(),
        "poses": [Pose.row(p) for p in res.poses[idx]],
        "trace": [rounded(v, 5) for v in res.trace[idx]],
        "winners": res.winners[idx].tolist(),
        **extra,
    }
