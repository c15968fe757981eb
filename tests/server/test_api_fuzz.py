"""Schemathesis against the running app (real uvicorn on 127.0.0.1) with an admin's
session: every documented operation, valid and invalid inputs, a bounded number of
examples each (``FUZZ_EXAMPLES`` per operation and mode), and no answer may be a 5xx.

Driven from one test with Hypothesis directly (schemathesis's own pytest plugin does
not load under this pytest version)."""

from __future__ import annotations

import logging
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error

from server.routes.study import attach_study
from server.study.service import StudyService
from tests.server.auth.helpers import bearer, login_token

log = logging.getLogger(__name__)

#: Examples per operation and generation mode: enough to hit NaN, huge ids, wrong
#: types and missing fields on every route, small enough for the regular test run.
FUZZ_EXAMPLES = 12

#: Operations left out: logging the admin out would only turn the rest into 401s; the
#: MJPEG stream never ends by itself (tested in test_app.py).
SKIP = {("POST", "/api/logout"), ("GET", "/api/camera.mjpg")}


def test_no_operation_answers_5xx(serve: Any) -> None:
    s = serve()
    app = s.server.server.config.app
    attach_study(app, StudyService(s.auth.db))
    schema = schemathesis.openapi.from_dict(app.openapi())
    schema.config.update(base_url=s.url)
    headers = bearer(login_token(s.auth, "admin"))
    failures: list[str] = []
    ran = 0
    for result in schema.get_all_operations():
        op = result.ok()
        log.info("fuzzing %s %s", op.method.upper(), op.path)
        if (op.method.upper(), op.path) in SKIP:
            continue
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):

            @settings(
                max_examples=FUZZ_EXAMPLES,
                deadline=None,
                suppress_health_check=list(HealthCheck),
                derandomize=True,
                database=None,
            )
            @given(case=op.as_strategy(generation_mode=mode))
            def check(case: Any) -> None:
                nonlocal ran
                ran += 1
                try:
                    case.call_and_validate(headers=headers, checks=[not_a_server_error], timeout=20)
                except AssertionError as e:
                    failures.append(f"{case.method} {case.formatted_path}: {e}"[:400])
                    raise

            try:
                check()
            except AssertionError:
                pass  # collected above: report every operation, not just the first
            except Unsatisfiable:
                assert mode is GenerationMode.NEGATIVE  # nothing to get wrong (no inputs)
    assert not failures, "\n".join(failures)
    assert ran >= 100, f"only {ran} cases ran"
