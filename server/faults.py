"""How the lab answers when the machine fails it: a full disk, a locked store, a bug.

``install(app)`` adds the exception handlers:

- **507 Insufficient Storage** for a full disk or quota (``OSError`` ENOSPC / EDQUOT, and
  SQLite's "database or disk is full"): ``{"detail": "no space left on device: ...",
  "message"}``. Nothing half-made is kept (``RunManager.create`` removes its row and folder),
  and the same request works again once space is freed.
- **503** while SQLite reports the store busy or locked (retry shortly).
- **500** for anything else, as JSON naming the exception's type (never a path or a
  traceback; the traceback goes to the server log).

``document_errors(app)`` puts the error answers into the OpenAPI schema: every operation
lists the 4xx it declares (plus 400 for a refused host, 403 for a cross-site request, 404
where its path names something, 405, 413 for a body over the limit, 422 where it takes
parameters or a body) with the JSON body
every error has (``ErrorBody``: ``detail`` plus ``message``; 422's ``detail`` is a list of
``{"loc", "msg", "type"}``).

``RateLimitedLog`` is the run manager's logger for failures that repeat every cycle (the
pump runs every 20 ms): the first of a kind is logged with its traceback, repeats within
``every_s`` seconds are only counted and reported with the next one logged.
"""

from __future__ import annotations

import errno
import logging
import sqlite3
import threading
import time
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

log = logging.getLogger("soda.server")

FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
NO_SPACE = "no space left on device"


def is_disk_full(exc: BaseException) -> bool:
    """True for a full disk or quota, from the OS or from SQLite."""
    if isinstance(exc, OSError) and exc.errno in FULL_ERRNOS:
        return True
    return isinstance(exc, sqlite3.OperationalError) and "full" in str(exc).lower()


def _json(status: int, message: str) -> JSONResponse:
    return JSONResponse({"detail": message, "message": message}, status_code=status)


def install(app: FastAPI) -> None:
    """The handlers of the module docstring."""

    async def on_os_error(request: Request, exc: Exception) -> JSONResponse:
        if is_disk_full(exc):
            log.error("%s %s: %s", request.method, request.url.path, exc)
            return _json(
                507,
                f"{NO_SPACE}: the lab's data folder is full, nothing was saved; free some disk space and try again",
            )
        if isinstance(exc, sqlite3.OperationalError) and any(
            w in str(exc) for w in ("locked", "busy")
        ):
            return _json(503, "the lab's store is busy: try again in a moment")
        return await on_error(request, exc)

    async def on_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return _json(500, f"internal error ({type(exc).__name__}): the server log has the details")

    app.add_exception_handler(OSError, on_os_error)
    app.add_exception_handler(sqlite3.OperationalError, on_os_error)
    app.add_exception_handler(Exception, on_error)


# -- the errors in the OpenAPI schema ---------------------------------------------------------


class ErrorBody(BaseModel):
    """Every 4xx and 5xx answer of the lab."""

    detail: str | list[dict[str, Any]] = Field(
        description="What is wrong; for 422 a list of {loc, msg, type}, one per field."
    )
    message: str | None = Field(None, description="The same in one human line.")


ERROR_TEXT = {
    400: "Bad request (a refused Host header, a body that cannot be read)",
    401: "Missing or wrong access token",
    403: "Refused: a cross-site request, or a built-in map",
    404: "Not found",
    405: "Method not allowed on this path (see Allow)",
    409: "Conflict with the current state (e.g. the run's status)",
    413: "Body too large (refused before it is read)",
    422: "Invalid parameters or body; detail lists each field",
    503: "Busy: try again shortly",
    504: "The worker did not answer in time",
    507: "No space left on device",
}
STATE_CHANGING = ("post", "put", "patch", "delete")


def document_errors(app: FastAPI, *, token: bool = False) -> None:
    """Make ``app.openapi()`` list the error answers (see the module docstring)."""
    plain_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = plain_openapi()
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        comps["ErrorBody"] = ErrorBody.model_json_schema(
            ref_template="#/components/schemas/{model}"
        )
        ref = {"$ref": "#/components/schemas/ErrorBody"}
        for path, ops in schema.get("paths", {}).items():
            if not path.startswith("/api/"):
                continue
            for method, op in ops.items():
                if not isinstance(op, dict) or "responses" not in op:
                    continue
                responses = op["responses"]
                codes = {400, 507, 503} | ({401} if token else set())
                if method in STATE_CHANGING:
                    codes |= {403, 413}
                if op.get("parameters") or op.get("requestBody"):
                    codes.add(422)
                if any(p.get("in") == "path" for p in op.get("parameters", ())):
                    codes.add(404)  # what the path names may not exist
                codes.add(405)
                codes |= {int(c) for c in responses if str(c).isdigit() and int(c) >= 400}
                for code in sorted(codes):
                    entry = responses.setdefault(str(code), {})
                    entry.setdefault("description", ERROR_TEXT.get(code, "Error"))
                    entry["content"] = {"application/json": {"schema": ref}}
        _multipart_without_null(schema)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _multipart_without_null(schema: dict[str, Any]) -> None:
    """A multipart form has no null: an optional field is one left out. FastAPI writes
    ``anyOf: [T, null]`` for ``X | None`` form fields; keep only ``T`` there (a client that
    sent the text "null" for a file or a number would be refused, rightly)."""
    comps = schema.get("components", {}).get("schemas", {})
    for ops in schema.get("paths", {}).values():
        for op in ops.values():
            content = op.get("requestBody", {}).get("content", {}) if isinstance(op, dict) else {}
            body = content.get("multipart/form-data", {}).get("schema", {})
            ref = body.get("$ref", "")
            target = comps.get(ref.rsplit("/", 1)[-1], {}) if ref else body
            for prop in target.get("properties", {}).values():
                options = [o for o in prop.get("anyOf", ()) if o.get("type") != "null"]
                if "anyOf" in prop and len(options) == 1:
                    del prop["anyOf"]
                    prop.update(options[0])


# -- logging that does not flood --------------------------------------------------------------


class RateLimitedLog:
    """A logger whose repeats of one message within ``every_s`` seconds are only counted."""

    def __init__(self, logger: logging.Logger, every_s: float) -> None:
        self.logger = logger
        self.every_s = every_s
        self._last: dict[str, tuple[float, int]] = {}  # message -> (last logged, repeats since)
        self._lock = threading.Lock()

    def _due(self, message: str) -> tuple[bool, int]:
        now = time.monotonic()
        with self._lock:
            last, repeats = self._last.get(message, (-1e18, 0))
            if now - last < self.every_s:
                self._last[message] = (last, repeats + 1)
                return False, 0
            self._last[message] = (now, 0)
            if len(self._last) > 1000:  # messages that carry ids: forget the old ones
                self._last = {message: (now, 0)}
            return True, repeats

    def exception(self, message: str) -> None:
        due, repeats = self._due(message)
        if due:
            more = f" (and {repeats} times more in the last {self.every_s:g} s)" if repeats else ""
            self.logger.exception(message + more)

    def warning(self, message: str) -> None:
        due, repeats = self._due(message)
        if due:
            more = f" (and {repeats} times more in the last {self.every_s:g} s)" if repeats else ""
            self.logger.warning(message + more)
