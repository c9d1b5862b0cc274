"""``soda experiment a2`` (soda.experiments.a2_places) at tiny scale, and its metrics by hand."""

from __future__ import annotations

import argparse
import json

import pytest

from soda.experiments import commands, nav_commands
from soda.experiments.a2_places import SCALES, first_to_90, must_show

KEYS = {"final_mean_steps", "abstract_actions_per_success", "success_rate_last_100",
        "episodes_to_90", "a1_actions_per_success", "phase1_episodes"}  # fmt: skip


def test_first_to_90_by_hand():
    s = [False, True, True, True, False, True, True, True, True, True]
    # window 4: rates from episode 4 on: .75 .75 .75 .75 1.0 -> first at window ending ep 9
    assert first_to_90(s, 4) == 9
    assert first_to_90(s, 1) == 2
    assert first_to_90([True] * 3, 5) is None
    assert first_to_90([False] * 10, 2) is None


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


def test_a2_rejects_other_conditions(tmp_path, capsys):
    rc = nav_commands.main(["a2", "--scale", "tiny", "--conditions", "TF",
                            "--out", str(tmp_path / "x")])  # fmt: skip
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
