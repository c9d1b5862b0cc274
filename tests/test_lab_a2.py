"""The lab's ``a2`` run kind (Sec. 7.2.2 over a finished A1 navigate run): API with real
spawned workers, its refusals, and, in process, bit-identical resume and agreement with the
library's ``A2Agent``. Tiny sizes: a 3000-step GNG, 3 A1 episodes, 3 A2 episodes of 300 steps.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from soda_lab.params import A2RunParams
from soda_lab.runs.a2 import A2Run, a1_task
from soda_lab.runs.worker import latest_checkpoint, write_checkpoint
from test_lab_kinds import _artifacts, create, ended, live_lab, wait_for

from soda.learn.a2 import A2Agent, A2Params
from soda.learn.gng import HomeostaticGNG
from soda.learn.navigation import EpisodeTrace, NavigationAgent, StateCoding
from soda.learn.options import Percept
from soda.learn.places import build_abstraction, policy_traces
from soda.sim.mapio import load_map

TINY_NAV = {"episodes": 3, "max_steps": 300, "figures": False}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    yield from live_lab(tmp_path_factory, "lab-a2")


@pytest.fixture(scope="module")
def a1_run(lab) -> str:
    gng = create(lab, kind="explore", map="tmaze", seed=1, params={"steps": 3000, "figures": False})
    wait_for(lab, gng, ended)
    rid = create(
        lab,
        kind="navigate",
        map="tmaze",
        seed=2,
        params={"gng_run": gng, "condition": "A1", **TINY_NAV},
    )
    assert wait_for(lab, rid, ended, timeout=120)["status"] == "finished"
    lab.gng_run = gng  # type: ignore[attr-defined]
    return rid


def refused(lab, params: dict, field: str) -> None:
    """``POST /api/runs`` of an a2 run with these params is a 422 naming ``params.field``."""
    bad = lab.post("/api/runs", json={"kind": "a2", "map": "tmaze", "params": params})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "params", field]


def test_an_a2_run_learns_over_places_of_an_a1_run(lab, a1_run):
    rid = create(lab, kind="a2", map="tmaze", seed=3, params={"a1_run": a1_run, "episodes": 3})
    row = wait_for(lab, rid, ended, timeout=180)
    assert row["status"] == "finished", row
    p = row["progress"]
    assert p["episodes"] == 3 and p["phase"] == "a2" and p["gateways"] >= 1
    assert {"a2.json", "places.json", "episodes.csv", "a2.png"} <= _artifacts(lab, rid)
    doc = json.loads((lab.data / "runs" / rid / "a2.json").read_text())
    assert doc["a1_run"] == a1_run and doc["episodes"] == 3 and doc["gateways"]
    keys = set(lab.get(f"/api/runs/{rid}/metrics").json()["series"])
    assert {"episode_steps", "a2_actions", "a1_actions", "success"} <= keys


def test_the_demo_steps_a_learned_a2_policy_one_option_at_a_time(lab, a1_run):
    rid = create(lab, kind="a2", map="tmaze", seed=4, params={"a1_run": a1_run, "episodes": 2})
    assert wait_for(lab, rid, ended, timeout=180)["status"] == "finished"
    listed = {r["id"]: r for r in lab.get("/api/demo/runs").json()["runs"]}
    assert listed[rid]["condition"] == "A2"
    info = lab.get(f"/api/runs/{rid}/demo").json()
    assert info["policy"]["available"] and info["policy"]["condition"] == "A2"
    s = lab.post(f"/api/runs/{rid}/demo/policy/reset", json={}).json()
    assert s["condition"] == "A2" and s["episodes_learned"] == 2
    rows = []
    for _ in range(60):
        r = lab.post(f"/api/runs/{rid}/demo/policy/step", json={"session": s["session"]})
        assert r.status_code == 200, r.text
        row = r.json()
        rows.append(row)
        # each step says which gateway (or path end, or A1 action) and what it took
        assert row["label"].startswith(row["option"]) and "A1 action" in row["label"]
        assert row["a2"]["status"] in ("reached", "left", "cap", "goal", "budget", "done")
        assert row["steps"] >= row["a2"]["a1_actions"] >= 0
        if row["done"]:
            break
    assert rows[-1]["done"] and rows[-1]["total_steps"] == sum(r["steps"] for r in rows)
    places = lab.get(f"/api/runs/{rid}/demo/places").json()  # the run's own abstraction
    gates = {g["winner"] for g in places["gateways"]}
    assert gates == set(json.loads((lab.data / "runs" / rid / "a2.json").read_text())["gateways"])


def test_an_a2_run_builds_on_an_a1_oracle_run(lab, a1_run):
    """A navigate run over the oracle A1 (TF then the sampling climber): the demo steps its
    policy naming the climber, draws its places, and an a2 run's options act through it."""
    params = {"gng_run": lab.gng_run, "condition": "A1-oracle", **TINY_NAV}
    oracle = create(lab, kind="navigate", map="tmaze", seed=5, params=params)
    assert wait_for(lab, oracle, ended, timeout=120)["status"] == "finished"
    s = lab.post(f"/api/runs/{oracle}/demo/policy/reset", json={}).json()
    assert s["condition"] == "A1-oracle"
    climbs = []
    for _ in range(8):
        row = lab.post(f"/api/runs/{oracle}/demo/policy/step", json={"session": s["session"]})
        assert row.status_code == 200, row.text
        row = row.json()
        if row["hc"] is not None:
            climbs.append(row["hc"]["climber"])
            assert f"then the sampling climber on unit {row['hc']['unit']}" in row["label"]
        if row["done"]:
            break
    assert climbs and set(climbs) == {"sampling"}
    assert lab.get(f"/api/runs/{oracle}/demo/places").status_code == 200
    rid = create(lab, kind="a2", map="tmaze", seed=6, params={"a1_run": oracle, "episodes": 2})
    assert wait_for(lab, rid, ended, timeout=180)["status"] == "finished"
    doc = json.loads((lab.data / "runs" / rid / "a2.json").read_text())
    assert doc["a1_run"] == oracle and doc["a1_condition"] == "A1-oracle"
    assert (
        json.loads((lab.data / "runs" / a1_run / "navigate.json").read_text())["condition"] == "A1"
    )
    sess = lab.post(f"/api/runs/{rid}/demo/policy/reset", json={})
    assert sess.status_code == 200 and sess.json()["condition"] == "A2", sess.text
    assert sess.json()["a1_condition"] == "A1-oracle"
    step = lab.post(f"/api/runs/{rid}/demo/policy/step", json={"session": sess.json()["session"]})
    assert step.status_code == 200, step.text


def test_an_a2_run_on_moving_lengths_and_its_places_use_that_split(lab, a1_run):
    """``lengths: "moving"``: the run's abstraction (and the demo's overlay of it, and the
    policy the demo steps) splits on the steps in which the robot moved, the library's
    ``moving_lengths``."""
    params = {"a1_run": a1_run, "episodes": 1, "lengths": "moving", "figures": False}
    rid = create(lab, kind="a2", map="tmaze", seed=6, params=params)
    assert wait_for(lab, rid, ended, timeout=180)["status"] == "finished"
    doc = json.loads((lab.data / "runs" / rid / "a2_traces.json").read_text())
    traces = [EpisodeTrace.from_json(t) for t in doc["traces"]]
    want = build_abstraction(traces, doc["success"], moving_lengths=True).summary()
    assert "a2.png" not in _artifacts(lab, rid)  # figures: false
    kept = json.loads((lab.data / "runs" / rid / "places.json").read_text())
    assert kept["split"] == want["split"] and kept["split"]["lengths"] == "moving"
    shown = lab.get(f"/api/runs/{rid}/demo/places").json()
    assert shown["split"] == want["split"] and "moving steps" in shown["definition"]
    assert sorted(g["winner"] for g in shown["gateways"]) == sorted(
        g["winner"] for g in want["gateways"]
    )
    # the demo steps its policy over the same abstraction (its options are the run's)
    sess = lab.post(f"/api/runs/{rid}/demo/policy/reset", json={})
    assert sess.status_code == 200, sess.text
    step = lab.post(f"/api/runs/{rid}/demo/policy/step", json={"session": sess.json()["session"]})
    assert step.status_code == 200, step.text
    refused(lab, {**params, "lengths": "x"}, "lengths")


def test_an_a2_run_on_state_nodes_names_gateways_by_heading(lab, a1_run):
    """``nodes: "state"``: the run's distinctive states are (compass, winner), as the
    library's ``build_abstraction(coding=...)`` builds them from its kept traces; the demo's
    overlay and policy use them, and another name is refused."""
    params = {"a1_run": a1_run, "episodes": 1, "nodes": "state", "figures": False}
    rid = create(lab, kind="a2", map="tmaze", seed=8, params=params)
    assert wait_for(lab, rid, ended, timeout=180)["status"] == "finished"
    run = lab.data / "runs" / rid
    doc = json.loads((run / "a2_traces.json").read_text())
    grid = load_map("tmaze")
    coding = StateCoding.of(a1_task(grid, lab.data / "runs" / a1_run)[0], grid)
    traces = [EpisodeTrace.from_json(t) for t in doc["traces"]]
    want = json.loads(
        json.dumps(build_abstraction(traces, doc["success"], coding=coding).summary())
    )
    kept = json.loads((run / "places.json").read_text())
    assert kept["nodes"] == "state" and kept["gateways"] == want["gateways"]
    summary = json.loads((run / "a2.json").read_text())
    assert summary["nodes"] == "state"
    assert summary["gateways"] == [g["node"] for g in want["gateways"]]
    shown = lab.get(f"/api/runs/{rid}/demo/places").json()
    assert shown["nodes"] == "state" and shown["gateways"]
    for g in shown["gateways"]:
        assert len(g["node"]) == 2 and g["node"][1] == g["winner"] and " " in g["name"]
    sess = lab.post(f"/api/runs/{rid}/demo/policy/reset", json={}).json()
    step = lab.post(f"/api/runs/{rid}/demo/policy/step", json={"session": sess["session"]})
    assert step.status_code == 200, step.text
    target = step.json()["a2"]["target"]
    assert target == "goal" or isinstance(target, (int, list))
    refused(lab, {**params, "nodes": "unit"}, "nodes")


def test_the_live_scene_overlays_the_places_the_demo_draws(lab, a1_run):
    """``POST /api/scene/places`` hands the scene the demo's own answer (one builder), shows
    the run, and says what it drew; ``show: false`` removes it; a run without A1 actions
    is a 409 that says why, an unknown one a 404."""
    r = lab.post("/api/scene/places", json={"run_id": a1_run})
    assert r.status_code == 200, r.text
    demo = lab.get(f"/api/runs/{a1_run}/demo/places").json()
    assert lab.scene.places[-1] == demo
    body = r.json()
    assert body["places_run"] == a1_run and body["gateways"] == len(demo["gateways"]) >= 1
    assert (body["paths"], body["places"]) == (len(demo["paths"]), len(demo["places"]))
    scene = lab.get("/api/scene").json()
    assert scene["places_run"] == a1_run and scene["watched"] == a1_run
    off = lab.post("/api/scene/places", json={"run_id": a1_run, "show": False})
    assert off.status_code == 200 and off.json()["places_run"] is None
    assert lab.scene.places[-1] is None
    no = lab.post("/api/scene/places", json={"run_id": lab.gng_run})
    assert no.status_code == 409 and "A1" in no.json()["detail"], no.text
    assert lab.post("/api/scene/places", json={"run_id": "0123456789ab"}).status_code == 404
    assert lab.post("/api/scene/places", json={"run_id": "../x"}).status_code == 422


@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({}, "needs a1_run"),
        ({"a1_run": "0123456789ab"}, "no run with id"),
        ({"a1_run": "GNG"}, "A2 options run over A1 actions"),
    ],
)
def test_an_a2_run_refuses_what_is_not_a_finished_a1_run(lab, a1_run, params, words):
    if params.get("a1_run") == "GNG":
        params = {"a1_run": lab.gng_run}
    r = lab.post("/api/runs", json={"kind": "a2", "map": "tmaze", "params": params})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "params", "a1_run"] and words in d["msg"], d


def test_an_a2_run_resumes_bit_identically_and_is_the_librarys_agent(lab, a1_run, tmp_path):
    grid = load_map("tmaze")
    runs = lab.data / "runs"
    params = A2RunParams(a1_run=a1_run, episodes=3, figures=False)

    def make(name: str) -> A2Run:
        return A2Run(name * 12, grid, 5, params, runs / (name * 12))

    a = make("c")
    while not a.done():
        a.step_chunk(400)
    a.finish("finished")

    b = make("d")
    b.step_chunk(350)
    for _ in range(3):
        s0 = b.steps
        b.step_chunk(1)
        assert b.steps == s0 + 1
    write_checkpoint(b)
    b.close()
    folder, step = latest_checkpoint(runs / ("d" * 12))
    c = A2Run("d" * 12, grid, 5, params, runs / ("d" * 12))
    c.restore(folder)
    assert c.steps == step <= b.steps
    while not c.done():
        c.step_chunk(333)
    c.finish("finished")

    def key(run: A2Run) -> list[tuple]:
        return [(r["steps"], r["a2_actions"], r["reward"], r["success"]) for r in run._records]

    assert key(a) == key(c) and a.steps == c.steps

    # The library alone does the same: the A1 run's agent, its greedy episodes (the same
    # traces the run kept), the abstraction, then the A2 agent's episodes.
    d = runs / ("c" * 12)
    task, a1_seed = a1_task(grid, runs / a1_run)
    nav = NavigationAgent(grid, task, Percept(HomeostaticGNG.load(d / "gng")), "A1", a1_seed)
    nav.restore(runs / a1_run / "agent")
    traces, ok = policy_traces(nav, params.greedy_episodes)
    kept = json.loads((d / "a2_traces.json").read_text())
    assert [t.to_json() for t in traces] == kept["traces"] and ok == kept["success"]
    agent = A2Agent(nav, build_abstraction(traces, ok), 5)
    eps = [agent.run_episode() for _ in range(3)]
    assert [(e.steps, e.decisions, e.reward) for e in eps] == [
        (r["steps"], r["a2_actions"], r["reward"]) for r in a._records
    ]
    # and the saved agent reads back
    again = A2Agent(nav, build_abstraction(traces, ok), 5)
    again.restore(d / "agent")
    assert again.episodes == 3


def test_a_bootstrapped_a2_run_is_the_librarys_bootstrapped_agent(lab, a1_run):
    """``bootstrap: true``: the run seeds its A2 agent from its kept traces before learning,
    as ``A2Agent.bootstrap`` does for the library alone (same episodes, bit for bit); the
    form's boolean arrives as a boolean, a string is refused."""
    grid = load_map("tmaze")
    runs = lab.data / "runs"
    params = A2RunParams(a1_run=a1_run, episodes=2, figures=False, bootstrap=True)
    run = A2Run("e" * 12, grid, 7, params, runs / ("e" * 12))
    while not run.done():
        run.step_chunk(500)
    run.finish("finished")
    d = runs / ("e" * 12)
    task, a1_seed = a1_task(grid, runs / a1_run)
    nav = NavigationAgent(grid, task, Percept(HomeostaticGNG.load(d / "gng")), "A1", a1_seed)
    nav.restore(runs / a1_run / "agent")
    traces, ok = policy_traces(nav, params.greedy_episodes)  # moves the world's noise on
    kept = json.loads((d / "a2_traces.json").read_text())
    assert [t.to_json() for t in traces] == kept["traces"] and ok == kept["success"]
    agent = A2Agent(nav, build_abstraction(traces, ok), 7, A2Params(bootstrap=True))
    seeded = agent.bootstrap(traces, ok)
    assert seeded["option_samples"] > 0 and agent.clock == nav.clock > 0
    eps = [agent.run_episode() for _ in range(2)]
    assert [(e.steps, e.decisions, e.reward) for e in eps] == [
        (r["steps"], r["a2_actions"], r["reward"]) for r in run._records
    ]
    refused(lab, {"a1_run": a1_run, "bootstrap": "yes"}, "bootstrap")


def test_an_a2_run_with_options_over_a0_is_the_librarys_relearned_agent(lab, a1_run):
    """``a0_options``: the run records the primitive steps of its last
    ``a0_trace_episodes`` episodes over A1 (kept, one file each), re-learns the options over
    A0 from them and learns ``a0_episodes`` more, as the library alone does (same episodes,
    bit for bit); resumed from a checkpoint inside the recorded episodes and from one after
    the switch, it runs the same episodes again."""
    grid = load_map("tmaze")
    runs = lab.data / "runs"
    params = A2RunParams(
        a1_run=a1_run,
        episodes=3,
        a0_options=True,
        a0_trace_episodes=2,
        a0_episodes=2,
        figures=False,
    )

    def key(run: A2Run) -> list[tuple]:
        return [
            (r["steps"], r["a2_actions"], r["a1_actions"], r["reward"], r["options_over_a0"])
            for r in run._records
        ]

    a = A2Run("f" * 12, grid, 9, params, runs / ("f" * 12))
    while not a.done():
        a.step_chunk(400)
    a.finish("finished")
    assert [r["options_over_a0"] for r in a._records] == [False] * 3 + [True] * 2
    d = runs / ("f" * 12)
    assert sorted(p.name for p in (d / "a0_traces").iterdir()) == ["00002.json.gz", "00003.json.gz"]
    doc = json.loads((d / "a2.json").read_text())
    assert doc["options_over"] == "A0" and doc["episodes"] == 5
    assert doc["a0_options"]["episodes_over_a1"] == 3 and doc["a0_options"]["episodes_over_a0"] == 2
    assert doc["a0_options"]["a0_seed_samples"] > 0
    assert doc["last_100"]["mean_steps"] == pytest.approx(np.mean([r["steps"] for r in a._records]))

    # The library alone: the kept traces, the abstraction, three episodes over A1 (the last
    # two recording primitive steps), the switch, two episodes over A0.
    task, a1_seed = a1_task(grid, runs / a1_run)
    nav = NavigationAgent(grid, task, Percept(HomeostaticGNG.load(d / "gng")), "A1", a1_seed)
    nav.restore(runs / a1_run / "agent")
    traces, ok = policy_traces(nav, params.greedy_episodes)
    agent = A2Agent(nav, build_abstraction(traces, ok), 9)
    eps = [agent.run_episode(primitive=k >= 1) for k in range(3)]
    assert (
        agent.relearn_options_over_a0([e.primitive for e in eps[1:]])
        == doc["a0_options"]["a0_seed_samples"]
    )
    eps += [agent.run_episode() for _ in range(2)]
    assert [(e.steps, e.decisions, e.a1_decisions, e.reward) for e in eps] == [
        k[:4] for k in key(a)
    ]

    # Resumed from a checkpoint in the recorded episodes, and from one after the switch.
    for n_steps in (a._records[1]["step"] + 5, a._records[3]["step"] + 5):
        name = "g" if n_steps < a._records[2]["step"] else "h"
        b = A2Run(name * 12, grid, 9, params, runs / (name * 12))
        while b.steps < n_steps:
            b.step_chunk(min(400, n_steps - b.steps))
        write_checkpoint(b)
        b.close()
        folder, _ = latest_checkpoint(runs / (name * 12))
        c = A2Run(name * 12, grid, 9, params, runs / (name * 12))
        c.restore(folder)
        assert c._level() == ("A1" if name == "g" else "A0")
        while not c.done():
            c.step_chunk(333)
        c.finish("finished")
        assert key(c) == key(a)


def test_an_a2_run_over_a0_refuses_more_recorded_episodes_than_it_has(lab, a1_run):
    params = {"a1_run": a1_run, "episodes": 2, "a0_options": True, "a0_trace_episodes": 3}
    r = lab.post("/api/runs", json={"kind": "a2", "map": "tmaze", "params": params})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == ["body", "params", "a0_trace_episodes"] and "at most episodes" in d["msg"]
    refused(lab, {**params, "a0_trace_episodes": 1, "a0_episodes": 0}, "a0_episodes")
    refused(lab, {**params, "episodes": 500, "a0_trace_episodes": 101}, "a0_trace_episodes")


def test_the_demo_steps_an_a2_policy_whose_options_act_over_a0(lab, a1_run):
    params = {"a1_run": a1_run, "episodes": 1, "a0_options": True, "a0_trace_episodes": 1}
    rid = create(lab, kind="a2", map="tmaze", seed=10, params={**params, "a0_episodes": 1})
    row = wait_for(lab, rid, ended, timeout=180)
    assert row["status"] == "finished" and row["progress"]["options_over"] == "A0", row
    s = lab.post(f"/api/runs/{rid}/demo/policy/reset", json={}).json()
    assert s["options_over"] == "A0" and s["episodes_learned"] == 2
    step = lab.post(f"/api/runs/{rid}/demo/policy/step", json={"session": s["session"]})
    assert step.status_code == 200, step.text
    body = step.json()
    # at this seed the start offers a path option: it ran over primitive actions only
    assert body["a2"]["kind"] != "a1" and body["a2"]["a1_actions"] == 0, body
    assert "of primitive actions" in body["label"] and body["steps"] > 0
