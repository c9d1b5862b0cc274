"""Stepping a navigate run's learned policy, one high-level action at a time (no learning).

A session is the run's saved ``NavigationAgent`` at its task's start. Each step is one greedy
decision (``NavigationAgent.decide`` / ``act``: TF_ij, then, for A1, HC on the new winner;
for A1-oracle, the sampling climber on it), labelled with which options ran, whether they
were ever trained, and how many primitive steps each took.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from soda_lab.demo.runs import DemoError, RunDemo
from soda_lab.demo.words import (
    ACTION_WORDS,
    CAUSE_WORDS,
    HC_STOP_WORDS,
    TF_STOP_WORDS,
    rounded,
    steps_text,
    thin,
)
from soda_lab.models import Pose
from soda_lab.runs.a2 import a1_layer

from soda.learn.a2 import A1_ACTION, A2Agent, A2Params, saved_option_level
from soda.learn.navigation import CONDITION_A1_ORACLE, NavigationAgent
from soda.learn.options import CAUSE_WINNER_CHANGED
from soda.learn.places import END, node_json
from soda.sim.motor import A0_NAMES


def new_session(d: RunDemo) -> dict[str, Any]:
    """A session at the task's start; 409 for a run without a steppable learned policy."""
    if d.kind == "a2":
        return _a2_session(d)
    if d.kind != "navigate":
        raise DemoError(
            409,
            f"run {d.run_id} is an {d.kind} run: only a Navigate run has a learned policy to step",
        )
    cond = d.config.get("condition", "A1")
    if cond == "A0":
        raise DemoError(
            409,
            f"run {d.run_id} learned over primitive actions (A0): there are no high-level actions to step",
        )
    agent, task = d.saved_agent(cond)
    return _at_start(
        d,
        agent,
        task,
        learned_tf=set(agent.tf) if agent.tf is not None else set(),
        learned_hc=set(agent.hc) if agent.hc is not None else set(),
    )


def _at_start(d: RunDemo, agent: NavigationAgent, task: Any, **extra: Any) -> dict[str, Any]:
    """A new session: ``agent``'s robot at the task's start, nothing stepped yet."""
    agent.world.reset(np.array([task.start]))
    return {
        "run_id": d.run_id,
        "agent": agent,
        "task": task,
        "steps": 0,
        "reward": 0.0,
        "decisions": 0,
        "done": False,
        "lock": threading.Lock(),
        **extra,
    }


def _a2_session(d: RunDemo) -> dict[str, Any]:
    """An a2 run's learned A2 agent on its abstraction, at the task's start."""
    if d.agent_dir is None:
        raise DemoError(409, f"run {d.run_id} has not saved its A2 agent yet (it saves at the end)")
    try:
        task = d.task()
        a1_dir = d.run_dir.parent / str(d.config["a1_run"])
        nav = a1_layer(d.grid, a1_dir, d.percept, learned=False)  # a2.restore brings its own
        level = saved_option_level(d.agent_dir)  # over A0 after a0_options
        a2 = A2Agent(nav, d.a2_abstraction()[0], d.seed, A2Params(option_level=level))
        a2.restore(d.agent_dir)
    except (ValueError, OSError, KeyError) as exc:
        raise DemoError(
            409, f"run {d.run_id}: its saved A2 agent cannot be loaded: {exc}"
        ) from None
    return _at_start(d, nav, task, a2=a2)


def session_start(sid: str, sess: dict[str, Any]) -> dict[str, Any]:
    """``policy/reset``'s answer: the session and where its agent stands."""
    agent = sess["agent"]
    a2 = sess.get("a2")
    return {
        "session": sid,
        "run_id": sess["run_id"],
        "condition": "A2" if a2 is not None else agent.condition,
        "pose": Pose.of(agent.world.poses[0]),
        "state": list(agent.state()),
        "winner": int(agent.state()[-1]),
        "goal": list(sess["task"].goal),
        "goal_radius": sess["task"].goal_radius,
        "max_steps": sess["task"].max_steps,
        "episodes_learned": a2.episodes if a2 is not None else agent.episodes,
        **(
            {"options_over": a2.params.option_level, "a1_condition": agent.condition}
            if a2 is not None
            else {}
        ),
    }


def step(sess: dict[str, Any]) -> dict[str, Any]:
    """One greedy decision of the session's agent, labelled; 409 once the episode is over."""
    with sess["lock"]:
        if sess["done"]:
            raise DemoError(
                409, "this episode is over (goal reached or time-out): press Reset to start again"
            )
        return _a2_decision(sess) if "a2" in sess else _decision(sess)


def _account(sess: dict[str, Any], steps: int, reward: float, watch: Any) -> dict[str, Any]:
    """Add one decision's steps and reward to the session (done at the goal or the time-out)
    and answer what every step's answer shares: where it ended and the totals."""
    agent, task = sess["agent"], sess["task"]
    sess["steps"] += steps
    sess["reward"] += reward
    sess["decisions"] += 1
    timeout = sess["steps"] >= task.max_steps
    sess["done"] = watch.reached or timeout
    poses = np.array(watch.trail)
    idx = thin(len(poses))
    return {
        "decision": sess["decisions"],
        "steps": steps,
        "stalls": watch.n_stalls,
        "reward": reward,
        "end_winner": int(agent.percept.winner(agent.world.ranges[0])),
        "end_pose": Pose.of(agent.world.poses[0]),
        "poses": [Pose.row(p) for p in poses[idx]],
        "index": idx,
        "reached": watch.reached,
        "timeout": timeout and not watch.reached,
        "done": sess["done"],
        "total_steps": sess["steps"],
        "total_reward": sess["reward"],
        "decisions": sess["decisions"],
    }


def _a2_decision(sess: dict[str, Any]) -> dict[str, Any]:
    """One greedy A2 option (``A2Agent.decide`` / ``act``), no learning: which gateway it
    drove to and how many A1 and primitive steps that took."""
    a2, nav, task = sess["a2"], sess["agent"], sess["task"]
    s = nav.state()
    start_winner = int(s[-1])
    o = a2.decide(greedy=True)
    out, watch = a2.act(o, budget=task.max_steps - sess["steps"], record=True)
    common = _account(sess, out.steps, float(sum(out.rewards)), watch)
    del common["index"]
    if o.kind != A1_ACTION and a2.params.option_level == "A0":
        label = f"{o.name}: {steps_text(out.steps)} of primitive actions ({out.status})"
    else:
        label = (
            f"{o.name}: {out.a1_actions} A1 action{'' if out.a1_actions == 1 else 's'}, "
            f"{steps_text(out.steps)} ({out.status})"
        )
    return {
        **common,
        "state": list(s),
        "option": o.name,
        "a2": {
            "kind": o.kind,
            "target": "goal" if o.target == END else node_json(o.target),
            "a1_actions": out.a1_actions,
            "status": out.status,
        },
        "tf": {"j": start_winner, "steps": out.steps},
        "hc": None,
        "label": label,
        "hc_from": None,
    }


def _decision(sess: dict[str, Any]) -> dict[str, Any]:
    agent = sess["agent"]
    task = sess["task"]
    s = agent.state()
    j = int(s[-1])
    q = agent.learner.q(s)
    a = agent.decide(s, greedy=True)
    d, watch = agent.act(a, budget=task.max_steps - sess["steps"], record=True)
    prog = d.progress
    tf_res = prog.tf if prog is not None else None
    hc_res = d.outcome.hc if d.outcome is not None else None
    tf_learned = (a, j) in sess["learned_tf"]
    hc_unit: int | None = None
    hc_learned = False
    tf_steps = d.steps if tf_res is None else tf_res.steps
    sampling = agent.condition == CONDITION_A1_ORACLE  # its HC step: the sampling climber
    if prog is not None and prog.hc_start >= 0:
        hc_unit = int(prog.option[1])
        hc_learned = hc_unit in sess["learned_hc"]
    steps = d.steps
    common = _account(sess, steps, float(sum(d.rewards)), watch)
    idx = common.pop("index")
    label = f"TF_{a},{j} ({ACTION_WORDS[a]} in unit {j}'s region{'' if tf_learned else ', never trained'})"
    if tf_res is not None:
        label += f": {steps_text(tf_steps)}, " + (
            f"winner changed to {tf_res.final_winner}"
            if tf_res.cause == CAUSE_WINNER_CHANGED
            else TF_STOP_WORDS.get(tf_res.cause, tf_res.cause)
        )
    else:
        label += f": cut after {steps_text(tf_steps)} ({'goal reached' if watch.reached else 'time-out'})"
    if hc_unit is not None:
        climb = (
            f"the sampling climber on unit {hc_unit}"
            if sampling
            else f"HC_{hc_unit}{'' if hc_learned else ' (never trained)'}"
        )
        label += f"; then {climb}: {steps_text(steps - tf_steps)}"
        if hc_res is not None:
            label += f" ({HC_STOP_WORDS.get(hc_res.cause, hc_res.cause)})"
        if hc_res is None:
            label += " (cut: " + ("goal reached)" if watch.reached else "time-out)")
    return {
        **common,
        "state": list(s),
        "q": [rounded(v, 3) for v in q],
        "action": a,
        "action_name": A0_NAMES[a],
        "tf": {
            "i": a,
            "j": j,
            "learned": tf_learned,
            "steps": tf_steps,
            "cause": None if tf_res is None else CAUSE_WORDS.get(tf_res.cause, tf_res.cause),
        },
        "hc": None
        if hc_unit is None
        else {
            "unit": hc_unit,
            "learned": hc_learned,
            "climber": "sampling" if sampling else "learned",
            "steps": steps - tf_steps,
            "cause": None if hc_res is None else CAUSE_WORDS.get(hc_res.cause, hc_res.cause),
        },
        "label": label,
        "hc_from": None if hc_unit is None else int(np.searchsorted(idx, tf_steps)),
    }
