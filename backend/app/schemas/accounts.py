"""Schemas of log-in, users and API tokens (layer: backend app edge)."""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

from backend.app.db.models import Role

Username = Annotated[
    str, StringConstraints(min_length=3, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
]
Password = Annotated[str, StringConstraints(min_length=12, max_length=256)]


class TokenPublic(BaseModel):
    """OAuth2 password-flow answer (the same token is also set as an HttpOnly cookie)."""

    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_in_s: int
    role: Role


class UserCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"username": "t.smith", "password": "correct horse battery", "role": "therapist"}
            ]
        },
    )

    username: Username
    password: Password
    role: Role
    password_change_required: Annotated[bool, Field(strict=True)] = Field(
        default=False,
        description="the new user must choose their own password at their first log-in",
    )


class UserUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"active": False}]})

    password: Password | None = None
    role: Role | None = None
    active: Annotated[bool, Field(strict=True)] | None = None
    password_change_required: Annotated[bool, Field(strict=True)] | None = Field(
        default=None,
        description="default with a new password: true (a reset password is a temporary one)",
    )


class PasswordChange(BaseModel):
    """A user's change of their own password."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"current_password": "the one I have now", "new_password": "a new long one"}
            ]
        },
    )

    current_password: Annotated[str, StringConstraints(min_length=1, max_length=256)]
    new_password: Password


class UserPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    username: str
    role: Role
    active: bool
    created_at: dt.datetime
    password_change_required: bool = False


class ApiTokenCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"name": "analysis notebook", "scopes": ["read"]}]},
    )

    name: Annotated[str, StringConstraints(min_length=1, max_length=100)]
    scopes: Annotated[
        list[Literal["read", "write", "control"]], Field(min_length=1, max_length=3)
    ] = ["read"]
    ttl_days: Annotated[int, Field(strict=True, ge=1, le=730)] | None = None


class ApiTokenPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: uuid.UUID
    name: str
    scopes: list[str]
    created_at: dt.datetime
    expires_at: dt.datetime
    revoked: bool


class ApiTokenCreated(ApiTokenPublic):
    """Only this answer shows the token itself; it is stored hashed."""

    token: str
