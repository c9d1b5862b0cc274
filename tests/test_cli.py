"""Smoke runs of every ``soda`` command at tiny scale, through the installed console script."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from realmaps import shared_maps_dir

SODA = Path(sys.executable).parent / "soda"


def soda(*args: str, ok: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(SODA), *args], capture_output=True, text=True, timeout=300)
    if ok:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_help_lists_every_experiment():
    line = " ".join(soda("--help").stdout.split())  # argparse wraps the help text
    for which in ("tf", "hc", "tmaze", "ablation", "aces", "a2"):
        assert f"{which} (" in line, line


def test_compile_fills_the_cache_with_every_part():
    """``soda compile`` (``.ci/setup`` ran it, so the cache is warm and this takes seconds):
    both parts run, and the cache it names holds the simulator's, the A0 and the options
    kernels (numba's index files, one per source file)."""
    out = soda("compile", "--workers", "2").stdout
    assert "simulator, exploration and A0" in out and "options (TF, HC, A1)" in out, out
    cache = Path(out.split("compiled into ", 1)[1].split(" in ", 1)[0])
    names = {p.name.split(".", 1)[0] for p in cache.rglob("*.nbi")}
    assert {"world", "nav_kernels", "gng", "options", "batch"} <= names, sorted(names)
    assert soda("compile", "--workers", "0", ok=False).returncode == 2


def test_maps_list_names_the_builtin_maps():
    out = soda("maps", "list").stdout
    assert "tmaze" in out and "aces4" in out and "10 x 6" in out
    doc = json.loads(soda("maps", "list", "--json").stdout)
    by_name = {m["name"]: m for m in doc["maps"]}
    assert by_name["tmaze"]["resolution_m"] == 0.05
    assert by_name["aces4"]["width_m"] == pytest.approx(40.0)


def test_a_lab_user_map_works_by_name(tmp_path):
    """A map saved in the lab's data folder is listed and usable by name (SODA_DATA)."""
    import os

    from soda.sim.mapio import load_map, save_ros

    save_ros(load_map("tmaze"), tmp_path / "maps" / "my_maze.yaml")
    env = {**os.environ, "SODA_DATA": str(tmp_path)}

    def run(*a):
        return subprocess.run([str(SODA), *a], capture_output=True, text=True, env=env, timeout=300)

    listed = json.loads(run("maps", "list", "--json").stdout)["maps"]
    assert {"name": "my_maze", "builtin": False}.items() <= next(
        m for m in listed if m["name"] == "my_maze"
    ).items()
    walk = run("explore", "--map", "my_maze", "--steps", "2000", "--out", str(tmp_path / "ex"))
    assert walk.returncode == 0, walk.stderr
    gone = run("maps", "scan", "their_maze", "--pose", "1,1,0")
    assert gone.returncode != 0 and "not a user map" in gone.stderr


def test_maps_render_writes_a_png(tmp_path):
    out = tmp_path / "tmaze.png"
    soda("maps", "render", "tmaze", "--out", str(out))
    with Image.open(out) as im:
        assert im.size[0] > 300 and im.size[1] > 200


def test_maps_scan_json_matches_geometry():
    # T-Maze top-left start facing east: the end wall behind, side walls 0.8 m away.
    doc = json.loads(
        soda("maps", "scan", "tmaze", "--pose", "0.9,5.0,0", "--noise", "off", "--json").stdout
    )
    assert set(doc) == {"ranges", "pose", "free"}
    assert len(doc["ranges"]) == 180 and doc["free"] is True
    assert doc["ranges"][0] == pytest.approx(0.8) and doc["ranges"][179] == pytest.approx(0.8)
    assert doc["pose"] == [0.9, 5.0, 0.0]
    inside = json.loads(soda("maps", "scan", "tmaze", "--pose", "0.05,5,90", "--json").stdout)
    assert inside["free"] is False


def test_maps_scan_with_noise_is_millimetric_and_seeded():
    a = json.loads(
        soda("maps", "scan", "tmaze", "--pose", "5,5,-90", "--seed", "3", "--json").stdout
    )["ranges"]
    b = json.loads(
        soda("maps", "scan", "tmaze", "--pose", "5,5,-90", "--seed", "3", "--json").stdout
    )["ranges"]
    assert a == b
    assert all(abs(r * 1000 - round(r * 1000)) < 1e-6 for r in a)


def test_maps_scan_bare_image_needs_resolution(tmp_path):
    pixels = np.full((40, 60), 254, dtype=np.uint8)
    pixels[:2], pixels[-2:], pixels[:, :2], pixels[:, -2:] = 0, 0, 0, 0
    Image.fromarray(pixels).save(tmp_path / "room.pgm")
    err = soda("maps", "scan", str(tmp_path / "room.pgm"), "--pose", "1,1,0", "--json", ok=False)
    assert err.returncode == 2 and "resolution" in err.stderr
    doc = json.loads(
        soda(
            "maps",
            "scan",
            str(tmp_path / "room.pgm"),
            "--resolution",
            "0.1",
            "--pose",
            "1.0,1.0,90",
            "--noise",
            "off",
            "--json",
        ).stdout
    )
    # Origin is the lower-left corner; walls 2 cells thick: free x in [0.2, 5.8], y in [0.2, 3.8].
    # Facing north from (1, 1): east wall on the right, west wall on the left, north ahead.
    assert doc["ranges"][0] == pytest.approx(4.8) and doc["ranges"][179] == pytest.approx(0.8)
    assert doc["ranges"][89] == pytest.approx(2.8, abs=1e-3)


def test_maps_scan_stage_world():
    world = shared_maps_dir() / "autolab.world"
    doc = json.loads(soda("maps", "scan", str(world), "--pose", "0,0,0", "--json").stdout)
    assert len(doc["ranges"]) == 180 and all(0 <= r <= 8 for r in doc["ranges"])


def test_bad_input_is_one_clear_line():
    err = soda("maps", "scan", "no-such-map", "--pose", "1,1,0", ok=False)
    assert err.returncode == 2 and "unknown map 'no-such-map'" in err.stderr
    assert "Traceback" not in err.stderr
    err = soda("maps", "scan", "tmaze", "--pose", "1,x,0", ok=False)
    assert err.returncode == 2 and "X,Y,THETA_DEG" in err.stderr
    err = soda("bench", "sim", "--batch", "0", ok=False)
    assert err.returncode == 2 and "positive integer" in err.stderr


def test_bench_sim_json_keys():
    doc = json.loads(soda("bench", "sim", "--steps", "2000", "--repeats", "1", "--json").stdout)
    for key in ("steps_per_s", "baseline_steps_per_s", "reference_steps_per_s", "peer_steps_per_s"):
        assert key in doc
    assert doc["steps_per_s"] > doc["reference_steps_per_s"] > 0
    assert doc["baseline_steps_per_s"] > doc["reference_steps_per_s"]
    assert doc["scan_kernel"] == "segments"
    assert doc["peer_steps_per_s"] is None


def test_bench_sim_with_irsim_peer_and_batch():
    pytest.importorskip("irsim")
    doc = json.loads(
        soda(
            "bench",
            "sim",
            "--map",
            "aces4",
            "--batch",
            "8",
            "--steps",
            "2000",
            "--repeats",
            "1",
            "--peer",
            "irsim",
            "--json",
        ).stdout
    )
    assert doc["batch"] == 8 and doc["peer"] == "irsim"
    assert doc["peer_steps_per_s"] > 0 and math.isfinite(doc["ratio_vs_peer"])


def test_demo_draws_a_random_walk(tmp_path):
    out = tmp_path / "demo.png"
    proc = soda("demo", "--steps", "500", "--out", str(out))
    assert "500 steps" in proc.stdout and out.stat().st_size > 10_000


def test_bench_agent_with_built_units_and_lockstep_agents():
    doc = json.loads(
        soda(
            "bench",
            "agent",
            "--kind",
            "A0",
            "--units",
            "12",
            "--agents",
            "3",
            "--steps",
            "1000",
            "--json",
        ).stdout
    )
    assert doc["units"] == 12 and doc["agents"] == 3 and doc["gng"].startswith("built")
    assert doc["path"] == "compiled, lockstep"
    assert doc["steps_per_s"] > 0 and doc["sim_steps_per_s"] > 0
    assert doc["steps"] >= 1000 and doc["episodes"] % 3 == 0
    err = soda("bench", "agent", "--units", "1", ok=False)
    assert err.returncode != 0 and "units must be at least 2" in err.stderr


def test_bench_agent_with_a_saved_gng(tmp_path):
    soda("explore", "--steps", "3000", "--no-figure", "--out", str(tmp_path / "ex"))
    saved = str(tmp_path / "ex" / "gng.npz")
    units = json.loads((tmp_path / "ex" / "gng.json").read_text())
    argv = ("bench", "agent", "--kind", "TF", "--gng", saved, "--steps", "500", "--json")
    doc = json.loads(soda(*argv).stdout)
    assert doc["gng"] == f"loaded: {saved}" and doc["path"] == "compiled"
    assert doc["units"] == units["n_units"] and doc["steps_per_s"] > 0
    both = soda("bench", "agent", "--gng", saved, "--units", "12", ok=False)
    assert both.returncode != 0 and "either units" in both.stderr
    gone = soda("bench", "agent", "--gng", str(tmp_path / "none.npz"), ok=False)
    assert gone.returncode != 0 and "file not found" in gone.stderr
    from soda.learn.gng import HomeostaticGNG

    other = HomeostaticGNG(10, seed=0)  # another robot's 10-beam scans
    other.train(np.random.default_rng(0).uniform(0.0, 1.0, (3000, 10)))
    other.save(tmp_path / "other")
    bad = soda("bench", "agent", "--gng", str(tmp_path / "other.npz"), ok=False)
    assert bad.returncode != 0 and "10 components but the laser gives 180" in bad.stderr
