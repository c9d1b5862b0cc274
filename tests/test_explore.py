"""Exploration (random A0 walk + Homeostatic-GNG), the prototype figure and ``soda explore``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from realmaps import REAL_MAPS, shared_maps_dir

from soda.learn.explore import (
    STOP_NO_GROWTH,
    STOP_STEPS,
    ExploreConfig,
    Explorer,
    explore,
    random_actions,
    visited_fraction,
)
from soda.learn.gng import GNGParams, HomeostaticGNG
from soda.learn.prototypes import plot_prototypes, prototype_rows
from soda.learn.trajectory_following import TFParams

SODA = Path(sys.executable).parent / "soda"
EXPLORE_KEYS = {
    "format",
    "map",
    "seed",
    "steps",
    "steps_requested",
    "stopped_early",
    "reason",
    "stop_after",
    "units",
    "edges",
    "units_added",
    "units_deleted",
    "quantisation_error",
    "growth_statistic",
    "coverage_error",
    "visited_fraction",
    "wall_s",
    "sim_s",
    "gng_s",
    "params",
    "config",
    "history",
    "trail",
    "definitions",
    "code_version",
}
HISTORY_KEYS = {
    "step",
    "units",
    "edges",
    "units_added",
    "units_deleted",
    "quantisation_error",
    "growth_statistic",
    "wall_s",
}


def soda(*args: str, ok: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(SODA), *args], capture_output=True, text=True, timeout=300)
    if ok:
        assert proc.returncode == 0, proc.stderr
    return proc


def small(**kw) -> ExploreConfig:
    base = dict(steps=6000, seed=1, chunk=2000, history_every=2000, pose_every=500)
    base.update(kw)
    return ExploreConfig(**base)


# -- the library -------------------------------------------------------------------------


def test_actions_are_uniform_and_a_pure_function_of_seed_and_step():
    a = random_actions(7, 0, 0, 40_000, 4)
    assert a.min() == 0 and a.max() == 3
    assert np.allclose(np.bincount(a) / a.size, 0.25, atol=0.01)
    # Any cut of the step range gives the same actions; another seed others.
    assert np.array_equal(a[1234:5678], random_actions(7, 0, 1234, 5678 - 1234, 4))
    assert (random_actions(8, 0, 0, 1000, 4) != a[:1000]).mean() > 0.6


def test_same_seed_same_gng_and_chunking_does_not_matter(tmaze):
    r1 = explore(tmaze, small())
    r2 = explore(tmaze, small(chunk=700))
    for r in (r1, r2):
        assert r.steps == r.gng.steps == 6000 and r.reason == STOP_STEPS
        assert not r.stopped_early
    assert np.array_equal(r1.gng.weights_of_alive, r2.gng.weights_of_alive)
    assert np.array_equal(r1.gng.edges, r2.gng.edges)
    assert np.array_equal(r1.gng.unit_ids, r2.gng.unit_ids)
    assert np.array_equal(r1.trail, r2.trail)
    assert r1.history["units"] == r2.history["units"]
    other = explore(tmaze, small(seed=2))
    assert not np.array_equal(other.trail, r1.trail)


# -- the walk over TF macros (Sec. 4.3) ---------------------------------------------------------


def test_a_tf_macro_repeats_one_action_until_the_winner_changes(tmaze):
    """Each macro holds one primitive action; it ends exactly when the winner (before the
    network trains on the scan) differs from the one where it began, or at the stall limit."""
    e = Explorer(tmaze, small(steps=3000, walk="tf"))
    seen: list[int | None] = []
    real = e._winner
    e._winner = lambda y: seen.append(real(y)) or seen[-1]  # record every winner asked
    taken: list[int] = []
    step = e.world.step
    e.world.step = lambda v: (
        taken.append(int(np.flatnonzero((e.action_vel == v[0]).all(1))[0])) or step(v)
    )
    macros: list[list[int]] = [[]]
    stalls = 0
    unit: int | None = None  # the winner where the macro in progress began
    while not e.done():
        fresh, k = e.macro.action < 0, len(seen)
        e.advance(1)
        unit = seen[k] if fresh else unit
        j = seen[-1]
        stalls = stalls + 1 if e.world.stall[0] else 0
        macros[-1].append(taken[-1])
        ended = e.macro.action < 0
        changed = unit is not None and j is not None and j != unit
        assert ended == (changed or stalls >= TFParams().stall_limit), (len(taken), unit, j)
        if ended:
            macros.append([])
            stalls = 0
    assert all(len(set(m)) == 1 for m in macros if m)  # one action per macro
    lengths = [len(m) for m in macros if m]
    assert len(lengths) > 5 and max(lengths) > 10  # long straight runs, unlike A0
    assert len({m[0] for m in macros if m}) == 4  # every action starts some macro


def test_the_tf_walk_is_the_same_however_it_is_cut_and_resumed(tmaze):
    cfg = small(steps=2500, walk="tf")
    whole = Explorer(tmaze, cfg).run()
    cut = Explorer(tmaze, cfg)
    for n in (1, 1, 37, 500, 3, 700):
        cut.advance(n)
    arrays, doc = cut.state()
    resumed = Explorer(tmaze, cfg)
    resumed.restore(arrays, json.loads(json.dumps(doc)), cut.gng.copy())
    assert resumed.macro == cut.macro
    r = resumed.run()
    assert np.array_equal(r.gng.weights_of_alive, whole.gng.weights_of_alive)
    assert np.array_equal(r.trail, whole.trail)
    assert r.summary()["walk"] == "tf"
    a0 = explore(tmaze, small(steps=2500))
    assert not np.array_equal(a0.trail, whole.trail)


def test_history_trail_and_summary(tmaze):
    r = explore(tmaze, small())
    assert set(r.history) == HISTORY_KEYS
    assert r.history["step"] == [2000, 4000, 6000]
    assert r.history["units"][-1] == r.gng.n_units and r.history["edges"][-1] == r.gng.n_edges
    assert all(q > 0 for q in r.history["quantisation_error"])
    # Growth can fire at steps 2000 and 4000 and 6000 only (lambda = 2000).
    assert r.gng.units_added <= 3 and r.gng.last_growth_step % 2000 == 0
    # The trail: the start pose, then one pose every 500 steps, all in free space.
    assert r.trail.shape == (1 + 6000 // 500, 3)
    assert np.allclose(r.trail[0, :2], (0.9, 5.0))
    s = r.summary()
    assert s["units"] == r.gng.n_units and s["steps"] == 6000
    assert 0 < s["visited_fraction"] <= 1 and s["coverage_error"] > 0
    assert s["sim_s"] > 0 and s["gng_s"] > 0 and s["wall_s"] >= s["sim_s"] + s["gng_s"]


def test_initial_units_are_the_first_two_scans(tmaze):
    r = explore(tmaze, small(steps=2, chunk=2))
    # Two steps trained on their own scans: both still near them (no growth at step 2).
    assert r.gng.n_units == 2 and r.gng.steps == 2


def test_auto_stop_without_growth_is_exact(tmaze):
    # A threshold no network reaches: no unit is ever added, so the clock expires at S.
    r = explore(tmaze, small(steps=20_000, stop_after=3_100, gng=GNGParams(error_threshold=10.0)))
    assert r.stopped_early and r.reason == STOP_NO_GROWTH
    assert r.steps == r.gng.steps == 3_100 and r.gng.units_added == 0
    assert r.history["step"][-1] == 3_100


def test_tiny_chunks_and_clocks_still_start_the_gng(tmaze):
    r = explore(tmaze, small(steps=50, chunk=1, history_every=7, stop_after=1))
    assert r.steps == 2 and r.reason == STOP_NO_GROWTH and r.gng.n_units == 2
    r = explore(tmaze, small(steps=50, chunk=1, history_every=7))
    assert r.steps == r.gng.steps == 50 and r.history["step"] == [7, 14, 21, 28, 35, 42, 49, 50]


def test_auto_stop_after_growth_counts_from_the_last_insertion(tmaze):
    cfg = small(steps=60_000, stop_after=2_500, gng=GNGParams(lambda_=500))
    r = explore(tmaze, cfg)
    # (Seed 1 grows 17 units, the last at step 8500, then pauses: the run ends at 11,000.)
    assert r.gng.units_added > 0 and r.stopped_early and r.reason == STOP_NO_GROWTH
    assert r.steps - r.gng.last_growth_step == 2_500 and r.steps < 60_000
    # Stopping changes nothing before the stop: the same walk without it agrees there.
    full = explore(tmaze, small(steps=r.steps, gng=GNGParams(lambda_=500)))
    assert np.array_equal(full.gng.weights_of_alive, r.gng.weights_of_alive)


def test_config_refuses_bad_values():
    for kw, word in [
        ({"steps": 0}, "steps"),
        ({"steps": 1}, "at least 2"),
        ({"seed": -1}, "seed"),
        ({"stop_after": 0}, "stop_after"),
        ({"start": "middle"}, "start"),
        ({"chunk": 0}, "chunk"),
        ({"walk": "levy"}, "walk"),
    ]:
        with pytest.raises(ValueError, match=word):
            ExploreConfig(**kw)


def test_visited_fraction_counts_bins_reachable_from_the_start(tmaze):
    start = np.array([[0.9, 5.0, 0.0]])
    one = visited_fraction(tmaze, start, 0.2)
    # The T-Maze's free space spans some 25-30 bins of 1 m; one pose visits one of them.
    assert 1 / 40 < one < 1 / 15
    # Two lines along the top corridor (1.6 m wide, y 4.2-5.8) enter its 2 x 10 bins, out of
    # 28 (the stem adds 2 x 4).
    xs = np.arange(0.5, 10.0, 0.25)
    top = np.concatenate([np.column_stack([xs, np.full_like(xs, y), 0 * xs]) for y in (4.6, 5.4)])
    assert visited_fraction(tmaze, top, 0.2) == pytest.approx(20 / 28)


# -- the prototype figure ------------------------------------------------------------------


def graph(edges: list[tuple[int, int]], n: int) -> HomeostaticGNG:
    rng = np.random.default_rng(0)
    return HomeostaticGNG.from_state(
        GNGParams(max_units=50),
        weights=rng.uniform(0.5, 8.0, (n, 180)),
        ids=np.arange(10, 10 + n),
        errors=np.zeros(n),
        edges=np.array([(a + 10, b + 10) for a, b in edges]),
        edge_ages=np.zeros(len(edges), dtype=np.int64),
    )


def test_prototype_rows_follow_the_topology_and_show_every_unit():
    # A path 0-1-2-3 plus a star around 4 (5, 6, 7) joined to 3; ids are index + 10.
    g = graph([(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (4, 6), (4, 7)], 8)
    rows = prototype_rows(g)
    assert rows[0][0] == 10  # breadth-first from the lowest id
    for row in rows:
        assert set(row[1:]) == set(g.neighbours(row[0]))  # a unit, then its neighbours
        w = g.weight(row[0])
        d = [np.sum((g.weight(v) - w) ** 2) for v in row[1:]]
        assert d == sorted(d)  # nearest first
    assert set().union(*map(set, rows)) == set(range(10, 18))
    # A row is kept only if it shows a unit not shown before.
    seen: set[int] = set()
    for row in rows:
        assert not seen.issuperset(row)
        seen.update(row)
    # Capped rows still show every unit somewhere.
    capped = prototype_rows(g, max_neighbours=1)
    assert all(len(r) <= 2 for r in capped)
    assert set().union(*map(set, capped)) == set(range(10, 18))


def test_plot_prototypes_writes_a_readable_png(tmp_path):
    g = graph([(i, i + 1) for i in range(29)] + [(0, 29)], 30)
    out = plot_prototypes(g, tmp_path / "p.png", title="ring of 30")
    with Image.open(out) as im:
        w, h = im.size
    assert w > 600 and h > 600


# -- the command line ---------------------------------------------------------------------


def test_soda_explore_writes_the_three_files(tmp_path):
    out = tmp_path / "run"
    proc = soda("explore", "--map", "tmaze", "--steps", "3000", "--seed", "4", "--out", str(out))
    assert "3,000 steps" in proc.stdout and "units" in proc.stdout
    doc = json.loads((out / "explore.json").read_text())
    assert EXPLORE_KEYS <= set(doc)
    assert doc["steps"] == 3000 and doc["seed"] == 4 and doc["reason"] == "steps"
    assert doc["map"]["name"] == "tmaze" and doc["params"]["lambda_"] == 2000
    assert set(doc["history"]) == HISTORY_KEYS
    assert doc["history"]["step"][-1] == 3000
    assert len(doc["trail"]) == 1 + 3000 // 500
    gng = HomeostaticGNG.load(out / "gng.npz")
    assert gng.steps == 3000 and gng.n_units == doc["units"]
    meta = json.loads((out / "gng.json").read_text())
    prov = meta["provenance"]
    assert prov["map"]["name"] == "tmaze" and prov["seed"] == 4 and prov["steps"] == 3000
    assert prov["code_version"] and prov["source_digest"]
    with Image.open(out / "prototypes.png") as im:
        assert im.size[0] > 600
    assert (out / "walk.png").stat().st_size > 10_000
    # Same seed, same network (through the console script too).
    again = tmp_path / "again"
    soda(
        "explore",
        "--map",
        "tmaze",
        "--steps",
        "3000",
        "--seed",
        "4",
        "--out",
        str(again),
        "--no-figure",
    )
    g2 = HomeostaticGNG.load(again / "gng")
    assert np.array_equal(g2.weights_of_alive, gng.weights_of_alive)
    assert not (again / "prototypes.png").exists()


def test_soda_explore_reports_the_automatic_stop(tmp_path):
    # lambda = 2000: no insertion can happen before step 2000, so the clock expires at 700.
    out = tmp_path / "stop"
    proc = soda(
        "explore", "--steps", "5000", "--stop-after", "700", "--out", str(out), "--no-figure"
    )
    assert "stopped early" in proc.stdout and "700" in proc.stdout
    doc = json.loads((out / "explore.json").read_text())
    assert doc["stopped_early"] is True and doc["reason"] == "no_growth"
    assert doc["steps"] == 700 and doc["steps_requested"] == 5000 and doc["stop_after"] == 700


def test_soda_explore_runs_in_parallel(tmp_path):
    out = tmp_path / "many"
    proc = soda(
        "explore",
        "--steps",
        "2500",
        "--seed",
        "10",
        "--runs",
        "2",
        "--workers",
        "2",
        "--out",
        str(out),
        "--no-figure",
    )
    assert "2 runs" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 2 and summary["seeds"] == [10, 11] and summary["workers"] == 2
    units = []
    for k, seed in enumerate((10, 11)):
        doc = json.loads((out / f"run-{k:02d}" / "explore.json").read_text())
        assert doc["seed"] == seed and doc["steps"] == 2500
        units.append(doc["units"])
    u = summary["units"]
    assert u["per_run"] == units and u["min"] == min(units) and u["max"] == max(units)
    assert u["mean"] == pytest.approx(np.mean(units))
    assert u["std"] == pytest.approx(np.std(units, ddof=1))


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--steps", "0"], "positive integer"),
        (["--steps", "many"], "positive integer"),
        (["--seed", "-3"], "non-negative integer"),
        (["--workers", "0"], "positive integer"),
        (["--map", "no-such-map"], "unknown map 'no-such-map'"),
        (["--steps", "1"], "at least 2"),
    ],
)
def test_soda_explore_bad_arguments_give_one_line(tmp_path, args, words):
    err = soda("explore", "--out", str(tmp_path / "x"), *args, ok=False)
    assert err.returncode == 2 and words in err.stderr
    assert "Traceback" not in err.stderr
    assert sum("error:" in line for line in err.stderr.splitlines()) == 1


def test_soda_explore_on_the_real_aces_floor(tmp_path):
    path = shared_maps_dir() / "aces.pgm"
    opts = next(m[1] for m in REAL_MAPS if m[0] == "aces.pgm")
    assert opts == {"resolution": 0.05, "unknown_as_wall": True, "close_gaps_m": 0.1}
    out = tmp_path / "aces"
    soda(
        "explore",
        "--map",
        str(path),
        "--resolution",
        "0.05",
        "--unknown-as-wall",
        "--close-gaps",
        "0.1",
        "--steps",
        "2500",
        "--out",
        str(out),
    )
    doc = json.loads((out / "explore.json").read_text())
    assert doc["map"]["name"] == "aces" and doc["steps"] == 2500
    assert doc["map"]["load_options"]["unknown_as_wall"] is True
    assert doc["units"] >= 2 and (out / "prototypes.png").exists()
