"""Navigation over A0 / A1 / TF (Ch. 6): the state tuple, SMDP rewards, the goal cut-off,
transition entropy by hand, the compiled A0 kernel against its Python specification, the
runner (workers, checkpoints, Ray), and tiny-scale runs of the three experiment commands."""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from soda.experiments import commands, nav_commands
from soda.experiments.e6_common import run_agent_task
from soda.experiments.runner import agent_seed, run_agents
from soda.learn.explore import ExploreConfig, explore
from soda.learn.navigation import (
    NavigationAgent,
    NavParams,
    nav_state,
    pair_entropies,
    transition_entropy,
)
from soda.learn.options import Percept
from soda.sim.env import resolve_task
from soda.sim.mapio import load_map
from soda.sim.sensors import compass

SUMMARY_KEYS = {
    "route",
    "condition",
    "agents",
    "episodes",
    "final_mean_steps",
    "final_sem_steps",
    "success_rate_last_100",
    "abstract_actions_per_success",
    "transition_entropy_bits",
    "transition_entropy_winner_bits",
    "end_spread_m",
    "tf_end_spread_m",
    "null_action_rate",
    "ping_pong_rate",
    "hc_winner_change_rate",
    "entropy_decomposition",
    "hc_stop",
}


@pytest.fixture(scope="module")
def gng(tmaze):
    return explore(tmaze, ExploreConfig(steps=20_000, seed=3)).gng


@pytest.fixture(scope="module")
def percept(gng):
    return Percept(gng)


@pytest.fixture(scope="module")
def gng_file(gng, tmp_path_factory):
    base = tmp_path_factory.mktemp("gng") / "gng"
    gng.save(base)
    return base.with_name("gng.npz")


# --------------------------------------------------------------------------------------------
# State, reward, entropy
# --------------------------------------------------------------------------------------------


def test_state_tuple_construction():
    assert nav_state(True, 3, 17) == (1, 3, 17)
    assert nav_state(0, 7, 2, (1, 3)) == (0, 7, 1, 3, 2)
    assert all(type(v) is int for v in nav_state(np.True_, np.int64(3), np.int64(5), (1, 2)))


def test_agent_state_reads_stall_compass_bins_and_winner(tmaze, percept):
    task = resolve_task(tmaze, start="top_left", goal="bottom")
    agent = NavigationAgent(tmaze, task, percept, "A1", seed=1)
    agent.world.reset(np.array([[3.0, 5.0, math.radians(100.0)]]))
    s = agent.state()
    assert s == (0, int(compass(math.radians(100.0))), percept.winner(agent.world.ranges[0]))
    assert s[1] == 2  # 100 degrees is in the north sector
    aces = load_map("aces4")
    fm = explore(aces, ExploreConfig(steps=3000, seed=0)).gng
    t2 = resolve_task(aces, max_steps=100)
    a2 = NavigationAgent(aces, t2, fm, "A0", seed=1)
    a2.world.reset(np.array([[38.7, 19.5, math.pi]]))
    s2 = a2.state()
    assert len(s2) == 5 and s2[2:4] == (3, 1) and s2[1] == 4  # x-bin 3, y-bin 1, west
    assert a2._dense.decode(a2._dense.encode(s2)) == s2


def test_transition_entropy_by_hand():
    counts = {
        ("s", 0, "x"): 2,
        ("s", 0, "y"): 2,
        ("s", 1, "x"): 3,
        ("t", 0, "x"): 1,
        ("t", 0, "z"): 3,
    }
    h = pair_entropies(counts)
    assert h[("s", 0)] == pytest.approx(1.0)
    assert h[("s", 1)] == 0.0
    assert h[("t", 0)] == pytest.approx(-(0.25 * math.log2(0.25) + 0.75 * math.log2(0.75)))
    assert transition_entropy(counts) == pytest.approx((1.0 + 0.0 + 0.8112781244591328) / 3)
    assert math.isnan(transition_entropy({}))


def _one_option_agent(tmaze, percept, gamma, steps):
    """A TF agent whose single option is replaced by a scripted one: two backward steps into
    the west wall (stalls), then one zero command; the budget ends the episode after it."""
    task = resolve_task(tmaze, start=[0.41, 5.0, 0.0], goal="bottom", max_steps=3)
    agent = NavigationAgent(tmaze, task, percept, "TF", seed=2, params=NavParams(gamma=gamma))
    back = agent.world.motor.velocities(np.array([[-1.0, 0.0]]))
    zero = np.zeros((1, 2))

    def scripted(watch, i, **kw):  # a stand-in for HighLevelActions.steps
        for cmd in [back, back, zero][:steps]:
            yield watch.step(cmd)

    agent.actions.steps = scripted
    return agent


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_option_rewards_summed_in_smdp_form(tmaze, percept, gamma):
    agent = _one_option_agent(tmaze, percept, gamma, 3)
    s0 = (agent.world.reset(np.array([agent.task.start])), agent.state())[1]
    ep = agent.run_episode(reference=True)  # the scripted option is a Python stepper
    assert (ep.steps, ep.decisions, ep.stalls, ep.reward) == (3, 1, 2, -13.0)
    rho = -6.0 - gamma * 6.0 - gamma**2 * 1.0  # eq. 2.9
    q = agent.learner.q(s0)
    a = int(np.flatnonzero(q != 0.0)[0])
    # Time-out: a truncation, bootstrapping gamma^3 Q(s', a') = 0 (Q starts at 0).
    assert q[a] == pytest.approx(0.1 * rho)
    assert agent.clock == 3  # the epsilon clock counts primitive steps


def test_goal_check_cuts_an_option_short(tmaze, percept):
    task = resolve_task(tmaze, start=[5.0, 1.6, -90.0], goal="bottom")
    agent = NavigationAgent(tmaze, task, percept, "A1", seed=4)
    fwd = agent.world.motor.velocities(np.array([[1.0, 0.0]]))
    ran = []

    def scripted(watch, i, **kw):  # TF's stand-in: drives forward, far past the goal
        for _ in range(100):
            yield watch.step(fwd)
            ran.append(1)

    agent.tf.steps = scripted
    agent.hc.steps = lambda watch, **kw: pytest.fail("HC must not start after the goal")
    ep = agent.run_episode(record=True, reference=True)  # scripted: the Python stepper
    # cut right after the goal step, before the option looked at it
    assert ep.success and ep.decisions == 1 and ep.steps == len(ran) + 1 < 100
    d = np.hypot(*(ep.trace.poses[:, :2] - task.goal).T)
    assert d[-1] <= task.goal_radius < d[-2]
    assert ep.reward == -(ep.steps - 1)  # the goal step earns 0


# --------------------------------------------------------------------------------------------
# The compiled A0 episode is its Python specification, bit for bit
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("map_name", ["tmaze", "aces4"])
def test_compiled_a0_equals_reference(map_name, tmaze, percept):
    grid = tmaze if map_name == "tmaze" else load_map("aces4")
    fm = percept if map_name == "tmaze" else explore(grid, ExploreConfig(steps=3000, seed=1)).gng
    task = resolve_task(grid, max_steps=400)
    agents = [NavigationAgent(grid, task, fm, "A0", seed=9) for _ in range(2)]
    runs = [
        [a.run_episode(record=True, reference=ref) for _ in range(3)]
        for a, ref in zip(agents, (False, True))
    ]
    for e1, e2 in zip(*runs):
        assert (e1.steps, e1.reward, e1.success, e1.stalls) == (
            e2.steps,
            e2.reward,
            e2.success,
            e2.stalls,
        )
        np.testing.assert_array_equal(e1.trace.poses, e2.trace.poses)
        np.testing.assert_array_equal(e1.trace.decision_winners, e2.trace.decision_winners)
        np.testing.assert_array_equal(e1.trace.decision_actions, e2.trace.decision_actions)
    l1, l2 = (a.navigation_learner for a in agents)
    assert l1.states() == l2.states() and l1.steps == l2.steps
    for s in l1.states():
        np.testing.assert_array_equal(l1.q(s), l2.q(s))
    assert agents[0].transition_counts() == agents[1].transition_counts()
    # Mixing the two paths in one agent continues the same run.
    mixed = NavigationAgent(grid, task, fm, "A0", seed=9)
    for ref in (False, True, False):
        mixed.run_episode(reference=ref)
    for s in l1.states():
        np.testing.assert_array_equal(mixed.navigation_learner.q(s), l1.q(s))


# --------------------------------------------------------------------------------------------
# Runner: workers, checkpoints, Ray
# --------------------------------------------------------------------------------------------


def _task(tmp: Path, gng_file: Path, condition: str, episodes: int, every: int, name: str):
    return {
        "key": name,
        "dir": str(tmp / name),
        "route": "top_left->bottom",
        "route_index": 0,
        "map": "tmaze",
        "start": "top_left",
        "goal": "bottom",
        "max_steps": 250,
        "condition": condition,
        "gng_index": 0,
        "agent_index": 0,
        "seed": agent_seed(0, 0, condition, 0, 0),
        "gng": str(gng_file),
        "gng_sha1": "x",
        "episodes": episodes,
        "record_last": 1,
        "checkpoint_every": every,
        "nav": {},
        "tf": {},
        "hc": {},
        "units": episodes,
    }


def _comparable(r):
    return {k: v for k, v in r.items() if k != "wall_s"}


def test_same_seed_same_results_with_1_and_2_workers(tmp_path, gng_file):
    results = []
    for w in (1, 2):
        tasks = [_task(tmp_path / f"w{w}", gng_file, c, 2, 10, f"{c}") for c in ("A0", "TF")]
        results.append([_comparable(r) for r in run_agents(run_agent_task, tasks, workers=w)])
    for a, b in zip(*results):
        a.pop("key"), b.pop("key")
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


class _Stop(Exception):
    pass


@pytest.mark.parametrize("condition", ["A0", "A1"])
def test_resume_from_checkpoint_equals_uninterrupted(tmp_path, gng_file, condition):
    whole = run_agent_task(
        _task(tmp_path / "a", gng_file, condition, 5, 2, "agent"), lambda n: None
    )
    task = _task(tmp_path / "b", gng_file, condition, 5, 2, "agent")
    done = []

    def stop_after_three(n):
        done.append(n)
        if sum(done) == 3:
            raise _Stop  # interrupted after episode 3: the checkpoint holds episodes 1-2

    with pytest.raises(_Stop):
        run_agent_task(task, stop_after_three)
    assert (Path(task["dir"]) / "checkpoint" / "agent.json").is_file()
    resumed_reports = []
    resumed = run_agent_task(task, resumed_reports.append)
    assert resumed_reports[0] == 2  # the two checkpointed episodes, then three more
    assert json.dumps(_comparable(resumed), sort_keys=True) == json.dumps(
        _comparable(whole), sort_keys=True
    )
    again = []
    assert _comparable(run_agent_task(task, again.append)) == _comparable(resumed)
    assert again == [5]  # a finished agent is read back


def test_checkpoints_keep_their_minimum_spacing_in_seconds(tmp_path, gng_file):
    """``checkpoint_s``: no checkpoint before that much wall time has passed; an agent
    interrupted before its first one starts again from nothing, to the same result."""
    whole = run_agent_task(_task(tmp_path / "a", gng_file, "TF", 5, 2, "agent"), lambda n: None)
    task = {**_task(tmp_path / "b", gng_file, "TF", 5, 2, "agent"), "checkpoint_s": 3600.0}
    done = []

    def stop_after_three(n):
        done.append(n)
        if sum(done) == 3:
            raise _Stop

    with pytest.raises(_Stop):
        run_agent_task(task, stop_after_three)
    assert not (Path(task["dir"]) / "checkpoint").exists()
    reports = []
    resumed = run_agent_task(task, reports.append)
    assert reports[0] == 1  # from the first episode
    assert _comparable(resumed) == _comparable(whole)


@pytest.mark.parametrize("condition", ["A0", "A1"])
def test_a_finished_agent_extended_equals_a_longer_run(tmp_path, gng_file, condition):
    """A reduced-scale run resumed to more episodes gives what the longer run gives."""
    whole = run_agent_task(
        _task(tmp_path / "a", gng_file, condition, 5, 2, "agent"), lambda n: None
    )
    short = _task(tmp_path / "b", gng_file, condition, 3, 2, "agent")
    assert len(run_agent_task(short, lambda n: None)["log"]["steps"]) == 3
    reports: list[int] = []
    longer = run_agent_task({**short, "episodes": 5, "units": 5}, reports.append)
    assert reports == [3, 1, 1]  # three read back, two more run
    assert json.dumps(_comparable(longer), sort_keys=True) == json.dumps(
        _comparable(whole), sort_keys=True
    )
    with pytest.raises(ValueError, match="already holds 5 episodes"):
        run_agent_task({**short, "episodes": 4}, lambda n: None)


def test_record_successes_keeps_every_successful_trace_and_changes_nothing_else(tmp_path, gng_file):
    """``record_successes`` (``soda experiment a2 --record-successes``): the log is the
    unrecorded run's, and the traces are the last ``record_last`` episodes' plus every
    successful one's; a run saved without it is not taken for one with it."""
    near = {"goal": [1.6, 5.0], "max_steps": 400}  # 0.7 m ahead of top_left: often reached
    plain = run_agent_task(
        _task(tmp_path / "a", gng_file, "A1", 8, 4, "agent") | near, lambda n: None
    )
    task = _task(tmp_path / "b", gng_file, "A1", 8, 4, "agent") | near
    rec = run_agent_task(task | {"record_successes": True}, lambda n: None)
    assert rec["log"] == plain["log"]
    ok = [e for e, s in enumerate(rec["log"]["success"]) if s]
    assert set(ok) - {7}, "the test needs a successful episode before the last"
    assert sorted(map(int, rec["traces"])) == sorted(set(ok) | {7})
    assert sorted(map(int, plain["traces"])) == [7]
    for e in ok:
        assert rec["traces"][str(e)]["decision_steps"] == plain_trace_steps(
            tmp_path, gng_file, near, e
        )
    # the plain run's saved result is not read back for a run that asks for the successes
    again = run_agent_task(
        _task(tmp_path / "a", gng_file, "A1", 8, 4, "agent") | near | {"record_successes": True},
        lambda n: None,
    )
    assert sorted(map(int, again["traces"])) == sorted(set(ok) | {7})


def plain_trace_steps(tmp: Path, gng_file: Path, near: dict, e: int) -> list[int]:
    """The decision steps of episode ``e`` of the same agent, recorded as its last one."""
    t = _task(tmp / f"upto{e}", gng_file, "A1", e + 1, 100, "agent") | near
    return run_agent_task(t, lambda n: None)["traces"][str(e)]["decision_steps"]


def test_ray_backend_smoke(tmp_path, gng_file):
    pytest.importorskip("ray", reason="Ray is an optional extra (pip install '.[ray]')")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    tasks = [_task(tmp_path / "ray", gng_file, "A0", 1, 10, "ray-a0")]
    local = [_task(tmp_path / "local", gng_file, "A0", 1, 10, "ray-a0")]
    r_ray = run_agents(run_agent_task, tasks, workers=1, backend="ray")
    r_loc = run_agents(run_agent_task, local, workers=1)
    assert _comparable(r_ray[0]) == _comparable(r_loc[0])


def test_ray_missing_gives_a_clear_error(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ImportError, match=r"pip install '\.\[ray\]'"):
        run_agents(lambda t, r: None, [{}], backend="ray")


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def test_navigation_joins_the_experiment_parser():
    parser = argparse.ArgumentParser(prog="soda")
    sub = parser.add_subparsers(dest="command")
    commands.add_experiment_parser(sub)
    nav_commands.add_navigation_parser(sub)
    args = parser.parse_args(["experiment", "ablation", "--out", "x", "--backend", "ray"])
    assert (args.which, args.backend, args.workers) == ("ablation", "ray", 1)
    args = parser.parse_args(["experiment", "tf", "--out", "x"])
    assert args.which == "tf" and callable(args.func)
    alone = argparse.ArgumentParser(prog="soda").add_subparsers(dest="command")
    p = nav_commands.add_navigation_parser(alone)
    assert p.parse_args(["aces", "--out", "y", "--routes", "start-goal"]).routes == [
        ("start", "goal")
    ]


@pytest.mark.parametrize("which", ["tmaze", "ablation", "aces"])
def test_tiny_experiment_command_writes_results(tmp_path, which, capsys):
    out = tmp_path / which
    rc = nav_commands.main([which, "--scale", "tiny", "--out", str(out), "--seed", "1"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["summary"] and all(SUMMARY_KEYS <= set(r) for r in res["summary"])
    conds = {r["condition"] for r in res["summary"]}
    assert conds == ({"A1", "TF", "A0"} if which == "ablation" else {"A0", "A1"})
    for r in res["summary"]:
        assert (r["abstract_actions_per_success"] is None) or r["condition"] != "A0"
    assert (out / "episodes.csv").read_text().startswith("route,condition,gng,agent,episode")
    for f in res["figures"]:
        assert (out / f).stat().st_size > 1000
    assert "must_show" in res and "thesis" in res
    for r in res["summary"]:
        if r["condition"] == "A0":
            assert r["end_spread_m"] is None and r["null_action_rate"] is None
        else:
            assert 0.0 <= r["null_action_rate"] <= 1.0 and r["end_spread_m"] >= 0.0
        parts = r["entropy_decomposition"]
        assert parts["winner"]["plugin"] <= parts["full"]["plugin"] + 1e-12
        assert parts["full"]["miller_madow"] >= parts["full"]["plugin"]
    if which == "ablation":
        ms = res["must_show"]
        shared = ms["end_spread_shared_weights_m"]  # like with like (same groups, weights)
        assert ms["a1_end_spread_below_tf"] == (shared is not None and shared["A1"] < shared["TF"])
        if shared is not None:
            assert shared["groups"] >= 1 and min(shared["A1"], shared["TF"]) >= 0.0


# Quick scale: the guards of Chapter 6's claims at the defaults (issue 11). E6.1's quick run
# takes about 5 minutes on two quiet cores (10 under load) and E6.2's about 2, too long for
# CI's default run (`.ci/run` runs the slow-marked tests too), so they run only when asked:
#     SODA_LONG_TESTS=1 pytest tests/test_navigation.py -k quick_scale
long_test = pytest.mark.skipif(
    not os.environ.get("SODA_LONG_TESTS"),
    reason="several minutes: set SODA_LONG_TESTS=1 to run the quick-scale E6 guards",
)


@pytest.mark.slow
@long_test
def test_quick_scale_tmaze_shows_a1_beating_a0(tmp_path):
    rc = nav_commands.main(["tmaze", "--scale", "quick", "--out", str(tmp_path), "--workers", "2"])
    assert rc == 0
    ms = json.loads((tmp_path / "results.json").read_text())["must_show"]["top_left->bottom"]
    assert ms["a1_beats_a0"], ms  # A1's last-50 steps below A0's, Welch p < 0.05


@pytest.mark.slow
@long_test
def test_quick_scale_ablation_shows_a1_ends_less_spread_than_tf(tmp_path):
    rc = nav_commands.main(
        ["ablation", "--scale", "quick", "--out", str(tmp_path), "--workers", "2"]
    )
    assert rc == 0
    ms = json.loads((tmp_path / "results.json").read_text())["must_show"]
    assert ms["a1_end_spread_below_tf"], ms["end_spread_shared_weights_m"]


def test_oracle_condition_runs_and_is_labelled(tmp_path):
    out = tmp_path / "oracle"
    rc = nav_commands.main(
        [
            "tmaze",
            "--scale",
            "tiny",
            "--out",
            str(out),
            "--seed",
            "1",
            "--conditions",
            "A1,A1-oracle",
        ]
    )
    assert rc == 0
    rows = {r["condition"]: r for r in json.loads((out / "results.json").read_text())["summary"]}
    assert rows["A1-oracle"]["hc_stop"].startswith("sampling climber")
    assert rows["A1"]["hc_stop"].startswith("net progress")


def test_hc_default_stop_is_net_progress(tmaze, percept):
    """``HCParams.stop = "signed"`` (the default): the window holds signed deltas, so the
    test is the net progress (f_t - f_{t-c_w}) / c_w < c_stop."""
    from soda.learn.hill_climbing import HCOptions, HCParams
    from soda.sim.world import BatchWorld

    p = HCParams()
    assert p.stop == "signed"
    world = BatchWorld(tmaze, seed=5)
    world.reset(np.array([[3.0, 5.0, 0.3]]))
    hc = HCOptions(percept, p, seed=1)
    r = hc.run(world)
    assert r.steps >= p.c_w
    if r.cause == "k_markov":
        assert np.diff(r.trace)[-p.c_w :].mean() < p.c_stop


def test_ablation_compares_the_oracle_with_tf_when_it_ran(tmp_path):
    """E6.2 with A1-oracle among its conditions: ``must_show["oracle"]`` holds the thesis's
    HC claims for it against TF (the same keys as A1's, computed from its own agents)."""
    out = tmp_path / "ablation"
    argv = ["ablation", "--scale", "tiny", "--out", str(out), "--seed", "1"]
    assert nav_commands.main([*argv, "--conditions", "A1,TF,A1-oracle"]) == 0
    res = json.loads((out / "results.json").read_text())
    ms, rows = res["must_show"], {r["condition"]: r for r in res["summary"]}
    oracle = ms["oracle"]
    assert oracle["abstract_actions_per_success"]["TF"] == ms["abstract_actions_per_success"]["TF"]
    assert oracle["final_mean_steps"]["A1"] == rows["A1-oracle"]["final_mean_steps"]
    assert oracle["end_spread_m"]["A1"] == rows["A1-oracle"]["end_spread_m"]
    per_gng = res["entropy_per_gng"]
    want = np.mean([g["TF"]["mean"] - g["A1-oracle"]["mean"] for g in per_gng])
    assert oracle["entropy_difference_bits"] == pytest.approx(want, abs=1e-6)
    assert "A1-oracle" in ms["entropy_decomposition"]
