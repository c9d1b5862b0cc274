"""The lab under hostile input and hostile pages (issue 13, items 1-4, 7, 8c-8f).

Each test states the attack, then checks that it is refused and that the lab stays
responsive. The alias bomb and the path read run against a real uvicorn server in a thread,
with ``/api/health`` polled meanwhile: each answer must come within ``RESPONSIVE_S``
(the issue's "under 1 s", given room for a loaded two-core machine: a bound, not a timing).
"""

from __future__ import annotations

import io
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi.testclient import TestClient
from PIL import Image
from soda_lab.app import create_app
from soda_lab.security import BODY_LIMIT, RELAY_HEADER, default_allowed_hosts
from starlette.websockets import WebSocketDisconnect

from soda.sim import map_checks
from soda.sim.grid import MapError
from soda.sim.mapio import MAX_YAML_BYTES, load_map, load_yaml

RESPONSIVE_S = 5.0
UPLOAD_WAIT_S = 60.0
# 9 ** 6 = 531,441 strings from 200 bytes: enough to show the expansion, small enough that
# a server that expands it still answers (the 294-byte bomb had 9 levels: 6 GB).
ALIAS_BOMB = (
    "image: m.pgm\nresolution: 0.05\nsoda:\n"
    '  a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    "  b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
    "  c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\n"
    "  d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
    "  e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n"
    "  f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e]\n"
)


def png(rows: list[str]) -> bytes:
    """A PNG from rows of '#' (black) and '.' (white), top row first."""
    pixels = np.array([[0 if ch == "#" else 255 for ch in row] for row in rows], dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG")
    return buf.getvalue()


ROOM = png(["#" * 12, *["#" + "." * 10 + "#"] * 8, "#" * 12])


# -- a real server in a thread ----------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def live_lab(data: Path) -> Iterator[str]:
    """``create_app(data)`` served by uvicorn on 127.0.0.1 in a thread; yields its URL."""
    app = create_app(data, scene=False)
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while not server.started:
        assert time.monotonic() < deadline and thread.is_alive(), "server did not come up"
        time.sleep(0.05)
    try:
        yield url
    finally:
        server.should_exit = True
        thread.join(30)
        app.state.close()


def responsive_while(url: str, work) -> object:
    """Run ``work()`` in a thread; poll /api/health until it ends. Every health answer must
    come within RESPONSIVE_S and the work within UPLOAD_WAIT_S. Returns work's result."""
    result: dict[str, object] = {}

    def target() -> None:
        try:
            result["value"] = work()
        except Exception as exc:  # reported below
            result["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    polls = 0
    deadline = time.monotonic() + UPLOAD_WAIT_S
    with httpx.Client(base_url=url, timeout=RESPONSIVE_S) as c:
        while t.is_alive() or polls == 0:
            assert time.monotonic() < deadline, "the hostile request never got an answer"
            assert c.get("/api/health").json()["status"] == "ok"
            polls += 1
            time.sleep(0.05)
    t.join()
    if "error" in result:
        raise result["error"]  # type: ignore[misc]
    return result["value"]


# -- 1. the YAML alias bomb -------------------------------------------------------------------


def test_alias_bomb_upload_is_refused_and_the_lab_stays_responsive(tmp_path):
    with live_lab(tmp_path) as url:

        def upload(path: str) -> httpx.Response:
            files = {
                "image": ("m.png", ROOM, "image/png"),
                "yaml": ("m.yaml", ALIAS_BOMB.encode(), "text/yaml"),
            }
            return httpx.post(url + path, files=files, data={"name": "bomb"}, timeout=UPLOAD_WAIT_S)

        for path in ("/api/maps", "/api/maps/parse"):  # the upload and the editor's import
            r = responsive_while(url, lambda p=path: upload(p))
            assert r.status_code == 422, r.text[:300]
            assert r.json()["detail"][0]["loc"] == ["body", "yaml"]
            assert "aliases" in r.json()["message"]
        assert not list((tmp_path / "maps").glob("bomb*"))  # nothing was written


def test_a_bad_file_in_the_maps_folder_is_skipped_and_reported(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "bomb.yaml").write_text(ALIAS_BOMB)
    (maps / "m.png").write_bytes(ROOM)
    (maps / "huge.yaml").write_text(
        "image: m.png\nresolution: 0.05\nsoda: {description: '" + "x" * (2 << 20) + "'}\n"
    )
    (maps / "good.yaml").write_text("image: m.png\nresolution: 0.05\n")
    with live_lab(tmp_path) as url:  # the lab starts on this folder (as after a restart)
        listing = responsive_while(url, lambda: httpx.get(url + "/api/maps", timeout=UPLOAD_WAIT_S))
        assert listing.status_code == 200
        doc = listing.json()
        names = [m["name"] for m in doc["maps"]]
        assert "good" in names and "bomb" not in names and "huge" not in names
        skipped = {s["name"]: s["error"] for s in doc["skipped"]}
        assert "aliases" in skipped["bomb"] and "too large" in skipped["huge"]
        assert str(tmp_path) not in listing.text  # no server path in the reply
        with httpx.Client(base_url=url, timeout=RESPONSIVE_S) as c:
            assert c.get("/api/maps/bomb").status_code == 409
            assert c.get("/api/maps/bomb/download").status_code == 404
            r = c.post("/api/runs", json={"kind": "walk", "map": "bomb"})
            assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "map"]


def test_every_map_reader_refuses_aliases_and_oversized_yaml(tmp_path):
    # The bomb: 294 bytes, 9 levels of 9 (387 million strings once expanded).
    levels = ["a: &a [" + ",".join(['"lol"'] * 9) + "]"]
    for prev, cur in zip("abcdefgh", "bcdefghi"):
        levels.append(f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    bomb = "image: m.png\nresolution: 0.05\nsoda:\n" + "".join(f"  {line}\n" for line in levels)
    (tmp_path / "m.png").write_bytes(ROOM)
    (tmp_path / "bomb.yaml").write_text(bomb)
    with pytest.raises(MapError, match="aliases"):
        load_map(tmp_path / "bomb.yaml")  # the CLI's reader, and the lab's
    with pytest.raises(MapError, match="nested deeper"):
        load_yaml("a: " + "[" * 100 + "]" * 100, "deep.yaml")
    with pytest.raises(MapError, match="too large"):
        load_yaml("a: '" + "x" * MAX_YAML_BYTES + "'", "big.yaml")
    assert load_yaml("a: &x 1\nb: [1, {c: 2}]", "plain.yaml") == {"a": 1, "b": [1, {"c": 2}]}


def test_the_editor_cannot_save_a_map_whose_yaml_would_be_huge(client):
    cells = [1] * 12 + ([1] + [0] * 10 + [1]) * 8 + [1] * 12
    rle = [v for c in cells for v in (c, 1)]
    body = {
        "grid": {"encoding": "rle", "rows": 10, "cols": 12, "rle": rle},
        "resolution": 0.1,
        "meta": {"blob": "x" * (MAX_YAML_BYTES + 10)},
    }
    r = client.put("/api/maps/huge-meta", json=body)
    assert r.status_code == 422 and "too large" in r.json()["message"]
    assert client.get("/api/maps/huge-meta").status_code == 404


# -- 2. the Stage world names a file of the server ----------------------------------------------


def test_an_uploaded_stage_world_reads_only_the_uploaded_image(tmp_path):
    secret_dir = tmp_path / "server-files"
    secret_dir.mkdir()
    secret = secret_dir / "secret.png"  # a different floor plan on the server's disk
    secret.write_bytes(png(["#" * 30, *["#" + "." * 28 + "#"] * 20, "#" * 30]))
    data = tmp_path / "data"
    with live_lab(data) as url:

        def parse(world: str) -> httpx.Response:
            files = {
                "world": ("lab.world", world.encode(), "text/plain"),
                "image": ("lab.png", ROOM, "image/png"),
            }
            return httpx.post(url + "/api/maps/parse", files=files, timeout=UPLOAD_WAIT_S)

        answers = []
        for bitmap in (
            str(secret),
            "../../server-files/secret.png",
            f'"{secret}"',
            str(secret_dir / "absent.png"),
        ):
            world = f"floorplan\n(\n  bitmap {bitmap}\n  size [6.0 4.0 0.5]\n  pose [0 0 0 0]\n)\n"
            r = responsive_while(url, lambda w=world: parse(w))
            assert r.status_code == 200, r.text[:300]
            answers.append(r.json())
            # The uploaded image's 10 x 8 dark-pixel box (its walls), never the secret's.
            assert "12 x 10 px of lab.png" in r.json()["notes"][0]
            for where in (str(tmp_path), str(data), "/tmp/", ".upload-"):
                assert where not in r.text
            assert r.json()["meta"]["stage"]["bitmap"] == "lab.png"
            assert r.json()["meta"]["stage"]["world"] == "lab.world"
        grids = {str(a["grid"]["rle"]) for a in answers}
        assert len(grids) == 1  # whatever the world named, the same (uploaded) image was read

        # A second bitmap model naming a server file: the notes never tell whether it exists.
        def two_models(path: Path) -> list[str]:
            world = f'floorplan\n(\n  bitmap "a.png"\n  size [6.0 4.0 0.5]\n)\nmodel\n(\n  bitmap "{path}"\n)\n'
            return parse(world).json()["notes"]

        present, absent = two_models(secret), two_models(secret_dir / "nothing.png")
        assert [n.replace("nothing", "secret") for n in absent] == present


# -- 3. pages of other sites ------------------------------------------------------------------


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(tmp_path_factory.mktemp("security"), scene=False)
    with TestClient(app) as c:
        yield c


def test_dns_rebinding_a_foreign_host_is_refused(client):
    r = client.get("/api/health", headers={"Host": "attacker.example"})
    assert r.status_code == 400 and "attacker.example" in r.json()["message"]
    r = client.get("/", headers={"Host": "attacker.example:8000"})
    assert r.status_code == 400
    for host in ("127.0.0.1:8000", "localhost", "[::1]:8000"):
        assert client.get("/api/health", headers={"Host": host}).status_code == 200


def test_the_allow_list_is_configurable(tmp_path):
    hosts = default_allowed_hosts("0.0.0.0", ["lab.example"])  # soda serve --allow-host
    assert {"127.0.0.1", "localhost", "::1", "lab.example"} <= set(hosts)
    assert "testserver" not in hosts  # only create_app's default lets TestClient in
    app = create_app(tmp_path, scene=False, allowed_hosts=hosts)
    with TestClient(app, base_url="http://lab.example") as c:
        assert c.get("/api/health").status_code == 200
        assert c.get("/api/health", headers={"Host": "attacker.example"}).status_code == 400
    with TestClient(create_app(tmp_path, scene=False, allowed_hosts=["*"])) as c:
        assert c.get("/api/health", headers={"Host": "anything.example"}).status_code == 200


def test_a_cross_origin_post_is_refused(client):
    files = {"image": ("room.png", ROOM, "image/png")}
    evil = {"Origin": "http://attacker.example"}
    r = client.post(
        "/api/maps", files=files, data={"name": "csrf", "resolution": "0.1"}, headers=evil
    )
    assert r.status_code == 403 and "cross-origin" in r.json()["message"]
    assert client.get("/api/maps/csrf").status_code == 404
    for headers in (
        {"Referer": "http://attacker.example/page"},
        {"Origin": "null"},
        {"Sec-Fetch-Site": "cross-site"},
    ):
        r = client.post("/api/runs", json={"kind": "walk"}, headers=headers)
        assert r.status_code == 403, headers
        assert client.delete("/api/maps/x", headers=headers).status_code == 403
    # The lab's own pages (same origin) and scripts (no Origin) are served.
    own = {"Origin": "http://testserver", "Referer": "http://testserver/editor.html"}
    r = client.post(
        "/api/maps", files=files, data={"name": "mine", "resolution": "0.1"}, headers=own
    )
    assert r.status_code == 201
    assert client.delete("/api/maps/mine").status_code == 204


def test_scene_websocket_refuses_foreign_origins(tmp_path):
    pytest.importorskip("viser")
    app = create_app(tmp_path, scene=True)
    if app.state.scene is None:
        pytest.skip("no live scene on this machine")
    with TestClient(app) as c:
        proto = {"Sec-WebSocket-Protocol": f"viser-v{__import__('viser').__version__}"}
        with pytest.raises(WebSocketDisconnect) as refused:
            with c.websocket_connect(
                "/viser/ws", headers={**proto, "Origin": "http://attacker.example"}
            ) as ws:
                ws.receive_bytes()
        assert refused.value.code == 1008
        with c.websocket_connect(
            "/viser/ws", headers={**proto, "Origin": "http://testserver"}
        ) as ws:
            assert len(ws.receive_bytes()) > 0  # the scene streams to the lab's own page

    app.state.close()


# -- 4. viser's own port ----------------------------------------------------------------------


def test_viser_port_answers_only_the_relay():
    pytest.importorskip("viser")
    import asyncio

    import viser
    from soda_lab.scene.scene import LabScene
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidStatus

    scene = LabScene()
    try:
        port = scene.port
        with pytest.raises(urllib.error.HTTPError) as direct:  # the client page, no token
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5)
        assert direct.value.code == 403

        async def direct_ws(headers: dict[str, str]) -> bytes:
            async with connect(
                f"ws://127.0.0.1:{port}",
                subprotocols=[f"viser-v{viser.__version__}"],
                additional_headers=headers,
                open_timeout=5,
            ) as ws:  # type: ignore[list-item]
                return await asyncio.wait_for(ws.recv(), 5)  # type: ignore[return-value]

        with pytest.raises(InvalidStatus) as ws_refused:  # the scene's stream, no token
            asyncio.run(direct_ws({}))
        assert ws_refused.value.response.status_code == 403
        assert len(asyncio.run(direct_ws({RELAY_HEADER: scene.relay_secret}))) > 0
    finally:
        scene.close()


# -- 7. one limit for maps; bodies bounded before they are parsed -------------------------------


def test_one_size_limit_for_maps_everywhere(client):
    side = map_checks.MAX_SIDE_CELLS + 1
    wide = png(["#" * side, "#" + "." * (side - 2) + "#", "#" * side])
    files = {"image": ("wide.png", wide, "image/png")}
    form = {"name": "wide", "resolution": "0.01"}
    up = client.post("/api/maps", files=files, data=form)
    parsed = client.post("/api/maps/parse", files=files, data=form)
    assert up.status_code == parsed.status_code == 422
    assert up.json()["detail"][0]["msg"] == parsed.json()["detail"][0]["msg"]
    assert str(map_checks.MAX_SIDE_CELLS) in up.json()["message"]
    assert client.get("/api/maps/wide").status_code == 404


def test_oversized_json_bodies_are_refused_before_parsing(client):
    body = b'{"kind": "walk", "map": "' + b"x" * (BODY_LIMIT + 10) + b'"}'
    r = client.post("/api/runs", content=body, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "at most 1 MB" in r.json()["message"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it arrives
        yield b'{"kind": "walk", "map": "'
        for _ in range(BODY_LIMIT // 65536 + 2):
            yield b"x" * 65536
        yield b'"}'

    r = client.post("/api/runs", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and r.json()["detail"].startswith("body too large")
    r = client.post(
        "/api/scene/watch", content=chunks(), headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 413
    assert client.get("/api/health").status_code == 200


# -- 8. smaller holes ---------------------------------------------------------------------------


def test_options_answers_the_api_methods(client):
    r = client.options("/api/runs")
    assert r.status_code == 204 and r.headers["allow"] == "GET, HEAD, OPTIONS, POST"
    r = client.options("/api/maps/tmaze")
    assert set(r.headers["allow"].split(", ")) == {"GET", "HEAD", "DELETE", "PUT", "OPTIONS"}
    assert "access-control-allow-origin" not in r.headers  # no CORS: no other origin is served
    assert client.options("/api/nothing-here").status_code == 404


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"kind": "walk", "seed": "7"}, "seed"),
        ({"kind": "walk", "paused": 0}, "paused"),
        ({"kind": "walk", "seed": 7.0}, "seed"),
        ({"kind": "walk", "params": {"steps": "100"}}, "params.steps"),
        ({"kind": "walk", "params": {"figures": "yes"}}, "params.figures"),
    ],
)
def test_request_types_are_strict(client, body, field):
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["message"].startswith(field + ":")


def test_openapi_documents_every_error_answer(client):
    schema = client.get("/openapi.json").json()
    assert "ErrorBody" in schema["components"]["schemas"]
    seen = set()
    for path, ops in schema["paths"].items():
        if not path.startswith("/api/"):
            continue
        for method, op in ops.items():
            for code, answer in op["responses"].items():
                if code.isdigit() and int(code) >= 400:
                    seen.add(code)
                    assert "application/json" in answer.get("content", {}), (method, path, code)
            if method in ("post", "put", "delete"):
                assert {"403", "413"} <= set(op["responses"]), (method, path)
    assert {"400", "404", "409", "422"} <= seen
    ops = schema["paths"]["/api/runs/{run_id}/resume"]["post"]["responses"]
    assert {"404", "409"} <= set(ops)


def test_pages_send_security_headers(client):
    for path in ("/", "/editor.html", "/api/health"):
        r = client.get(path)
        assert "frame-ancestors 'self'" in r.headers["content-security-policy"]
        assert "script-src 'self';" in r.headers["content-security-policy"]
        assert r.headers["x-frame-options"] == "SAMEORIGIN"
        assert r.headers["referrer-policy"] == "same-origin"
        assert r.headers["x-content-type-options"] == "nosniff"
