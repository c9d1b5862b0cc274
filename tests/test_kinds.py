"""The registry of run kinds (``soda_lab.runs.kinds``): the one list every other part reads."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel, Field, TypeAdapter, ValidationError
from soda_lab.app import create_app
from soda_lab.runs.base import LabRun
from soda_lab.runs.kinds import KINDS, KindSpec, RunCreate


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(tmp_path_factory.mktemp("kinds"), scene=False)
    with TestClient(app) as c:
        yield c


def test_api_kinds_is_the_registry_in_order(client) -> None:
    got = client.get("/api/kinds").json()["kinds"]
    assert [k["kind"] for k in got] == list(KINDS)
    for info in got:  # all of KindSpec.info: the response model drops no field
        spec = KINDS[info["kind"]]
        assert info == json.loads(json.dumps(spec.info()))
        assert info["defaults"] == spec.params_model().model_dump()
    assert got[list(KINDS).index("a2")]["a1_conditions"] == ["A1", "A1-oracle"]


def test_run_create_union_has_one_member_per_kind() -> None:
    adapter = TypeAdapter(RunCreate)
    for kind in KINDS:
        assert adapter.validate_python({"kind": kind}).kind == kind
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "no-such-kind"})


def test_capabilities_decide_refusals_and_creation_checks() -> None:
    exp = KINDS["experiment"]
    for cmd in ("pause", "step", "speed"):
        assert exp.refusal(cmd) is not None and exp.why_not in exp.refusal(cmd)
    assert exp.refusal("stop") is None and exp.refusal("resume") is None
    assert exp.creation_problem(True, None)[0] == ["paused"]
    assert exp.creation_problem(False, "x1")[0] == ["speed"]
    assert exp.creation_problem(False, None) is None
    walk = KINDS["walk"]
    assert all(walk.refusal(c) is None for c in ("pause", "step", "speed", "stop"))
    assert walk.creation_problem(True, "x10") is None


def test_a_new_kind_needs_only_params_and_a_run_class() -> None:
    class ToyParams(BaseModel):
        steps: int = Field(10, ge=1)

    class ToyRun(LabRun):
        kind = "toy"
        params_model = ToyParams

    spec = KindSpec(
        "toy",
        ToyParams,
        ToyRun,
        "x1",
        label="Toy",
        hint="A toy.",
        pausable=False,
        why_not="it is a toy",
    )
    body = spec.body_model()
    ok = body.model_validate({"kind": "toy", "params": {"steps": 3}, "seed": 2})
    assert ok.params.steps == 3 and ok.seed == 2 and ok.map == "tmaze"
    with pytest.raises(ValidationError):
        body.model_validate({"kind": "toy", "params": {"steps": 0}})
    assert spec.refusal("pause") == "a toy run cannot pause: it is a toy"
    assert spec.info()["params_schema"]["properties"]["steps"]["minimum"] == 1


def test_an_experiment_refuses_pause_through_the_api(client) -> None:
    r = client.post("/api/runs", json={"kind": "experiment", "paused": True})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["body", "paused"]
    assert "cannot start paused" in r.json()["message"]


def test_the_lab_page_names_no_kind_and_shows_what_the_registry_says() -> None:
    """The new-run form's parts are tied to params (``data-param``) and capabilities
    (``data-needs``), never to kind names; every one of them names something a kind has,
    and every headline template names keys of its kind's config."""
    import re
    from pathlib import Path

    web = Path(__file__).resolve().parents[1] / "web_assets"
    html = (web / "index.html").read_text()
    js = (web / "lab.js").read_text()
    assert "data-kinds" not in html
    for kind in KINDS:  # no comparison of a kind against a literal name
        assert not re.search(rf"""kind(Of\(\))?\s*[!=]==\s*["']{kind}["']""", js), kind
    all_params = {f for s in KINDS.values() for f in s.params_model.model_fields}
    used = set(re.findall(r'data-param="(\w+)"', html))
    assert used and used <= all_params, used - all_params
    needs = set(re.findall(r'data-needs="(\w+)"', html))
    assert needs and all(
        isinstance(getattr(KindSpec, n, None), bool) or n in KindSpec.__dataclass_fields__
        for n in needs
    ), needs
    for spec in KINDS.values():
        keys = set(re.findall(r"\{(\w+)", spec.headline))
        assert keys <= set(spec.params_model.model_fields), (spec.kind, keys)
        if spec.headline:  # it renders from the defaults
            spec.headline.format(**spec.params_model().model_dump())
