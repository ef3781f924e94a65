"""Schemathesis fuzzes every endpoint from the served OpenAPI schema: never a 5xx, never a
traceback or a server path, always a JSON error body on a 4xx, every status and body one the
schema declares. Bounded: a few examples per
operation, each also replayed on a real cell's id."""

from __future__ import annotations

import json

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from serve_helpers import TOKEN, auth  # noqa: E402

from binpick.config import Config  # noqa: E402

EXAMPLES = 6


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from fastapi.testclient import TestClient

    from binpick.serve.app import ServeSettings, create_app

    app = create_app(ServeSettings(Config(), TOKEN, tmp_path_factory.mktemp("fuzz"), max_cells=2))
    with TestClient(app, raise_server_exceptions=False) as client:
        cid = client.post("/cells", json={"policy": "naive"}, headers=auth()).json()["id"]
        yield app, client, cid


@pytest.fixture(scope="module")
def api_schema(served):
    app, _, _ = served
    return schemathesis.openapi.from_asgi("/openapi.json", app, headers=auth())


def _check(case, resp, where: str) -> None:
    from schemathesis.specs.openapi.checks import response_schema_conformance, status_code_conformance

    text = resp.content.decode("utf-8", errors="replace")
    assert resp.status_code < 500, f"{where}: {resp.status_code} {text[:300]}"
    assert "Traceback" not in text and "/work/" not in text and "site-packages" not in text, where
    if resp.status_code >= 400:
        assert set(json.loads(text)) == {"error", "detail"}, where
    # the answer is one the schema declares, in the declared shape
    case.validate_response(resp, checks=[status_code_conformance, response_schema_conformance])


def test_fuzz_every_endpoint(served, api_schema):
    _, _, cid = served
    ops = [r.ok() for r in api_schema.get_all_operations()]
    assert len(ops) >= 10  # every endpoint of the schema

    for op in ops:
        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
                  derandomize=True, database=None)
        def run(case) -> None:
            _check(case, case.call(headers=auth()), f"{case.method} {case.formatted_path}")
            if "cell_id" in (case.path_parameters or {}) and case.method != "DELETE":
                case.path_parameters["cell_id"] = cid  # the same request on a real cell
                _check(case, case.call(headers=auth()), f"{case.method} {case.formatted_path}")

        run()
