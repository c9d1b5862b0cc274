"""One error model (``soda_lab.errors``): every error answer has ``detail`` and a human
``message``, and ``field`` (the path) where the problem is one field."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from soda_lab.app import create_app
from soda_lab.errors import ApiError, field_path, validation_body

RUN = "0123456789ab"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(tmp_path_factory.mktemp("errors"), scene=False)
    with TestClient(app) as c:
        yield c


CASES = [
    # (method, path, json body, status, field or None)
    ("get", f"/api/runs/{RUN}", None, 404, None),
    ("post", f"/api/runs/{RUN}/pause", None, 404, None),
    ("get", "/api/no-such-route", None, 404, None),
    ("get", "/api/maps/no-such-map", None, 404, None),
    ("post", "/api/runs", {"kind": "walk", "seed": -1}, 422, "seed"),
    ("post", "/api/runs", {"kind": "nope"}, 422, "kind"),
    ("post", "/api/runs", {"kind": "walk", "params": {"steps": 0}}, 422, "params.steps"),
    ("post", "/api/runs", {"kind": "walk", "map": "nowhere"}, 422, "map"),
    ("post", "/api/runs", {"kind": "experiment", "paused": True}, 422, "paused"),
    ("post", "/api/scene/watch", {"run_id": "../etc"}, 422, "run_id"),
    (
        "put",
        "/api/maps/tmaze",
        {"resolution": 0.05, "grid": {"rows": 2, "cols": 2, "rle": [0, 4]}},
        403,
        None,
    ),
    ("post", "/api/maps/scan", {"pose": [1, 1, 0]}, 422, "map"),
    ("get", f"/api/runs/{RUN}/demo", None, 404, None),
    ("post", f"/api/runs/{RUN}/demo/scan", {"x": 1, "y": 1}, 404, None),
]


@pytest.mark.parametrize(("method", "path", "body", "status", "field"), CASES)
def test_every_error_has_detail_message_and_field(client, method, path, body, status, field):
    kw = {} if body is None else {"json": body}
    r = getattr(client, method)(path, **kw)
    assert r.status_code == status, r.text
    doc = r.json()
    assert isinstance(doc["message"], str) and doc["message"], doc
    assert "detail" in doc, doc
    if status == 422:
        assert isinstance(doc["detail"], list) and doc["detail"][0]["loc"], doc
        assert doc["field"] == field, doc
        assert doc["message"].startswith(f"{field}: "), doc
    else:
        assert doc["detail"] == doc["message"] and "field" not in doc, doc


def test_api_error_bodies() -> None:
    assert field_path(["body", "params", "steps"]) == "params.steps"
    assert field_path(["body"]) == "body"
    e = ApiError(409, "busy").body()
    assert e == {"detail": "busy", "message": "busy"}
    v = ApiError(422, "too small", ["query", "step"]).body()
    assert v["field"] == "step" and v["message"] == "step: too small"
    assert v["detail"] == [{"loc": ["query", "step"], "msg": "too small", "type": "value_error"}]
    two = validation_body([(["body", "a"], "x", "t"), (["body", "b"], "y", "t")])
    assert two["message"] == "a: x; b: y" and two["field"] == "a"
