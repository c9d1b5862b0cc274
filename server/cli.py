"""``soda serve``: the web lab on one port (registered through the ``soda.commands`` group).

    soda serve [--host 127.0.0.1] [--port 8000] [--data DIR] [--token T]
               [--max-runs N] [--checkpoint-every S] [--allow-host NAME ...]

Bound to 127.0.0.1 unless told otherwise; any other host needs an access token (``--token``,
else one is generated and printed) that every request must carry. The port is bound before
anything starts, so a busy port fails at once with a clear message (uvicorn is handed the
bound socket: no race, and never a silent move to another port). One uvicorn worker, no
reload: the run manager and the viser scene live in this one process. Requests for another
host name than the bound address's, loopback's or ``--allow-host``'s are refused
(``soda_lab.security``).
"""

from __future__ import annotations

import argparse
import os
import secrets
import socket
import sys
from pathlib import Path

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="the web lab: runs, live scene, REST API, on one port")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    p.add_argument(
        "--data",
        type=Path,
        default=Path(os.environ.get("SODA_DATA") or "soda-data"),
        help="data folder (default $SODA_DATA or ./soda-data; its maps/ are the user maps, "
        "which every soda command finds by name when run with the same SODA_DATA)",
    )
    p.add_argument(
        "--token",
        default=None,
        help="access token every request must carry (generated when --host is not loopback)",
    )
    p.add_argument(
        "--max-runs",
        type=int,
        default=None,
        help="most runs with a live worker at once (default: the number of cores)",
    )
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=30.0,
        metavar="S",
        help="seconds between two scheduled checkpoints of a run (default 30)",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="also answer requests for this host name (repeatable; '*': any). Served by "
        "default: 127.0.0.1, localhost, ::1 and the --host address with this machine's names",
    )
    p.add_argument("--no-scene", action="store_true", help="no live viser scene")
    p.add_argument(
        "--scene-hz",
        type=float,
        default=30.0,
        metavar="HZ",
        help="most scene updates per second sent to viewers (default 30; lower it on a slow link)",
    )
    p.set_defaults(func=cmd_serve)


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening-ready socket on (host, port); OSError with a clear message if busy."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP, not 0: asyncio only sets TCP_NODELAY on sockets whose proto says TCP, and
    # without it every keep-alive request waited ~45 ms for Nagle (measured: 45 vs 1 ms).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    # As uvicorn does: reuse TIME_WAIT ports, but a port someone listens on stays refused.
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(
            f"cannot listen on {host}:{port}: {exc.strerror or exc} (is another server using it? pick another --port)"
        ) from None
    # Listen now, so a client that reads the printed URL is queued by the kernel while the
    # app starts (viser, the store) instead of refused (seen in a loaded test run).
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn
    from soda_lab.app import create_app

    if not 0 <= args.port <= 65535:
        print(f"soda: error: --port must be 0-65535, got {args.port}", file=sys.stderr)
        return 2
    token = args.token
    if args.host not in LOOPBACK and not token:
        token = secrets.token_urlsafe(24)
    try:
        sock = bind_socket(args.host, args.port)
    except OSError as exc:
        print(f"soda: error: {exc}", file=sys.stderr)
        return 2
    if not 0 < args.scene_hz <= 120:
        print(
            f"soda: error: --scene-hz must be in (0, 120], got {args.scene_hz:g}", file=sys.stderr
        )
        sock.close()
        return 2
    port = sock.getsockname()[1]
    from soda_lab.security import default_allowed_hosts

    app = create_app(
        args.data,
        token=token,
        allowed_hosts=default_allowed_hosts(args.host, args.allow_host),
        scene=not args.no_scene,
        max_concurrent=args.max_runs,
        checkpoint_every_s=args.checkpoint_every,
        scene_hz=args.scene_hz,
    )
    shown = f"[{args.host}]" if ":" in args.host else args.host
    url = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
    print(f"SODA Lab on {url}  (data: {Path(args.data).resolve()})", flush=True)
    if token:
        print(f"access token: {token}", flush=True)
    config = uvicorn.Config(
        app,
        log_level="warning",
        workers=1,
        reload=False,
        lifespan="on",
        timeout_graceful_shutdown=3,  # open event streams must not hold the exit
    )
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl-C once it has shut the app down
        pass
    finally:
        app.state.close()
        sock.close()
    return 0
