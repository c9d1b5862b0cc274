"""The lab's viser scene without a browser: binding, drawing, rate limiting, controls, close.

The scene geometry helpers get property tests (one invariant each); ``LabScene`` is driven
with fake snapshots in the backend's format (``server/scene/scene.py`` documents it).
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

pytest.importorskip("viser")

from soda_lab.scene.geometry import (
    beam_angles,
    boxes_mesh,
    laser_fan,
    laser_segments,
    occupied_rectangles,
    polar_polygon,
)
from soda_lab.scene.scene import LabScene
from soda_lab.security import RELAY_HEADER

from soda.sim.mapio import load_map


def snapshot(i: int, run_id: str = "r1", **over: object) -> dict:
    snap = {
        "run_id": run_id,
        "kind": "explore",
        "map": "tmaze",
        "steps": i,
        "episodes": i // 100,
        "pose": [0.9 + 0.01 * (i % 700), 5.0, 0.02 * i],
        "ranges": list(np.linspace(0.3, 5.0, 180)),
        "stall": i % 17 == 0,
        "winner": 100 + i % 5,
        "top_n": [100 + (i + k) % 5 for k in range(3)],
        "gng": {"units": 5, "edges": 6, "error": 0.02},
        "curves": {
            "x": list(range(i // 100 + 1)),
            "episode_length": [300] * (i // 100 + 1),
            "reward": [1.0] * (i // 100 + 1),
        },
        "option": {"kind": "TF" if i % 2 else "HC", "poses": [[1.0, 5.0], [3.0, 5.0], [5.0, 4.0]]},
        "dstates": [[0.9, 5.0], [5.0, 5.0]][: 1 + i % 2],
    }
    snap.update(over)
    return snap


@pytest.fixture
def scene():
    s = LabScene()
    yield s
    s.close()


def _listen_address(port: int) -> str | None:
    """The local address of the TCP socket listening on ``port`` (Linux /proc), if any."""
    proc = Path("/proc/net/tcp")
    if not proc.exists():
        return None
    for line in proc.read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        hex_ip, hex_port = local.split(":")
        if int(hex_port, 16) == port and state == "0A":
            return socket.inet_ntoa(bytes.fromhex(hex_ip)[::-1])
    return None


# -- binding ------------------------------------------------------------------------------


def test_binds_loopback_on_a_free_port_and_serves_the_client(scene: LabScene) -> None:
    assert scene.host == "127.0.0.1" and scene.port > 0
    if _listen_address(scene.port) is not None:
        assert _listen_address(scene.port) == "127.0.0.1"  # never viser's default 0.0.0.0
    # viser's own port answers only the lab's relay, which carries the scene's secret.
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(f"http://127.0.0.1:{scene.port}/", timeout=5)
    assert refused.value.code == 403
    relayed = urllib.request.Request(
        f"http://127.0.0.1:{scene.port}/", headers={RELAY_HEADER: scene.relay_secret}
    )
    with urllib.request.urlopen(relayed, timeout=5) as r:
        assert r.status == 200 and b"<html" in r.read(2000).lower()


def test_a_busy_port_raises_instead_of_moving_on() -> None:
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        busy = blocker.getsockname()[1]
        with pytest.raises(OSError, match=str(busy)):
            LabScene(port=busy)


def test_close_frees_the_port() -> None:
    s = LabScene()
    port = s.port
    s.set_map(load_map("tmaze"))
    s.update(snapshot(1))
    assert s.wait_idle()
    s.close()
    with socket.socket() as probe:  # binding the same port again works at once
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", port))
    s.close()  # twice is harmless


# -- drawing ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["tmaze", "aces4"])
def test_set_map_and_snapshots_draw_without_errors(scene: LabScene, name: str) -> None:
    scene.set_map(load_map(name))
    scene.set_prototypes(np.random.default_rng(0).uniform(0.2, 5.0, (5, 180)), range(100, 105))
    for i in range(40):
        scene.update(snapshot(i, map=name))
        time.sleep(0.002)
    assert scene.wait_idle()
    assert scene.last_error is None
    assert scene.frames_applied >= 1
    assert scene.run_id == "r1"


def test_sparse_and_odd_snapshots_are_tolerated(scene: LabScene) -> None:
    scene.set_map(load_map("tmaze"))
    odd = [
        {"run_id": "r2"},  # nothing but an id
        snapshot(1, gng=None, curves=None, option=None, dstates=[], winner=None, top_n=[]),
        snapshot(2, winner=999, top_n=[998, 999]),  # units the gallery does not know
        snapshot(3, ranges=[], option={"kind": "HC", "poses": [[1.0, 5.0]]}),
        snapshot(4, map="no-such-map"),
        snapshot(5, prototypes={"ids": [7, 8], "weights": [[1.0] * 180, [2.0] * 180]}),
    ]
    for snap in odd:
        scene.update(snap)
        assert scene.wait_idle()
        assert scene.last_error is None, (snap, scene.last_error)
    assert scene.frames_applied == len(odd)


def test_the_last_snapshot_is_what_the_scene_shows(scene: LabScene) -> None:
    # A burst faster than the text panel's and the curves' rates: the last one still lands.
    scene.set_map(load_map("tmaze"))
    for i in range(1, 41):
        scene.update(snapshot(i * 100, run_id="burst"))
    assert scene.wait_idle()
    assert scene.shown == ("burst", 4000)
    assert "steps: **4,000**" in scene._panel.status.content
    assert "episodes: **40**" in scene._panel.status.content
    assert len(scene._panel.plots["episode_length"].data[0]) == 41


def test_a_run_without_a_gng_hides_the_previous_runs_gallery(scene: LabScene) -> None:
    scene.set_map(load_map("tmaze"))
    scene.set_prototypes(np.ones((24, 180)), list(range(24)), run_id="explore-run")
    scene.update(snapshot(10, run_id="explore-run"))
    assert scene.wait_idle()
    assert scene._gallery is not None and scene._gallery_plots.visible
    assert "24 GNG units" in scene._gallery_title.text
    scene.update(snapshot(5, run_id="walk-run", gng=None, winner=None, top_n=[]))
    assert scene.wait_idle()
    assert scene._gallery is None and not scene._gallery_plots.visible
    assert not scene._gallery_title.visible and scene.shown == ("walk-run", 5)


def _places_answer(run_id: str) -> dict:
    """A hand-made ``places_of`` answer: two places (3 + 1 states), one path of 3 poses,
    two gateways (one without a pose: never begun in)."""
    return {
        "run_id": run_id,
        "places": [
            {"id": 0, "poses": [[1.0, 5.0, 0.0], [1.5, 5.0, 0.0], [2.0, 5.0, 90.0]]},
            {"id": 1, "poses": [[5.0, 1.0, -90.0]]},
        ],
        "paths": [{"id": 0, "poses": [[2.0, 5.0, 0.0], [3.5, 5.0, 0.0], [5.0, 5.0, 0.0]]}],
        "gateways": [{"winner": 3, "pose": {"x": 5.0, "y": 5.0, "theta_deg": 0.0}}, {"pose": None}],
    }


def test_the_places_overlay_is_drawn_only_while_its_run_is_shown(scene: LabScene) -> None:
    scene.set_map(load_map("tmaze"))
    scene.update(snapshot(10, run_id="a1-run"))
    scene.set_places(_places_answer("a1-run"))
    assert scene.wait_idle()
    layer = scene._places
    assert scene.places_run == "a1-run" and layer.shown
    assert layer._states.points.shape == (4, 3) and layer._states.visible
    assert layer._states.colors[0].tolist() != layer._states.colors[3].tolist()  # by place
    assert layer._paths.points.shape == (2, 2, 3) and layer._paths.visible
    assert layer._gateways.points.shape == (4, 2, 3)  # one square: the posed gateway
    assert np.allclose(layer._gateways.points[..., :2].mean(axis=(0, 1)), (5.0, 5.0))
    assert "2 places" in layer._title.text and "1 path" in layer._title.text
    scene.update(snapshot(5, run_id="other-run"))  # another run's GNG: units mean nothing
    assert scene.wait_idle()
    assert not layer._states.visible and not layer._paths.visible and not layer._title.visible
    assert scene.places_run == "a1-run"  # kept, for when its run is shown again
    scene.update(snapshot(20, run_id="a1-run"))
    assert scene.wait_idle()
    assert layer._states.visible and layer._gateways.visible
    scene.set_places(None)
    assert scene.wait_idle()
    assert scene.places_run is None and not layer._states.visible and not layer._title.visible


def test_explore_curves_show_units_and_error_only(scene: LabScene) -> None:
    curves = {
        "x": [0, 1000, 2000],
        "x_label": "step",
        "units": [2, 9, 24],
        "quantisation_error": [0.3, None, 0.1],
    }
    scene.update(snapshot(2000, curves=curves))
    assert scene.wait_idle()
    shown = {k for k, p in scene._panel.plots.items() if p.visible}
    assert shown == {"units", "quantisation_error"}
    assert list(scene._panel.plots["units"].data[1]) == [2, 9, 24]


@given(
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-math.pi, math.pi),
    arrays(np.float64, 180, elements=st.floats(0.0, 8.0)),
)
@settings(max_examples=40, deadline=None)
def test_laser_fan_ends_where_the_scan_says(x: float, y: float, th: float, r: np.ndarray) -> None:
    seg = laser_fan(x, y, th, r).astype(np.float64)
    a = th + beam_angles(180)
    assert np.allclose(seg[:, 0, :2], [x, y], atol=1e-4)
    ends = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
    assert np.allclose(seg[:, 1, :2], ends, atol=1e-3)


def test_node_names_stay_fixed_and_the_replay_buffer_bounded(monkeypatch) -> None:
    # The text panel and the curves are drawn at every frame here (a burst under their rate
    # limits is test_the_last_snapshot_is_what_the_scene_shows): wait_idle then returns as
    # soon as a frame is drawn, not 0.5 s later (260 frames took 131 s), and their nodes are
    # in the count too.
    monkeypatch.setattr("soda_lab.scene.scene.STATUS_HZ", 1e6)
    monkeypatch.setattr("soda_lab.scene.scene.CURVES_HZ", 1e6)
    s = LabScene(max_hz=1000)
    try:
        s.set_map(load_map("tmaze"))
        s.set_prototypes(np.ones((5, 180)), range(100, 105))
        nodes = s.server.scene._handle_from_node_name
        buffer = s.server._websock_server._broadcast_buffer.message_from_id

        def push(first: int, n: int) -> None:
            for i in range(first, first + n):
                s.update(snapshot(i, run_id=f"r{i // 50}"))  # a new run every 50 frames
                assert s.wait_idle()

        push(0, 60)
        sizes = len(nodes), len(buffer)
        push(60, 200)
        assert (len(nodes), len(buffer)) == sizes
    finally:
        s.close()


def test_update_never_blocks_and_the_writer_rate_limits() -> None:
    s = LabScene(max_hz=30)
    try:
        s.set_map(load_map("tmaze"))
        assert s.wait_idle()
        base = s.frames_applied
        t0 = time.perf_counter()
        calls, slowest = 0, 0.0
        while time.perf_counter() - t0 < 1.0:
            t = time.perf_counter()
            s.update(snapshot(calls))
            slowest = max(slowest, time.perf_counter() - t)
            calls += 1
            time.sleep(0.0005)
        elapsed = time.perf_counter() - t0
        assert s.wait_idle()
        applied = s.frames_applied - base
        assert calls > 100
        assert slowest < 0.25  # a lock and an assignment (generous: CI machines are busy)
        assert 5 <= applied <= 30 * elapsed + 2, (applied, elapsed)
        # Latest wins: what is drawn is the last snapshot pushed.
        last = snapshot(calls - 1)["pose"]
        assert np.allclose(s._robot.position[:2], last[:2])
    finally:
        s.close()


# -- controls -----------------------------------------------------------------------------


def test_gui_buttons_only_enqueue_and_reach_on_control(scene: LabScene) -> None:
    got: list[tuple[str, str, object, str]] = []
    done = threading.Event()

    def on_control(run_id: str, command: str, value: object) -> None:
        got.append((run_id, command, value, threading.current_thread().name))
        if len(got) == 3:
            done.set()

    scene.on_control = on_control
    scene.update(snapshot(1, run_id="abc"))
    assert scene.wait_idle()

    def click(handler, value: str) -> None:
        asyncio.run(handler(SimpleNamespace(target=SimpleNamespace(value=value))))

    click(scene._on_command_click, "Pause")
    click(scene._on_speed_click, "x10")
    click(scene._on_command_click, "Step")
    assert done.wait(5), got
    assert [g[:3] for g in got] == [
        ("abc", "pause", None),
        ("abc", "speed", "x10"),
        ("abc", "step", None),
    ]
    assert all(g[3] == "lab-scene-controls" for g in got)  # not the GUI callback's thread


def test_a_failing_on_control_is_reported_not_raised(scene: LabScene) -> None:
    def on_control(run_id: str, command: str, value: object) -> None:
        raise RuntimeError("run abc is finished")

    scene.on_control = on_control
    scene.update(snapshot(1, run_id="abc"))
    assert scene.wait_idle()
    asyncio.run(scene._on_command_click(SimpleNamespace(target=SimpleNamespace(value="Stop"))))
    deadline = time.monotonic() + 5
    while "finished" not in scene._panel.control_note.content and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "run abc is finished" in scene._panel.control_note.content


# -- pure geometry ------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_rectangles_tile_the_mask_exactly(mask: np.ndarray) -> None:
    cover = np.zeros(mask.shape, dtype=np.int64)
    for r0, r1, c0, c1 in occupied_rectangles(mask):
        cover[r0:r1, c0:c1] += 1
    assert np.array_equal(cover, mask.astype(np.int64))  # every cell once, nothing else


def test_beam_zero_points_right_and_beam_179_left() -> None:
    seg = laser_segments(np.full(180, 2.0))
    assert seg.dtype == np.float32 and seg.shape == (180, 2, 3)
    assert np.allclose(seg[0, 1, :2], [0.0, -2.0], atol=1e-6)
    assert np.allclose(seg[179, 1, :2], [0.0, 2.0], atol=1e-6)
    assert math.isclose(beam_angles(180)[1] - beam_angles(180)[0], math.radians(180 / 179))


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, 180, elements=st.floats(0.0, 20.0)))
def test_prototype_plot_fits_its_radius(values: np.ndarray) -> None:
    seg = polar_polygon(values, 0.5)
    assert seg.shape == (179, 2, 3)
    assert np.all(np.linalg.norm(seg[..., :2], axis=-1) <= 0.5 + 1e-5)


def test_boxes_mesh_indices_are_in_range() -> None:
    verts, faces = boxes_mesh(np.array([[0, 1, 0, 2], [3, 4, 1, 2.5]]), 0.0, 0.3)
    assert verts.dtype == np.float32 and faces.dtype == np.uint32
    assert verts.shape == (16, 3) and faces.shape == (20, 3)
    assert faces.max() < len(verts)


# -- the relay (no browser) ---------------------------------------------------------------


@pytest.fixture
def relay_app(scene: LabScene):
    """A tiny FastAPI app with the relay mounted, served by uvicorn on a free port."""
    import uvicorn
    from fastapi import FastAPI
    from soda_lab.scene.relay import mount_viser

    app = FastAPI()
    mount_viser(app, scene, token="s3cret")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    yield port
    server.should_exit = True
    thread.join(timeout=10)


def test_relay_serves_the_bundled_client(relay_app: int) -> None:
    import gzip

    import viser

    build = Path(viser.__file__).parent / "client" / "build" / "index.html"
    req = urllib.request.Request(
        f"http://127.0.0.1:{relay_app}/viser/", headers={"Accept-Encoding": "gzip"}
    )
    with urllib.request.urlopen(req, timeout=10) as r:
        assert r.headers["Content-Type"].startswith("text/html")
        assert gzip.decompress(r.read()) == build.read_bytes()
    for bad in ("/viser/../pyproject.toml", "/viser/%2e%2e/pyproject.toml", "/viser/nope.js"):
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(f"http://127.0.0.1:{relay_app}{bad}", timeout=10)
        assert err.value.code == 404


def test_relay_echoes_the_version_subprotocol_and_relays_bytes(
    scene: LabScene, relay_app: int
) -> None:
    import viser
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed, InvalidStatus

    scene.set_map(load_map("tmaze"))
    scene.update(snapshot(1))
    assert scene.wait_idle()
    proto = f"viser-v{viser.__version__}"
    url = f"ws://127.0.0.1:{relay_app}/viser/ws"

    async def session() -> tuple[str | None, int]:
        async with connect(f"{url}?token=s3cret", subprotocols=[proto]) as ws:  # type: ignore[list-item]
            first = await asyncio.wait_for(ws.recv(), timeout=10)
            return ws.subprotocol, len(first)

    chosen, size = asyncio.run(session())
    assert chosen == proto and size > 0  # viser's scene replay arrives as bytes

    async def refused(target: str, protocols: list[str]) -> str:
        try:
            async with connect(target, subprotocols=protocols) as ws:  # type: ignore[arg-type]
                await asyncio.wait_for(ws.recv(), timeout=10)
        except ConnectionClosed as exc:
            return f"closed {exc.rcvd.code if exc.rcvd else None}"
        except InvalidStatus as exc:
            return f"status {exc.response.status_code}"
        return "accepted"

    assert asyncio.run(refused(url, [proto])) in ("closed 1008", "status 403")  # no token
    # A client of another viser version is turned away by viser itself (1002).
    assert asyncio.run(refused(f"{url}?token=s3cret", ["viser-v0.0.1"])).startswith("closed")


def test_presentation_locks_the_top_down_view(scene: LabScene, tmp_path: Path) -> None:
    """``POST /api/scene/view`` (the lab's presentation mode) ticks the scene's top-down box
    again after a user unticked it; without a live scene it is a 409, false a 422."""
    from fastapi.testclient import TestClient
    from soda_lab.app import create_app

    scene._panel.top_down.value = False  # a viewer chose the free orbit
    app = create_app(tmp_path / "lab", scene=scene)
    with TestClient(app) as client:
        r = client.post("/api/scene/view", json={"top_down": True})
        assert r.status_code == 200 and r.json() == {"top_down": True}
        assert scene._panel.top_down.value is True
        bad = client.post("/api/scene/view", json={"top_down": False})
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "top_down"]
    with TestClient(create_app(tmp_path / "bare", scene=False)) as bare:
        assert bare.post("/api/scene/view", json={}).status_code == 409
