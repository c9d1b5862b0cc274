"""The lab's ``options`` and ``experiment`` run kinds: API (real spawned workers) and the
options run's stepping and checkpoints (in process).

Small sizes throughout (a GNG of a few thousand steps, a handful of episodes, the
experiments' hidden ``tiny`` scale), so the module takes well under a minute.
"""

from __future__ import annotations

import importlib
import json
import math
import shutil
import threading
import time

import pytest
from fastapi.testclient import TestClient
from soda_lab.app import create_app
from soda_lab.params import EXPERIMENT_MAPS, EXPERIMENTS, OptionsParams
from soda_lab.runs.worker import OptionsRun, latest_checkpoint, write_checkpoint

from soda.sim.mapio import load_map

STEP_M = 0.025  # one A0 drive step (0.25 m/s x 0.1 s)


class FakeScene:
    """Records the snapshots the app's scene feeder hands to a scene."""

    def __init__(self) -> None:
        self.snapshots: list[dict] = []
        self.on_control = None
        self._lock = threading.Lock()

    def set_map(self, grid) -> None:
        pass

    def update(self, snapshot: dict) -> None:
        with self._lock:
            self.snapshots.append(snapshot)

    def set_prototypes(self, weights, ids, run_id=None) -> None:
        pass

    places_run: str | None = None
    places: list[dict | None]

    def set_places(self, answer: dict | None) -> None:
        with self._lock:
            self.places = [*getattr(self, "places", []), answer]
            self.places_run = None if answer is None else answer["run_id"]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def wait_for(client, run_id: str, pred, timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        row = client.get(f"/api/runs/{run_id}").json()
        client.pids.update(client.manager.live_pids())
        if pred(row):
            return row
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting; last row {row}")
        time.sleep(0.05)


def create(client, **body) -> str:
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def ended(row: dict) -> bool:
    return row["status"] in ("finished", "failed", "stopped", "interrupted")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    yield from live_lab(tmp_path_factory, "lab-kinds")


def live_lab(tmp_path_factory, name: str):
    """A lab app (fake scene, 0.5 s checkpoints, 2 workers) as a TestClient; after it, no
    worker process may outlive the app."""
    data = tmp_path_factory.mktemp(name)
    scene = FakeScene()
    app = create_app(data, scene=scene, checkpoint_every_s=0.5, max_concurrent=2)
    pids: set[int] = set()
    with TestClient(app) as client:
        client.data = data  # type: ignore[attr-defined]
        client.scene = scene  # type: ignore[attr-defined]
        client.pids = pids  # type: ignore[attr-defined]
        client.manager = app.state.manager  # type: ignore[attr-defined]
        yield client
        pids.update(app.state.manager.live_pids())
    assert app.state.manager.live_pids() == []
    for pid in pids:
        assert not _alive(pid), f"worker {pid} outlived the app"


def _artifacts(lab, run_id: str) -> set[str]:
    return {a["name"] for a in lab.get(f"/api/runs/{run_id}/artifacts").json()["artifacts"]}


def _snapshots(lab, run_id: str) -> list[dict]:
    with lab.scene._lock:
        return [s for s in lab.scene.snapshots if s["run_id"] == run_id]


# -- kinds and validation (no worker) ---------------------------------------------------------


def test_kinds_list_options_and_experiment_with_thesis_defaults(lab):
    kinds = {k["kind"]: k for k in lab.get("/api/kinds").json()["kinds"]}
    assert {"explore", "walk", "options", "experiment"} <= set(kinds)
    d = kinds["options"]["defaults"]
    assert d["episodes"] == 2000 and d["gng_steps"] == 500_000 and d["gng_run"] is None
    assert d["option"] == "tf" and d["action"] == 0 and d["tf_top_n"] == 3 and d["hc_top_n"] == 4
    e = kinds["experiment"]
    assert e["defaults"] == {"which": "tf", "scale": "quick", "workers": 1}
    assert {"tf", "hc"} <= set(e["params_schema"]["properties"]["which"]["enum"])
    assert set(e["params_schema"]["properties"]["which"]["enum"]) == set(EXPERIMENTS)


def test_experiment_maps_agree_with_the_experiments():
    from soda.experiments import e5_1_trajectory_following as e51
    from soda.experiments import e5_2_hill_climbing as e52

    assert EXPERIMENT_MAPS["tf"] == e51.SCALES["quick"].map_name
    assert EXPERIMENT_MAPS["hc"] == e52.SCALES["quick"].map_name
    for which in set(EXPERIMENTS) - {"tf", "hc", "a2"}:  # the navigation experiments, if installed
        mod = importlib.import_module(
            {
                "tmaze": "soda.experiments.e6_1_tmaze",
                "ablation": "soda.experiments.e6_2_ablation",
                "aces": "soda.experiments.e6_3_aces",
            }[which]
        )
        assert EXPERIMENT_MAPS[which] == mod.SCALES["quick"].map_name, which
    if "a2" in EXPERIMENTS:  # its scales are per map; the lab runs it on --map's default
        from soda.cli import build_parser
        from soda.experiments import a2_places

        default = build_parser().parse_args(["experiment", "a2", "--out", "x"]).map
        assert EXPERIMENT_MAPS["a2"] == default
        assert a2_places.SCALES[default]["quick"].phase1.map_name == default


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        (
            {"kind": "options", "params": {"gng_run": "0123456789ab"}},
            ["body", "params", "gng_run"],
            "no run with id '0123456789ab'",
        ),
        (
            {"kind": "options", "params": {"gng_run": "../x"}},
            ["body", "params", "gng_run"],
            "must be a run id: 12 hex digits",
        ),
        (
            {"kind": "options", "params": {"start": "nowhere"}},
            ["body", "params", "start"],
            "no start 'nowhere' (its starts: bottom, junction, top_left",
        ),
        ({"kind": "options", "params": {"option": "xx"}}, ["body", "params", "option"], "'a1'"),
        (
            {"kind": "options", "params": {"episodes": 0}},
            ["body", "params", "episodes"],
            "greater than or equal to 1",
        ),
        (
            {"kind": "options", "params": {"action": 4}},
            ["body", "params", "action"],
            "less than or equal to 3",
        ),
        (
            {"kind": "experiment", "params": {"which": "zz"}},
            ["body", "params", "which"],
            "Input should be 'tf', 'hc'",
        ),
        (
            {"kind": "experiment", "params": {"scale": "huge"}},
            ["body", "params", "scale"],
            "'full'",
        ),
        (
            {"kind": "experiment", "map": "aces4", "params": {"which": "tf"}},
            ["body", "map"],
            "runs on map 'tmaze'",
        ),
        ({"kind": "experiment", "paused": True}, ["body", "paused"], "cannot start paused"),
        ({"kind": "experiment", "speed": "x1"}, ["body", "speed"], "as fast as it can"),
    ],
)
def test_create_bad_params(lab, body, field, words):
    n = len(lab.get("/api/runs").json()["runs"])
    r = lab.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    doc = r.json()
    assert doc["detail"][0]["loc"] == field, doc
    assert words in doc["message"], doc["message"]
    assert ".".join(field[1:]) in doc["message"]
    assert len(lab.get("/api/runs").json()["runs"]) == n  # nothing half-created


# -- an options run: GNG phase, single steps, option trajectories, artifacts -----------------


def test_options_run_explores_then_trains_a1(lab):
    run_id = create(
        lab,
        kind="options",
        seed=2,
        paused=True,
        params={"gng_steps": 4000, "episodes": 300, "option": "a1", "start": "top_left"},
    )
    row = wait_for(lab, run_id, lambda r: r["status"] == "paused")
    assert row["progress"]["phase"] == "gng" and row["progress"]["steps"] == 0
    for k in (1, 2):  # single steps of the exploration
        p = lab.post(f"/api/runs/{run_id}/step").json()["progress"]
        assert p["steps"] == k and p["phase"] == "gng"
    # A run that is not finished lends no GNG.
    r = lab.post("/api/runs", json={"kind": "options", "params": {"gng_run": run_id}})
    assert r.status_code == 422 and "is paused" in r.json()["message"]

    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    wait_for(lab, run_id, lambda r: r["progress"].get("phase") == "options", timeout=60)
    p = lab.post(f"/api/runs/{run_id}/pause").json()["progress"]
    steps = p["steps"]
    assert p["phase"] == "options" and p["units"] >= 2 and p["episodes_total"] == 300
    assert p["episodes"] < 300
    time.sleep(0.3)
    assert lab.get(f"/api/runs/{run_id}").json()["progress"]["steps"] == steps

    # Single primitive steps inside the option: steps + 1 each, and the snapshot (sent after
    # every step) shows the robot at most about one step further on.
    def stepped_to(k: int) -> dict:
        r = lab.post(f"/api/runs/{run_id}/step")
        assert r.status_code == 200 and r.json()["progress"]["steps"] == steps + k
        deadline = time.monotonic() + 20  # generous: CI shares two cores with other tests
        while _snapshots(lab, run_id)[-1]["steps"] != steps + k and time.monotonic() < deadline:
            time.sleep(0.05)
        snap = _snapshots(lab, run_id)[-1]
        assert snap["steps"] == steps + k
        return snap

    k = 1
    before = stepped_to(k)
    for _ in range(5):  # compare two steps of one episode (a new one starts at the start)
        k += 1
        after = stepped_to(k)
        if after["episodes"] == before["episodes"]:
            break
        before = after
    d = math.hypot(after["pose"][0] - before["pose"][0], after["pose"][1] - before["pose"][1])
    assert d <= 4 * STEP_M, (before["pose"], after["pose"])
    opt = after["option"]
    assert opt["kind"] in ("TF", "HC") and len(opt["poses"]) >= 2
    assert opt["poses"][-1] == pytest.approx(after["pose"][:2])
    assert after["winner"] == after["top_n"][0] and after["gng"]["units"] >= 2

    assert lab.post(f"/api/runs/{run_id}/speed", json={"speed": "max"}).status_code == 200
    assert lab.post(f"/api/runs/{run_id}/resume").status_code == 200
    row = wait_for(lab, run_id, ended, timeout=60)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert p["episodes"] == 300 and p["steps"] == p["gng_steps"] + p["option_steps"]

    m = lab.get(f"/api/runs/{run_id}/metrics").json()
    for key in ("episode_steps", "pseudo_return", "final_activation", "cause", "tf_steps"):
        assert m["series"][key]["episode"] == list(range(1, 301)), key
    assert "k_markov" in m["definitions"]["cause"]
    assert "units" in m["series"]  # the exploration's records
    names = _artifacts(lab, run_id)
    assert {"gng.npz", "gng.json", "explore.json", "options.json", "episodes.csv"} <= names
    assert {"qtables.zip", "options.png", "metrics.csv"} <= names
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/options.json").content)
    assert summary["status"] == "finished" and summary["episodes"] == 300
    assert any(k.startswith("tf_a0_f") for k in summary["options"])
    assert any(k.startswith("hc_f") for k in summary["options"])
    png = lab.get(f"/api/runs/{run_id}/artifacts/options.png")
    assert png.headers["content-type"] == "image/png"
    assert png.headers["content-disposition"].startswith("inline")

    # The scene saw option trajectories of both kinds, HC end points and the curves.
    snaps = [s for s in _snapshots(lab, run_id) if s["option"] is not None]
    assert snaps and {s["option"]["kind"] for s in snaps} <= {"TF", "HC"}
    last = snaps[-1]
    k = last["episodes"]
    assert 1 <= k <= 300 and len(last["dstates"]) == k  # one HC end point per episode
    assert last["curves"]["x"] == list(range(1, k + 1))
    assert len(last["curves"]["episode_length"]) == len(last["curves"]["reward"]) == k


def test_options_run_on_a_finished_explore_run(lab):
    explore = create(lab, kind="explore", seed=4, params={"steps": 4000, "figures": False})
    assert wait_for(lab, explore, ended)["status"] == "finished"
    run_id = create(
        lab,
        kind="options",
        seed=4,
        params={"gng_run": explore, "episodes": 4, "option": "tf", "figures": False},
    )
    row = wait_for(lab, run_id, ended, timeout=60)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert p["episodes"] == 4 and p["phase"] == "options" and p["gng_steps"] == 4000
    assert p["steps"] == p["option_steps"] > 0
    assert {"gng.npz", "options.json", "qtables.zip"} <= _artifacts(lab, run_id)
    assert "explore.json" not in _artifacts(lab, run_id)  # no exploration of its own
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/options.json").content)
    assert summary["gng_run"] == explore
    assert list(summary["options"]) and all(k.startswith("tf_a0_") for k in summary["options"])
    # Another map than the GNG's is refused.
    r = lab.post(
        "/api/runs", json={"kind": "options", "map": "aces4", "params": {"gng_run": explore}}
    )
    assert r.status_code == 422 and "trained its GNG on map 'tmaze'" in r.json()["message"]


# -- experiment runs ---------------------------------------------------------------------------


def test_experiment_run_finishes_with_results(lab):
    run_id = create(lab, kind="experiment", seed=0, params={"which": "tf", "scale": "tiny"})
    row = lab.get(f"/api/runs/{run_id}").json()
    assert row["map"] == "tmaze" and row["speed"] == "max"
    for cmd in ("pause", "step"):
        r = lab.post(f"/api/runs/{run_id}/{cmd}")
        assert r.status_code == 409 and "experiment run cannot" in r.json()["detail"], cmd
    r = lab.post(f"/api/runs/{run_id}/speed", json={"speed": "x1"})
    assert r.status_code == 409 and "cannot change speed" in r.json()["detail"]
    row = wait_for(lab, run_id, ended, timeout=120)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert p["episodes"] == p["episodes_total"] > 0 and p["phase"] == "done"
    names = _artifacts(lab, run_id)
    assert {"results.json", "experiment.json", "gng.npz", "metrics.csv"} <= names
    assert {"fig5_1_endpoints.png", "fig5_2_lengths.png"} <= names
    res = lab.get(f"/api/runs/{run_id}/artifacts/results.json")
    assert res.headers["content-disposition"].startswith("inline")
    doc = json.loads(res.content)
    assert doc["scale"] == "tiny" and doc["seed"] == 0 and set(doc["figures"]) <= names
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/experiment.json").content)
    assert summary["status"] == "finished" and summary["which"] == "tf"
    m = lab.get(f"/api/runs/{run_id}/metrics").json()["series"]
    assert m["episodes_done"]["value"][-1] == p["episodes"]
    assert lab.post(f"/api/runs/{run_id}/pause").status_code == 409


def test_experiment_run_stop_ends_it(lab):
    run_id = create(lab, kind="experiment", seed=1, params={"which": "hc", "scale": "quick"})
    wait_for(lab, run_id, lambda r: r["status"] == "running" and r["progress"].get("steps", 0) > 0)
    pid = lab.get(f"/api/runs/{run_id}").json()["pid"]
    t0 = time.monotonic()
    r = lab.post(f"/api/runs/{run_id}/stop")
    assert r.status_code == 200 and r.json()["status"] == "stopped"
    assert time.monotonic() - t0 < 8
    deadline = time.monotonic() + 5
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)
    summary = json.loads(lab.get(f"/api/runs/{run_id}/artifacts/experiment.json").content)
    assert summary["status"] == "stopped" and summary["which"] == "hc"


# -- the options run in process: exact steps, bit-identical resume ------------------------------


def test_options_run_steps_exactly_and_resumes_bit_identically(tmp_path):
    grid = load_map("tmaze")
    params = OptionsParams(gng_steps=3000, episodes=5, option="a1", figures=False)

    def make(name: str) -> OptionsRun:
        return OptionsRun(name * 12, grid, 7, params, tmp_path / (name * 12))

    a = make("a")
    while not a.done():
        a.step_chunk(400)
    a.finish("finished")

    b = make("b")
    while b.phase == "gng":
        b.step_chunk(500)
    b.step_chunk(250)
    for _ in range(4):  # single primitive steps in the middle of an option
        s0, e0 = b.steps, b.episodes
        b.step_chunk(1)
        assert b.steps == s0 + 1 and b.episodes - e0 in (0, 1)
    assert b.checkpoint_step() <= b.steps
    write_checkpoint(b)
    b.close()
    folder, step = latest_checkpoint(tmp_path / "bbbbbbbbbbbb")
    assert step == b.checkpoint_step()
    c = make("b")
    c.restore(folder)
    assert c.steps == step and c.phase == "options"
    while not c.done():
        c.step_chunk(333)
    c.finish("finished")

    def key(run: OptionsRun) -> list[tuple]:
        return [(r["steps"], r["pseudo_return"], r["cause"], r["end_x"]) for r in run._records]

    assert key(a) == key(c) and a.steps == c.steps
    qa = json.loads((tmp_path / "aaaaaaaaaaaa" / "options.json").read_text())["options"]
    qc = json.loads((tmp_path / "bbbbbbbbbbbb" / "options.json").read_text())["options"]
    assert qa == qc
    shutil.rmtree(tmp_path, ignore_errors=True)
