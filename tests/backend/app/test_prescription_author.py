"""Every prescription version says who saved it (the dashboard shows who changed what)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from tests.backend.app.conftest import add_user, new_patient, new_prescription


def test_versions_name_their_author(client: TestClient) -> None:
    h = add_user(client, "ther.author", "therapist")
    pid = new_patient(client, h)
    created = new_prescription(client, h, pid)
    assert created["created_by"] == "ther.author"
    new_prescription(client, h, pid, kx_n_per_m=900.0)
    listed = client.get(f"/api/patients/{pid}/prescriptions", headers=h).json()
    assert [(r["version"], r["created_by"]) for r in listed] in (
        [(1, "ther.author"), (2, "ther.author")],
        [(2, "ther.author"), (1, "ther.author")],
    )
