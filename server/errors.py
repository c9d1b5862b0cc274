"""The lab's one error model: every error answer of the API has the same body.

::

    {"detail": str | [{"loc": [...], "msg": str, "type": str}, ...],
     "message": str,            # one human line
     "field": str}              # where the problem is one field: its path, e.g. "params.steps"

- 422 (a bad field): ``detail`` lists ``{loc, msg, type}`` like FastAPI's own validation
  errors (``loc`` starts with ``body``, ``path`` or ``query``), ``message`` joins them as
  ``"params.steps: must be >= 1; seed: ..."`` and ``field`` is the first one's path
  without that first element.
- any other status: ``detail`` and ``message`` are the same sentence.

Raise ``ApiError(status, message, loc)`` anywhere under a route (the app's handler answers
it); the run manager's ``RunError``, the store's ``MapConflict`` / ``MapFieldError`` and the
demo's ``DemoError`` are ``ApiError``\\ s. ``error_response`` / ``unprocessable`` build the
same answers for code that returns instead of raising.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from starlette.responses import JSONResponse

Loc = Sequence[str | int]


class ApiError(Exception):
    """An error answer: ``status``, a human ``message`` and, for one bad field, its ``loc``."""

    def __init__(self, status: int, message: str, loc: Loc | None = None) -> None:
        super().__init__(message)
        self.status = int(status)
        self.message = message
        self.loc = list(loc) if loc else None

    def body(self) -> dict[str, Any]:
        if self.status == 422:
            return validation_body([(self.loc or ["body"], self.message, "value_error")])
        body = error_body(self.message)
        if self.loc:
            body["field"] = field_path(self.loc)
        return body

    def response(self) -> JSONResponse:
        return JSONResponse(self.body(), status_code=self.status)


def field_path(loc: Loc) -> str:
    """``["body", "params", "steps"]`` -> ``"params.steps"`` (a bare location stays)."""
    parts = list(loc)
    return ".".join(str(p) for p in (parts[1:] if len(parts) > 1 else parts))


def error_body(message: str) -> dict[str, Any]:
    """The body of an error that is not about one field."""
    return {"detail": message, "message": message}


def validation_body(errors: Sequence[tuple[Loc, str, str]]) -> dict[str, Any]:
    """The body of a 422: one ``(loc, msg, type)`` per bad field."""
    detail = [{"loc": list(loc), "msg": msg, "type": kind} for loc, msg, kind in errors]
    parts = [f"{field_path(loc) or 'body'}: {msg}" for loc, msg, _ in errors]
    body: dict[str, Any] = {"detail": detail, "message": "; ".join(parts)}
    if errors:
        body["field"] = field_path(errors[0][0]) or "body"
    return body


def error_response(status: int, message: str, loc: Loc | None = None) -> JSONResponse:
    """``ApiError(status, message, loc)`` as a response."""
    return ApiError(status, message, loc).response()


def unprocessable(loc: Loc, msg: str) -> JSONResponse:
    """A 422 about one field."""
    return error_response(422, msg, loc)


def unprocessable_many(errors: Sequence[tuple[Loc, str]]) -> JSONResponse:
    """A 422 about several fields, in order."""
    body = validation_body([(loc, msg, "value_error") for loc, msg in errors])
    return JSONResponse(body, status_code=422)
