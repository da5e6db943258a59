"""Shared FastAPI dependencies as typed ``Annotated`` aliases (layer: backend app).

Authentication: ``Authorization: Bearer <access token | API token>`` or the browser's
``rehab_session`` cookie (HttpOnly, SameSite=strict). Authorisation: :func:`require` builds a
dependency for a set of roles and an API-token scope; object-level checks (a therapist's own
patients) live in :mod:`backend.app.access`.
"""

from __future__ import annotations

import datetime as dt
import enum
import uuid
from collections.abc import AsyncIterator, Callable, Coroutine
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.context import AppContext
from backend.app.db.models import ApiToken, AuthSession, Role, User, utcnow
from backend.app.security import (
    API_TOKEN_PREFIX,
    TokenError,
    decode_access_token,
    hash_api_token,
)
from backend.app.settings import Settings

COOKIE_NAME = "rehab_session"


# Dependencies that do no I/O are ``async def``: FastAPI runs a plain ``def`` dependency in the
# thread pool, and those hand-offs (about 0.3 ms each on the 2-vCPU target) were most of a
# request's time (benchmarks/service.py).


async def get_ctx(request: Request) -> AppContext:
    """The running application's context (built by the lifespan)."""
    ctx: AppContext = request.app.state.ctx
    return ctx


async def get_settings(request: Request) -> Settings:
    """The settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


SettingsDep = Annotated[Settings, Depends(get_settings)]
CtxDep = Annotated[AppContext, Depends(get_ctx)]


async def get_read_db(ctx: CtxDep) -> AsyncIterator[Session]:
    """A read session (writes go through ``ctx.db.writer()``). Opening one does no I/O (the
    connection is taken at the first query, in the route's thread); closing returns it."""
    with ctx.db.reader() as s:
        yield s


ReadDb = Annotated[Session, Depends(get_read_db)]


class Scope(enum.StrEnum):
    """What an API token may do (a password login may do everything its role may)."""

    READ = "read"
    WRITE = "write"
    CONTROL = "control"


class Via(enum.StrEnum):
    """How the caller authenticated."""

    PASSWORD = "password"
    API_TOKEN = "api_token"


@dataclass(frozen=True, slots=True)
class Principal:
    """The authenticated caller."""

    user_id: uuid.UUID
    username: str
    role: Role
    via: Via
    credential_id: str
    """The auth session's jti or the API token's id (the control lease is bound to it)."""
    scopes: frozenset[Scope]


_oauth2 = OAuth2PasswordBearer(tokenUrl="/api/auth/token", auto_error=False)

_UNAUTHORIZED = HTTPException(
    status.HTTP_401_UNAUTHORIZED,
    detail="not authenticated: log in (POST /api/auth/token) or send an API token",
    headers={"WWW-Authenticate": "Bearer"},
)


def authenticate(ctx: AppContext, db: Session, token: str | None) -> Principal | None:
    """The principal of a bearer token or cookie value, or None when it is not valid."""
    if not token:
        return None
    now = utcnow()
    if token.startswith(API_TOKEN_PREFIX):
        row = db.scalar(select(ApiToken).where(ApiToken.token_hash == hash_api_token(token)))
        if row is None or row.revoked or row.expires_at <= now:
            return None
        user = db.get(User, row.user_id)
        scopes = frozenset(Scope(s) for s in row.scopes.split(",") if s)
        via, cred = Via.API_TOKEN, str(row.id)
    else:
        try:
            claims = decode_access_token(ctx.secret_key, token)
        except TokenError:
            return None
        sess = db.get(AuthSession, claims.jti)
        if sess is None or sess.revoked or sess.expires_at <= now:
            return None
        user = db.get(User, claims.user_id)
        scopes = frozenset(Scope)
        via, cred = Via.PASSWORD, claims.jti
    if user is None or not user.active:
        return None
    return Principal(
        user_id=user.id,
        username=user.username,
        role=user.role,
        via=via,
        credential_id=cred,
        scopes=scopes,
    )


def get_principal(
    request: Request, ctx: CtxDep, db: ReadDb, bearer: Annotated[str | None, Depends(_oauth2)]
) -> Principal:
    """The authenticated caller, or 401."""
    p = authenticate(ctx, db, bearer or request.cookies.get(COOKIE_NAME))
    if p is None:
        raise _UNAUTHORIZED
    return p


PrincipalDep = Annotated[Principal, Depends(get_principal)]


def require(
    *roles: Role, scope: Scope = Scope.READ
) -> Callable[..., Coroutine[Any, Any, Principal]]:
    """A dependency: the caller has one of ``roles`` and (for API tokens) ``scope``; else 403."""

    async def dep(p: PrincipalDep) -> Principal:
        if p.role not in roles:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN,
                detail=f"the {p.role} role may not do this (needs {', '.join(roles)})",
            )
        if scope not in p.scopes:
            raise HTTPException(
                status.HTTP_403_FORBIDDEN, detail=f"this API token lacks the '{scope}' scope"
            )
        return p

    return dep


AnyUser = Annotated[Principal, Depends(require(*Role))]
Admin = Annotated[Principal, Depends(require(Role.ADMIN, scope=Scope.WRITE))]
AdminRead = Annotated[Principal, Depends(require(Role.ADMIN))]
Clinical = Annotated[Principal, Depends(require(Role.THERAPIST, Role.RESEARCHER))]
"""Reads clinical data (researchers: pseudonymised, read-only)."""
TherapistWrite = Annotated[Principal, Depends(require(Role.THERAPIST, scope=Scope.WRITE))]
TherapistControl = Annotated[Principal, Depends(require(Role.THERAPIST, scope=Scope.CONTROL))]


def expires_in(seconds: float) -> dt.datetime:
    """Now plus ``seconds`` (UTC)."""
    return utcnow() + dt.timedelta(seconds=seconds)
