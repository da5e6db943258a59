"""The domain's exceptions are answered in one place (``backend.app.api.errors``), and each
session transition is its own route (no catch-all ``/{action}``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi import FastAPI, HTTPException
from fastapi.testclient import TestClient

from backend.app.api.errors import DOMAIN_ERRORS, install_domain_error_handlers, message_of
from backend.app.main import create_app
from backend.app.outcome_measures import NoMovementError
from backend.app.robot import RobotUnavailableError
from backend.app.schemas.stiffness import ViolationOut
from backend.app.services.errors import (
    InfeasiblePrescriptionError,
    InvalidInputError,
    NotPermittedError,
)
from backend.app.sessions import ACTIONS, SessionConflictError
from backend.app.validation_runs import ValidationConflictError
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription

_VIOLATION = ViolationOut(
    limit="force_max", joint=None, value=60.0, bound=40.0, unit="N", message="60 N exceeds 40 N"
)


def _app_raising(exc: Exception) -> TestClient:
    app = FastAPI()
    install_domain_error_handlers(app)

    @app.get("/sync")
    def sync_route() -> None:
        raise exc

    @app.get("/async")
    async def async_route() -> None:
        raise exc

    return TestClient(app)


@pytest.mark.parametrize(
    ("exc", "code"),
    [
        (NotPermittedError("only a therapist with control may do this"), 403),
        (SessionConflictError("cannot start a session that is created"), 409),
        (ValidationConflictError("a validation run is running"), 409),
        (InvalidInputError("the displacement must not be zero"), 422),
        (RobotUnavailableError("the robot is disabled (REHAB_ROBOT=disabled)"), 503),
    ],
    ids=lambda v: type(v).__name__ if isinstance(v, Exception) else str(v),
)
def test_each_domain_error_is_its_status_with_its_message(exc: Exception, code: int) -> None:
    c = _app_raising(exc)
    for path in ("/sync", "/async"):
        r = c.get(path)
        assert r.status_code == code, r.text
        assert r.json() == {"detail": str(exc)}


def test_an_infeasible_prescription_is_a_409_with_its_violations() -> None:
    r = _app_raising(InfeasiblePrescriptionError("nothing was changed", [_VIOLATION])).get("/sync")
    assert r.status_code == 409
    assert r.json() == {
        "detail": {"message": "nothing was changed", "violations": [_VIOLATION.model_dump()]}
    }


def test_no_movement_is_a_409_that_says_what_to_do() -> None:
    r = _app_raising(NoMovementError("the recording has no exercise movement")).get("/sync")
    assert (r.status_code, r.json()) == (
        409,
        {
            "detail": "no outcome measures: the recording has no exercise movement "
            "(run an exercise first)"
        },
    )


def test_a_subclass_is_answered_as_its_base() -> None:
    class LeaseLostError(SessionConflictError):
        pass

    r = _app_raising(LeaseLostError("another client holds the lease")).get("/sync")
    assert (r.status_code, r.json()) == (409, {"detail": "another client holds the lease"})


def test_every_status_in_the_table_is_an_error_status() -> None:
    assert all(400 <= code < 600 for code in DOMAIN_ERRORS.values())
    assert {SessionConflictError, RobotUnavailableError} <= set(DOMAIN_ERRORS)


def test_message_of_says_the_refusal_in_one_line() -> None:
    infeasible = InfeasiblePrescriptionError("nothing was changed", [_VIOLATION, _VIOLATION])
    assert message_of(infeasible) == "nothing was changed; 60 N exceeds 40 N; 60 N exceeds 40 N"
    assert message_of(SessionConflictError("the lease ran out")) == "the lease ran out"
    assert message_of(HTTPException(404, detail="session not found")) == "session not found"
    assert message_of(HTTPException(409, detail={"message": "refused"})) == "refused"


def test_each_transition_is_its_own_route(tmp_path: Path) -> None:
    paths = create_app(make_settings(tmp_path)).openapi()["paths"]
    assert not any("{action}" in p for p in paths)
    for action, (allowed, target) in ACTIONS.items():
        op = paths[f"/api/sessions/{{session_id}}/{action}"]["post"]
        assert action in op["summary"]
        assert str(target) in op["summary"]
        assert all(str(a) in op["summary"] for a in allowed)
        assert {"404", "409", "503"} <= set(op["responses"])
    ids = [op["operationId"] for p in paths.values() for op in p.values()]
    assert len(ids) == len(set(ids))


def test_an_unknown_transition_is_not_a_route(client: TestClient) -> None:
    h = add_user(client, "ther_routes", "therapist")
    pid = new_patient(client, h)
    rx = new_prescription(client, h, pid)
    sid = client.post(
        f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h
    ).json()["id"]
    assert client.post(f"/api/sessions/{sid}/fly", headers=h).status_code == 404
    # The routes after the transitions are reached (no catch-all in front of them).
    r = client.post(f"/api/sessions/{sid}/exercise/stop", headers=h)
    assert r.status_code == 409, r.text
    # With the robot disabled, a transition that needs it is the 503 with the port's message.
    r = client.post(f"/api/sessions/{sid}/calibrate", headers=h)
    assert r.status_code == 503, r.text
    assert r.json()["detail"], r.text
    r = client.post(f"/api/sessions/{sid}/start", headers=h)
    assert r.status_code == 409, r.text
    assert "allowed from: armed" in r.json()["detail"], r.text
