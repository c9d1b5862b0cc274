"""``soda experiment a2`` (soda.experiments.a2_places) at tiny scale, and its metrics by hand."""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import replace

import pytest

from soda.experiments import commands, nav_commands
from soda.experiments.a2_places import (
    CONDITION_A2,
    CONDITION_A2_A0,
    SCALES,
    _a2_signature,
    first_to_90,
    must_show,
)
from soda.experiments.e6_common import CONDITION_COLOURS, CONDITION_LABELS

KEYS = {
    "final_mean_steps",
    "abstract_actions_per_success",
    "success_rate_last_100",
    "episodes_to_90",
    "a1_actions_per_success",
    "phase1_episodes",
}


def test_first_to_90_by_hand():
    s = [False, True, True, True, False, True, True, True, True, True]
    # window 4: rates from episode 4 on: .75 .75 .75 .75 1.0 -> first at window ending ep 9
    assert first_to_90(s, 4) == 9
    assert first_to_90(s, 1) == 2
    assert first_to_90([True] * 3, 5) is None
    assert first_to_90([False] * 10, 2) is None


def test_the_a2_curve_has_its_own_colour_and_label():
    """Fig. 7.2 draws A2 beside A1: without an entry of its own, matplotlib's default blue
    made the two curves look alike."""
    for cond in (CONDITION_A2, CONDITION_A2_A0):
        assert cond in CONDITION_COLOURS and cond in CONDITION_LABELS
    assert len(set(CONDITION_COLOURS.values())) == len(CONDITION_COLOURS)


def test_must_show_rules():
    rows = [
        {"condition": "A1", "abstract_actions_per_success": 30.0, "episodes_to_90": 80.0},
        {"condition": "A2", "abstract_actions_per_success": 9.0, "episodes_to_90": None},
    ]
    m = must_show("tmaze", "quick", rows)
    assert m["a2_third_of_a1"] is True and "a2_five_or_fewer" not in m
    assert must_show("tmaze", "full", rows)["a2_five_or_fewer"] is False
    assert must_show("aces4", "quick", rows)["a2_sooner_to_90"] is False
    assert must_show("tmaze", "quick", rows[:1]) == {"a2_ran": False}


def test_a2_joins_the_experiment_parser():
    parser = argparse.ArgumentParser(prog="soda")
    sub = parser.add_subparsers(dest="command")
    commands.add_experiment_parser(sub)
    nav_commands.add_navigation_parser(sub)
    args = parser.parse_args(["experiment", "a2", "--map", "aces4", "--out", "x"])
    assert (args.which, args.map, args.scale) == ("a2", "aces4", "quick")
    assert set(SCALES) == {"tmaze", "aces4"}
    assert all({"quick", "full"} <= set(v) for v in SCALES.values())
    flags = ["--scale", "full", "--phase1-episodes", "300", "--episodes", "1200", "--gngs", "1"]
    flags += ["--path-options", "direction", "--bootstrap", "--record-successes"]
    flags += ["--nodes", "state", "--a0-options", "--abstraction-from", "agent"]
    args = parser.parse_args(["experiment", "a2", "--map", "aces4", "--out", "x", *flags])
    cfg = nav_commands.a2_config(args)
    full = SCALES["aces4"]["full"]
    assert cfg.a0_options and not full.a0_options and cfg.a0_trace_episodes == 50
    with pytest.raises(ValueError, match="a0_trace_episodes"):
        replace(full, a0_trace_episodes=0)
    assert (cfg.phase1.episodes, cfg.episodes, cfg.phase1.gngs) == (300, 1200, 1)
    assert cfg.a2.path_options == "direction" and cfg.a2.bootstrap
    assert cfg.phase1.record_successes and not full.phase1.record_successes
    assert cfg.nodes == "state" and full.nodes == "winner"
    with pytest.raises(ValueError, match="nodes must be one of"):
        replace(full, nodes="unit")
    assert cfg.abstraction_from == "agent" and full.abstraction_from == "gng"
    with pytest.raises(ValueError, match="abstraction_from must be one of"):
        replace(full, abstraction_from="episode")
    assert (cfg.phase1.agents, cfg.phase1.max_steps) == (full.phase1.agents, full.phase1.max_steps)


def test_a2_over_the_oracle_a1():
    """``--conditions A1-oracle`` makes the oracle A1 the layer under A2: phase 1's one
    condition, the row A2 is compared with, and named in an A2 agent's signature."""
    parser = argparse.ArgumentParser(prog="soda")
    nav_commands.add_navigation_parser(parser.add_subparsers(dest="command"))
    base = ["experiment", "a2", "--out", "x", "--conditions"]
    cfg = nav_commands.a2_config(parser.parse_args([*base, "A1-oracle,A0"]))
    assert cfg.phase1.conditions == ("A1-oracle",) and cfg.a1_condition == "A1-oracle" and cfg.a0
    assert SCALES["tmaze"]["full"].a1_condition == "A1"
    with pytest.raises(ValueError, match="one A1 layer"):
        nav_commands.a2_config(parser.parse_args([*base, "A1,A1-oracle"]))
    with pytest.raises(ValueError, match="one A1 layer"):
        replace(cfg, phase1=replace(cfg.phase1, conditions=("A1", "TF")))
    rows = [
        {"condition": "A1", "abstract_actions_per_success": 9.0, "episodes_to_90": None},
        {"condition": "A1-oracle", "abstract_actions_per_success": 30.0, "episodes_to_90": 5},
        {"condition": "A2", "abstract_actions_per_success": 9.0, "episodes_to_90": None},
    ]
    assert must_show("tmaze", "quick", rows)["a2_third_of_a1"] is False
    m = must_show("tmaze", "quick", rows, "A1-oracle")
    assert m["a2_third_of_a1"] is True and m["A1_actions_per_success"] == 30.0
    task = {k: 0 for k in ("map", "start", "goal", "max_steps", "seed", "a1_seed", "gng_sha1")}
    task |= {"nav": {}, "tf": {}, "hc": {}, "record_last": 1, "trace_sources": []}
    task |= {"log_lengths": False, "moving_lengths": False, "a2": {}}
    assert "a1_condition" not in _a2_signature(task | {"condition": "A1"})
    assert _a2_signature(task | {"condition": "A1-oracle"})["a1_condition"] == "A1-oracle"


def test_a2_rejects_other_conditions(tmp_path, capsys):
    rc = nav_commands.main(
        ["a2", "--scale", "tiny", "--conditions", "TF", "--out", str(tmp_path / "x")]
    )
    assert rc == 2
    assert "a2 runs A2 and A1" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_a2_command_writes_results_and_reads_back(tmp_path, capsys):
    out = tmp_path / "a2"
    argv = ["a2", "--map", "tmaze", "--scale", "tiny", "--out", str(out), "--seed", "1"]
    assert nav_commands.main(argv) == 0
    res = json.loads((out / "results.json").read_text())
    assert {r["condition"] for r in res["summary"]} == {"A1", "A2"}
    assert all(KEYS <= set(r) for r in res["summary"])
    ab = res["abstraction"][0]
    assert ab["traces"] >= 1 and ab["split"]["threshold_steps"] > 0
    assert ab["gateways"] and ab["places"]
    for f in res["figures"]:
        assert (out / f).stat().st_size > 1000
    assert "fig7_1_places.png" in res["figures"]
    a2 = next(r for r in res["summary"] if r["condition"] == "A2")
    assert a2["phase1_episodes"] == SCALES["tmaze"]["tiny"].phase1.episodes
    # the same command again reads every agent back: the same rows
    assert nav_commands.main(argv) == 0
    again = json.loads((out / "results.json").read_text())
    assert again["summary"] == res["summary"]
    # --bootstrap: the A1 rows read back, the A2 agents seeded (and so re-run)
    assert nav_commands.main([*argv, "--bootstrap"]) == 0
    boot = json.loads((out / "results.json").read_text())
    rows = {r["condition"]: r for r in boot["summary"]}
    assert rows["A1"] == next(r for r in res["summary"] if r["condition"] == "A1")
    for f in (out / "a2" / "agents").glob("*A2*/result.json"):
        seeded = json.loads(f.read_text())["bootstrap"]
        assert set(seeded) == {"option_samples", "executions"}
        assert seeded["option_samples"] > 0
    # --nodes state: the same A1 rows; the abstraction's nodes are (compass, winner)
    assert nav_commands.main([*argv, "--bootstrap", "--nodes", "state"]) == 0
    st = json.loads((out / "results.json").read_text())
    assert {r["condition"]: r for r in st["summary"]}["A1"] == rows["A1"]
    ab = st["abstraction"][0]
    assert ab["nodes"] == "state" and ab["gateways"]
    for g in ab["gateways"]:
        assert len(g["node"]) == 2 and g["node"][1] == g["winner"] and 0 <= g["node"][0] < 8
    for f in (out / "a2" / "agents").glob("*A2*/result.json"):  # re-run, not read back
        assert json.loads(f.read_text())["task"]["nodes"] == "state"
    # --a0-options: phase 2 as without it (recording its primitive steps changes nothing),
    # then phase 3: the A2 agents over A1 and over A0, as many episodes again
    assert nav_commands.main([*argv, "--a0-options"]) == 0
    a0 = json.loads((out / "results.json").read_text())

    def timeless(row):
        return {k: v for k, v in row.items() if k != "agent_wall_s_total"}

    assert [timeless(r) for r in a0["summary"]] == [timeless(r) for r in res["summary"]]
    p3 = {r["condition"]: r for r in a0["phase3_summary"]}
    assert "fig7_3_options_over_a0.png" in a0["figures"]
    assert set(p3) == {"A2", "A2/A0"}
    n2 = SCALES["tmaze"]["tiny"].episodes
    assert all(r["episodes"] == n2 and KEYS <= set(r) for r in p3.values())
    for f in (out / "a2" / "agents").glob("*A2*/result.json"):
        part = json.loads(f.read_text())["phase3"]
        assert part["A2"]["a0_seed_samples"] is None
        assert part["A2/A0"]["a0_seed_samples"] >= 0
        assert part["A2/A0"]["a0_trace_episodes"] == n2
        assert not (f.parent / "phase2").exists()
    # --a1-actions: the A1 rows read back, the A2 agents re-run with the four A1 actions
    # beside their options in every state (so more than four labels)
    assert nav_commands.main([*argv, "--a1-actions"]) == 0
    a1x = json.loads((out / "results.json").read_text())
    assert {r["condition"]: r for r in a1x["summary"]}["A1"] == rows["A1"]
    for f in (out / "a2" / "agents").glob("*A2*/result.json"):
        done = json.loads(f.read_text())
        assert done["task"]["a2"]["a1_actions"] is True and done["n_labels"] > 4
    # --conditions A1-oracle: the same GNG (read back), the oracle A1 in phase 1 and under A2
    assert nav_commands.main([*argv, "--conditions", "A1-oracle"]) == 0
    orc = json.loads((out / "results.json").read_text())
    assert {r["condition"] for r in orc["summary"]} == {"A1-oracle", "A2"}
    assert [g["path"] for g in orc["gngs"]] == [g["path"] for g in res["gngs"]]
    assert orc["gngs"][0]["source"] == "cached"
    assert {r["condition"] for r in orc["phase1_summary"]} == {"A1-oracle"}
    assert "a2_third_of_a1" in orc["must_show"]
    a2_results = [json.loads(f.read_text()) for f in (out / "a2/agents").glob("*A2*/result.json")]
    assert len(a2_results) == 1 and a2_results[0]["task"]["a1_condition"] == "A1-oracle"


@pytest.mark.slow
def test_tiny_a2_abstraction_from_each_agent(tmp_path):
    """``--abstraction-from agent``: each A2 agent learns over the abstraction of its own A1
    agent's recorded episodes, written beside the GNG's and judged at the junction."""
    from soda.experiments.a2_places import abstraction_of

    out = tmp_path / "a2"
    argv = ["a2", "--scale", "tiny", "--agents", "2", "--out", str(out), "--nodes", "state"]
    assert nav_commands.main([*argv, "--abstraction-from", "agent"]) == 0
    res = json.loads((out / "results.json").read_text())
    docs = {(d["gng"], d["agent"]): d for d in res["agent_abstractions"]}
    assert set(docs) == {(0, 0), (0, 1)}
    assert set(res["must_show"]["junction_gateways_per_agent"]) == {"0/a0", "0/a1"}
    a2 = [json.loads(f.read_text()) for f in sorted((out / "a2/agents").glob("*A2*/result.json"))]
    assert [r["agent"] for r in a2] == [0, 1]
    for r in a2:
        (src,) = r["task"]["trace_sources"]  # its own A1 agent's, and only that
        assert src.endswith(f"g0-a{r['agent']}/result.json")
        ab, traces, _ = abstraction_of(r["task"])
        doc = json.loads((out / f"abstraction-g0-a{r['agent']}.json").read_text())
        assert doc == docs[(0, r["agent"])] and doc["traces"] == len(traces)
        assert len(doc["gateways"]) == len(ab.gateways)
    # the pooled default: one abstraction of both agents' episodes under both A2 agents
    assert nav_commands.main(argv) == 0
    pooled = json.loads((out / "results.json").read_text())
    assert "agent_abstractions" not in pooled
    ok = sum(d["successful_traces"] for d in docs.values())  # or, if none, every time-out
    assert pooled["abstraction"][0]["traces"] == (ok or sum(d["traces"] for d in docs.values()))
    for f in (out / "a2/agents").glob("*A2*/result.json"):
        assert len(json.loads(f.read_text())["task"]["trace_sources"]) == 2


def test_a2_signature_names_a1_actions_only_when_on():
    """Results saved before ``a1_actions`` existed have no such key: with it off, the
    signature leaves it out, so they still read back; with it on, it is there."""
    task = {k: 0 for k in ("map", "start", "goal", "max_steps", "seed", "a1_seed", "gng_sha1")}
    task |= {"nav": {}, "tf": {}, "hc": {}, "record_last": 1, "trace_sources": []}
    task |= {"log_lengths": False, "moving_lengths": False}
    off = _a2_signature(task | {"a2": {"max_a1": 30, "a1_actions": False}})
    on = _a2_signature(task | {"a2": {"max_a1": 30, "a1_actions": True}})
    assert off["a2"] == {"max_a1": 30} and on["a2"] == {"max_a1": 30, "a1_actions": True}


def _route_trace(points, winners, actions):
    """A trace whose decision k began at ``points[k]`` (x, y, theta) and whose last action
    ended at ``points[-1]``; 10 primitive steps per metre (at least 5 per action)."""
    import numpy as np

    from soda.learn.navigation import EpisodeTrace

    poses, starts = [], []
    for a, b in itertools.pairwise(points):
        n = max(5, int(10 * np.hypot(b[0] - a[0], b[1] - a[1])))
        starts.append(len(poses))
        poses.extend(np.linspace(a, b, n, endpoint=False).tolist())
    poses.append(list(points[-1]))
    return EpisodeTrace(
        np.array(poses),
        np.array(starts),
        np.array(winners),
        np.array(actions),
        np.full(len(starts), -1),
    )


def test_junction_gateways_from_the_tmaze_geometry():
    from soda.experiments.a2_places import junction_gateways
    from soda.learn.places import build_abstraction
    from soda.sim.mapio import load_map

    grid = load_map("tmaze")
    # top-left -> bottom as in the traces: forward to the junction, four small turns, down the
    # stem; forward actions are the long ones (at least 1.5 m), turns 5 steps
    pts = [
        (0.9, 5.0, 0.0),
        (2.5, 5.0, 0.0),
        (4.9, 4.7, 0.0),
        (4.9, 4.7, -0.4),
        (4.9, 4.7, -0.8),
        (4.9, 4.7, -1.2),
        (5.0, 4.3, -1.57),
        (5.1, 2.6, -1.57),
        (5.0, 0.9, -1.57),
    ]
    winners = [1, 2, 3, 4, 5, 6, 7, 8]
    actions = [0, 0, 3, 3, 3, 0, 0, 0]
    ab = build_abstraction([_route_trace(pts, winners, actions)])
    assert ab.gateways == (1, 3, 7)  # 6 -> 7 is a 0.4 m (short) forward nudge
    j = junction_gateways(ab, grid)
    assert j["junction_m"] == [4.2, 5.8, 4.2, 5.8]
    assert (j["entering"], j["leaving"], j["holds"]) == ([3], [7], True)
    assert (j["gateways"], j["gateways_not_at_junction"]) == (3, 1)
    # one long action through the junction along the top corridor, then turns: the gateways
    # are at its two ends, none at the junction
    pts2 = [(0.9, 5.0, 0.0), (9.1, 5.0, 0.0), (9.1, 5.0, 0.5), (9.1, 5.0, 1.0)]
    ab2 = build_abstraction([_route_trace(pts2, [1, 2, 3], [0, 3, 3])])
    assert ab2.gateways == (1, 2)
    assert junction_gateways(ab2, grid) | {"junction_m": None} == {
        "junction_m": None,
        "margin_m": 0.5,
        "entering": [],
        "leaving": [],
        "holds": False,
        "gateways": 2,
        "gateways_not_at_junction": 2,
    }
