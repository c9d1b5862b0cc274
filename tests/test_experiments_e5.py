"""Chapter-5 experiments (E5.1 TF, E5.2 HC): statistics by hand, the feature choice, and
tiny-scale smoke runs of ``soda experiment tf|hc`` (results.json, figures, workers)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from soda.experiments import commands
from soda.experiments import e5_1_trajectory_following as e51
from soda.experiments import e5_2_hill_climbing as e52
from soda.experiments.e5_common import (
    condition_seed,
    mean_pairwise_distance,
    moving_average,
    pairwise_spread,
    provide_gng,
    welch,
)

TF_ROW = {"start", "method", "mean_steps", "sem_steps", "mean_endpoint_spread_m", "p_value"}
HC_ROW = {"feature", "method", "mean_final_activation", "mean_steps"}
RESULT_KEYS = {
    "format",
    "summary",
    "must_show",
    "config",
    "gng",
    "definitions",
    "wall_s",
    "seed",
    "scale",
    "figures",
    "thesis",
}


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def test_pairwise_spread_matches_brute_force_and_jackknife():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(9, 2))
    pairs = [np.hypot(*(p[a] - p[b])) for a, b in itertools.combinations(range(9), 2)]
    spread, se = pairwise_spread(p)
    assert spread == pytest.approx(np.mean(pairs))
    assert mean_pairwise_distance(p) == pytest.approx(np.mean(pairs))
    loo = [mean_pairwise_distance(np.delete(p, k, axis=0)) for k in range(9)]
    want = math.sqrt(8 / 9 * np.sum((np.array(loo) - np.mean(loo)) ** 2))
    assert se == pytest.approx(want)


def test_pairwise_spread_of_identical_points_is_zero():
    assert pairwise_spread(np.ones((5, 2))) == (0.0, 0.0)


def test_welch_matches_scipy_and_handles_constant_samples():
    from scipy import stats

    a, b = [1.0, 2.0, 4.0, 7.0], [3.0, 3.5, 9.0, 12.0, 20.0]
    t, p = welch(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert (t, p) == pytest.approx((ref.statistic, ref.pvalue))
    assert welch([2, 2, 2], [2, 2])[1] == 1.0
    assert welch([2, 2, 2], [3, 3])[1] == 0.0


def test_moving_average_is_trailing():
    np.testing.assert_allclose(moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(moving_average([5, 1], 10), [5, 3])


def test_convergence_episode():
    ma = np.array([10, 50, 95, 100, 104, 100.0])
    assert e51.convergence_episode(ma, 100.0) == 2
    assert e51.convergence_episode(np.array([50, 50.0]), 100.0) is None


def test_condition_seeds_differ_by_key_and_repeat():
    assert condition_seed(0, 51, 0, 3) == condition_seed(0, 51, 0, 3)
    assert len({condition_seed(0, 51, s, m) for s in range(3) for m in range(6)}) == 18
    assert condition_seed(1, 51, 0, 3) != condition_seed(0, 51, 0, 3)


# --------------------------------------------------------------------------------------------
# The feature choice of E5.2
# --------------------------------------------------------------------------------------------


def _proto(centre: float, right: float, left: float, base: float = 0.8) -> np.ndarray:
    w = np.full(180, base)
    w[80:100] = centre
    w[:20] = right
    w[160:] = left
    return w


def test_classify_rules():
    assert e52.classify(_proto(1.0, 1.2, 1.1)) == "dead_end"  # far < 2.5
    assert e52.classify(_proto(5.0, 4.0, 0.8)) == "junction"
    assert e52.classify(_proto(6.0, 0.8, 1.0)) == "corridor"
    assert e52.classify(_proto(0.7, 6.0, 0.8)) == "wall"
    assert e52.classify(_proto(3.0, 0.8, 0.8)) == "other"


def test_choose_features_by_class_then_share_with_fallback():
    W = np.stack(
        [
            _proto(1.0, 1.2, 1.1),  # id 10: dead end
            _proto(6.0, 0.8, 1.0),  # id 11: corridor, small share
            _proto(7.0, 0.7, 0.9),  # id 12: corridor, large share
            _proto(0.7, 6.0, 0.8),  # id 13: wall
            _proto(3.0, 0.8, 0.8),  # id 14: other, near the junction
            _proto(0.6, 0.8, 6.0),  # id 15: wall, too rare to pick
        ]
    )
    ids = np.arange(10, 16)
    winners = np.repeat(ids, [30, 10, 40, 15, 5, 0])
    xy = np.zeros((winners.size, 2))
    xy[winners == 14] = [5.0, 5.0]
    picks = e52.choose_features(ids, W, winners, xy, n=5, min_share=0.01, junction_xy=(5, 5))
    got = [(c["unit"], c["role"], c["fallback"]) for c in picks]
    assert got[:4] == [
        (10, "dead_end", False),
        (14, "junction", True),
        (12, "corridor", False),
        (13, "wall", False),
    ]
    assert got[4][0] == 11 and not got[4][2]  # largest remaining of the four classes
    assert all(c["unit"] != 15 for c in picks)


# --------------------------------------------------------------------------------------------
# Tiny-scale smoke runs
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_gng(tmp_path_factory) -> Path:
    """A GNG from a 20,000-step walk, trained once (``provide_gng``'s own training path)."""
    d = tmp_path_factory.mktemp("gng")
    npz, prov = provide_gng(d, steps=e51.SCALES["tiny"].gng_steps, seed=0)
    assert prov["source"] == "trained" and npz.is_file()
    _, prov2 = provide_gng(d, steps=e51.SCALES["tiny"].gng_steps, seed=0)
    assert prov2["source"] == "cached" and prov2["sha1"] == prov["sha1"]
    return npz


def test_the_gng_cache_tells_the_walks_apart(tmp_path) -> None:
    """A network explored over TF macros is not reused for an A0 walk, nor the reverse; an
    E6 experiment on aces4 explores over TF macros (the map's ``explore_walk``)."""
    from soda.experiments.e6_3_aces import SCALES as E63

    _, prov = provide_gng(tmp_path, steps=3000, seed=0, walk="tf")
    assert prov["source"] == "trained" and prov["walk"] == "tf"
    assert "TF macros" in prov["exploration"]
    _, again = provide_gng(tmp_path, steps=3000, seed=0, walk="tf")
    assert again["source"] == "cached"
    _, a0 = provide_gng(tmp_path, steps=3000, seed=0)
    assert a0["source"] == "trained" and a0["walk"] == "a0" and a0["sha1"] != prov["sha1"]
    assert E63["quick"].explore_walk() == "tf" and E63["quick"].to_dict()["walk"] == "tf"


def test_a_given_gng_of_another_robot_is_refused_by_name(tmp_path) -> None:
    """A saved network whose prototypes are not 180-beam scans: one line naming both sizes,
    before any experiment starts (not numba's slice error from deep inside an option)."""
    from soda.learn.gng import HomeostaticGNG

    other = HomeostaticGNG(10, seed=0)
    other.train(np.random.default_rng(0).uniform(0.0, 1.0, (3000, 10)))
    other.save(tmp_path / "other")
    with pytest.raises(ValueError, match="10 components but the laser gives 180 ranges"):
        provide_gng(tmp_path / "out", steps=3000, seed=0, gng_path=tmp_path / "other.npz")


def _check_results(out: Path, row_keys: set[str], figures: list[str]) -> dict:
    doc = json.loads((out / "results.json").read_text())
    assert RESULT_KEYS <= set(doc)
    assert doc["summary"] and all(set(r) == row_keys for r in doc["summary"])
    for name in figures:
        assert (out / name).is_file() and (out / name).stat().st_size > 10_000, name
    assert sorted(doc["figures"]) == sorted(figures)
    assert isinstance(doc["definitions"], dict) and doc["definitions"]
    assert doc["gng"]["n_units"] >= 2 and doc["gng"]["sha1"]
    return doc


def test_tf_tiny_run_and_workers_give_identical_summaries(tiny_gng, tmp_path):
    cfg = e51.SCALES["tiny"]
    res = e51.run_tf_experiment(cfg, tmp_path / "w1", seed=1, workers=1, gng_path=tiny_gng)
    doc = _check_results(
        tmp_path / "w1",
        TF_ROW,
        [
            "fig5_1_endpoints.png",
            "fig5_2_lengths.png",
            "fig5_tf_topn_convergence.png",
        ],
    )
    rows = doc["summary"]
    assert [(r["start"], r["method"]) for r in rows] == [
        (s, m) for s in cfg.starts for m in ("open_loop", "learned")
    ]
    for r in rows:
        assert 0.0 <= r["p_value"] <= 1.0
        assert r["mean_steps"] >= 1 and r["sem_steps"] >= 0 and r["mean_endpoint_spread_m"] >= 0
    for s in cfg.starts:
        entry = doc["starts"][s]
        assert len(entry["methods"]["learned"]["end_points"]) == cfg.eval_last
        assert len(entry["methods"]["open_loop"]["steps"]) == cfg.open_loop_runs
        assert set(entry["top_n"]) == {f"top{n}" for n in cfg.top_ns}
        assert all(len(c["learning_curve"]) == cfg.episodes for c in entry["top_n"].values())
    assert res["must_show"]["rule"]
    # The command, two workers: the same numbers.
    rc = commands.main(
        [
            "tf",
            "--scale",
            "tiny",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "w2"),
            "--workers",
            "2",
            "--gng",
            str(tiny_gng),
        ]
    )
    assert rc == 0
    doc2 = json.loads((tmp_path / "w2" / "results.json").read_text())
    assert doc2["summary"] == rows
    assert doc2["starts"] == doc["starts"]


def test_hc_tiny_run_and_workers_give_identical_summaries(tiny_gng, tmp_path):
    cfg = e52.SCALES["tiny"]
    e52.run_hc_experiment(cfg, tmp_path / "w1", seed=2, workers=1, gng_path=tiny_gng)
    doc = _check_results(
        tmp_path / "w1",
        HC_ROW,
        [
            "fig5_3_features.png",
            "fig5_4_learning.png",
            "fig5_5_bars.png",
        ],
    )
    methods = ["sampling", "model", "learned_top3", "learned_top4", "learned_top5"]
    feats = list(doc["features"])
    assert 1 <= len(feats) <= cfg.n_features and len(set(feats)) == len(feats)
    assert [(str(r["feature"]), r["method"]) for r in doc["summary"]] == [
        (f, m) for f in feats for m in methods
    ]
    for r in doc["summary"]:
        assert 0.0 <= r["mean_final_activation"] <= 1.0 and r["mean_steps"] >= 1
    for e in doc["features"].values():
        assert e["choice"]["starts_found"] >= 1
        for m, d in e["methods"].items():
            assert d["n"] == (cfg.eval_last if m.startswith("learned") else cfg.starts_per_feature)
            for k in ("p_final_vs_sampling", "p_steps_vs_sampling"):
                if k in d:
                    assert 0.0 <= d[k] <= 1.0
        s = e["methods"]["sampling"]
        assert s["mean_sampling_steps"] > 0  # sampling counts its try-and-undo steps
    rc = commands.main(
        [
            "hc",
            "--scale",
            "tiny",
            "--seed",
            "2",
            "--out",
            str(tmp_path / "w2"),
            "--workers",
            "2",
            "--gng",
            str(tiny_gng),
        ]
    )
    assert rc == 0
    doc2 = json.loads((tmp_path / "w2" / "results.json").read_text())
    assert doc2["summary"] == doc["summary"]
    assert doc2["census"] == doc["census"]
    assert doc["config"]["hc"]["stop"] == "signed"  # net progress, the default
    rc = commands.main(
        [
            "hc",
            "--scale",
            "tiny",
            "--seed",
            "2",
            "--out",
            str(tmp_path / "abs"),
            "--gng",
            str(tiny_gng),
            "--hc-stop",
            "abs",
        ]
    )
    assert rc == 0
    doc3 = json.loads((tmp_path / "abs" / "results.json").read_text())
    assert doc3["config"]["hc"]["stop"] == "abs"  # eq. 3.12 as printed


def test_command_parser_plugs_into_a_parent_parser(tmp_path):
    import argparse

    parser = argparse.ArgumentParser(prog="soda")
    sub = parser.add_subparsers(dest="command", required=True)
    commands.add_experiment_parser(sub)
    args = parser.parse_args(["experiment", "hc", "--scale", "full", "--out", str(tmp_path)])
    assert (args.which, args.scale, args.seed, args.workers, args.gng) == ("hc", "full", 0, 1, None)
    assert args.func is commands.cmd_experiment
    with pytest.raises(SystemExit):
        parser.parse_args(["experiment", "tf", "--workers", "0", "--out", str(tmp_path)])


# --------------------------------------------------------------------------------------------
# Quick scale (what CI runs; about 20 s and 45 s on two busy cores, so marked slow)
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("which", ["tf", "hc"])
def test_quick_scale_runs_from_nothing(which, tmp_path):
    rc = commands.main([which, "--scale", "quick", "--out", str(tmp_path), "--workers", "2"])
    assert rc == 0
    figures = (
        ["fig5_1_endpoints.png", "fig5_2_lengths.png", "fig5_tf_topn_convergence.png"]
        if which == "tf"
        else ["fig5_3_features.png", "fig5_4_learning.png", "fig5_5_bars.png"]
    )
    doc = _check_results(tmp_path, TF_ROW if which == "tf" else HC_ROW, figures)
    assert doc["gng"]["source"] == "trained" and (tmp_path / "gng.npz").is_file()
    assert doc["gng"]["gng_steps"] == 100_000
    if which == "tf":
        assert all(0.0 <= r["p_value"] <= 1.0 for r in doc["summary"])
        assert len(doc["summary"]) == 6
    else:
        assert len(doc["summary"]) == 25
        # The guard of E5.2's claim at the defaults: learned HC is cheaper than sampling on
        # most features (issue 11; docs/reproduction.md).
        assert doc["must_show"]["cheaper_on_most_features"], doc["must_show"]


def test_coverage_rule_by_hand():
    """Sec. 4.2's rule made measurable: class-complete networks, and the largest threshold
    for which every seed's network is class-complete."""
    from types import SimpleNamespace

    from soda.experiments.coverage import coverage_of

    beams = np.arange(180)
    dead_end = np.full(180, 1.0)  # everything within 2.5 m
    junction = np.where((beams < 20) | (beams >= 160), 5.0, 3.0)  # open ahead and to a side
    corridor = np.where((beams >= 60) & (beams < 120), 8.0, 1.0)  # far ahead, walls beside
    wall = np.where((beams >= 60) & (beams < 120), 0.5, 3.0)  # a wall just ahead

    class FakeGNG(SimpleNamespace):
        def quantisation_errors(self, Y, relative=False):
            d = np.sqrt(((Y[:, None, :] - self.weights_of_alive[None]) ** 2).sum(-1)).min(1)
            return d / np.linalg.norm(Y, axis=1) if relative else d

    full = np.stack([dead_end, junction, corridor, wall])
    census = np.stack([dead_end, junction * 1.01])
    got = coverage_of(FakeGNG(weights_of_alive=full, n_units=4), census)
    assert got["class_complete"] and got["classes"]["wall"] == 1 and got["units"] == 4
    assert got["q95_relative_error"] == pytest.approx(np.percentile([0.0, 0.01 / 1.01], 95))
    part = coverage_of(FakeGNG(weights_of_alive=full[:3], n_units=3), census)
    assert not part["class_complete"] and part["classes"]["wall"] == 0


def test_funnel_command_tiny(tmp_path):
    rc = commands.main(["funnel", "--scale", "tiny", "--out", str(tmp_path / "f")])
    assert rc == 0
    doc = json.loads((tmp_path / "f" / "results.json").read_text())
    assert set(doc["climbers"]) == {"none", "sampling", "model"}
    none = doc["climbers"]["none"]
    assert none["hc_moved_m"] == 0.0 and none["f_gain"] == 0.0  # TF alone: no climb
    assert doc["climbers"]["sampling"]["mean_steps"] > none["mean_steps"]


def test_counts_most_frequent_first_ties_in_order_of_first_occurrence():
    from soda.experiments.e5_common import counts

    got = counts(["b", "a", "b", 3, "a", "c", 3, 3])
    assert list(got.items()) == [("3", 3), ("b", 2), ("a", 2), ("c", 1)]
    assert counts([]) == {}
