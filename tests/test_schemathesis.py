"""Schemathesis against the app's own ``/openapi.json`` (in process, ASGI): every operation,
every check: no 5xx, every status code and body as the schema documents them (errors
included: ``soda_lab.faults.ErrorBody``), content types and headers conformant, invalid data
refused, unsupported methods answered 405 with a matching ``Allow``.

One check is left out: ``positive_data_acceptance`` (ST202, "schema-valid request
rejected"). The lab's 422s for schema-valid data are its semantic checks, which a JSON
schema cannot state: a map name that must exist, an experiment's fixed map, a demo session
that must be open, a resolution that must suit the map's size. They are tested where they
live (``tests/test_api.py``, ``tests/test_editor_api.py``, ``tests/test_demo_api.py``).

Bounded: at most 20 generated examples per operation, no deadline per example (the host is
shared), one worker slot (runs that schemathesis manages to create wait queued behind the
first) and a 256 KiB upload limit. The module's fixture stops every worker at the end.

The schema is loaded when the module is imported (schemathesis' lazy ``from_fixture`` reads
a pytest attribute that pytest 9 no longer has), so the app is built then; it spawns no
worker until a test creates a run.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance
from soda_lab.app import create_app

_DATA = tempfile.mkdtemp(prefix="soda-schemathesis-")
_APP = create_app(
    _DATA,
    scene=False,
    max_concurrent=1,
    checkpoint_every_s=60,
    max_upload_bytes=256 * 1024,
    close_on_shutdown=False,  # schemathesis ends the lifespan after every operation's test
)
schema = schemathesis.openapi.from_asgi("/openapi.json", _APP)
# Also when the module is only collected (``--co``, ``-k`` elsewhere): no leftovers.
atexit.register(shutil.rmtree, _DATA, ignore_errors=True)
atexit.register(_APP.state.close)


@pytest.fixture(scope="module", autouse=True)
def _close_app():
    yield
    _APP.state.close()
    assert _APP.state.manager.live_pids() == []
    shutil.rmtree(_DATA, ignore_errors=True)


@schema.parametrize()
@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
)
def test_no_server_error_and_no_schema_violation(case):
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
