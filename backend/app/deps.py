"""Shared FastAPI dependencies as typed ``Annotated`` aliases (layer: backend app).

Authentication: ``Authorization: Bearer <access token | API token>`` or the browser's
``rehab_session`` cookie (HttpOnly, SameSite=strict). Authorisation: :func:`require` builds a
dependency for a set of roles and an API-token scope; object-level checks (a therapist's own
patients) live in :mod:`backend.app.access`.
"""

from __future__ import annotations

import datetime as dt
import functools
from collections.abc import AsyncIterator, Callable, Coroutine
from typing import Annotated, Any, ParamSpec, TypeVar

from fastapi import Depends, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.security import OAuth2PasswordBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.context import AppContext
from backend.app.db.models import ApiToken, AuthSession, Role, User, utcnow
from backend.app.inline import run_inline
from backend.app.principals import Principal as Principal
from backend.app.principals import PrincipalCache as PrincipalCache
from backend.app.principals import Scope as Scope
from backend.app.principals import Via as Via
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

_P = ParamSpec("_P")
_R = TypeVar("_R")


def short_read(fn: Callable[_P, _R]) -> Callable[_P, Coroutine[Any, Any, _R]]:
    """Make a short read-only route body run on the event loop (:func:`run_inline`: one piece
    of work per loop iteration) when its read session, the ``db: ReadDb`` parameter, is on
    SQLite; on PostgreSQL (network I/O) it runs in the thread pool, as a plain ``def`` route
    would.

    Why: on the 2-vCPU target the hop to the thread pool and back cost more than a short read
    itself. GET /patients with 20 closed-loop clients (``benchmarks/service.py``): 283 -> 600
    requests/s, service CPU per request 2.96 -> 1.55 ms.

    What a body given to it must be: a few indexed queries, no other wait, and a result that
    does not grow with the length of a session (a session's events, or a patient's sessions
    with their recording statistics, stay in the pool). A therapist's patient list (~25 us a
    row) is the longest one here. A WAL reader takes no lock that a writer holds, so a
    writer's commit never stalls the loop; the only write such a body may make is the audit
    row of an access denial (one short commit under the write lock, rare). The read session is
    closed before the answer is sent, so a request on the loop holds no pooled connection
    across an ``await`` (no pool exhaustion, however many clients): the body must return plain
    values or pydantic models, not ORM rows.
    """

    @functools.wraps(fn)
    async def route(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        db = kwargs.get("db")
        if not isinstance(db, Session):
            raise TypeError(f"{fn.__qualname__}: a short_read route takes its db: ReadDb by name")
        if db.get_bind().dialect.name != "sqlite":
            return await run_in_threadpool(fn, *args, **kwargs)

        def body() -> _R:
            try:
                return fn(*args, **kwargs)
            finally:
                db.close()

        return await run_inline(body)

    return route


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
    key = PrincipalCache.key(token)
    version = ctx.db.credentials_version  # before the reads: a change during them is seen
    cached = ctx.principals.get(key, version)
    if cached is not None:
        return cached
    now = utcnow()
    if token.startswith(API_TOKEN_PREFIX):
        row = db.scalar(select(ApiToken).where(ApiToken.token_hash == hash_api_token(token)))
        if row is None or row.revoked or row.expires_at <= now:
            return None
        user = db.get(User, row.user_id)
        scopes = frozenset(Scope(s) for s in row.scopes.split(",") if s)
        via, cred, expires_at = Via.API_TOKEN, str(row.id), row.expires_at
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
        via, cred, expires_at = Via.PASSWORD, claims.jti, min(sess.expires_at, claims.expires_at)
    if user is None or not user.active:
        return None
    principal = Principal(
        user_id=user.id,
        username=user.username,
        role=user.role,
        via=via,
        credential_id=cred,
        scopes=scopes,
        password_change_required=user.password_change_required,
    )
    ctx.principals.put(key, principal, version, expires_at)
    return principal


def _authenticate_fresh(ctx: AppContext, token: str) -> Principal | None:
    with ctx.db.reader() as s:
        return authenticate(ctx, s, token)


async def get_principal(
    request: Request, ctx: CtxDep, bearer: Annotated[str | None, Depends(_oauth2)]
) -> Principal:
    """The authenticated caller, or 401. A credential validated moments ago is answered from
    memory on the event loop; otherwise its rows are read in the thread pool."""
    token = bearer or request.cookies.get(COOKIE_NAME)
    if not token:
        raise _UNAUTHORIZED
    p = ctx.principals.get(PrincipalCache.key(token), ctx.db.credentials_version)
    if p is None:
        p = await run_in_threadpool(_authenticate_fresh, ctx, token)
    if p is None:
        raise _UNAUTHORIZED
    return p


PrincipalDep = Annotated[Principal, Depends(get_principal)]


PASSWORD_CHANGE_REQUIRED = HTTPException(
    status.HTTP_403_FORBIDDEN,
    detail="Choose a new password first: this one was given to you by someone else "
    "(at the first start or by an administrator). Nothing else is possible until then.",
    headers={"X-Password-Change-Required": "true"},
)
"""The answer to every request of a user who must change their password, except the password
change itself, who-am-I, log-out and the e-stop (anyone who is logged in may stop the arm)."""


def require(
    *roles: Role, scope: Scope = Scope.READ
) -> Callable[..., Coroutine[Any, Any, Principal]]:
    """A dependency: the caller has one of ``roles`` and (for API tokens) ``scope``; else 403."""

    async def dep(p: PrincipalDep) -> Principal:
        if p.password_change_required:
            raise PASSWORD_CHANGE_REQUIRED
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


async def _self_service(p: PrincipalDep) -> Principal:
    return p


SelfService = Annotated[Principal, Depends(_self_service)]
"""Any logged-in user, also one who must still change their password (who-am-I, log-out and
the password change itself)."""
Admin = Annotated[Principal, Depends(require(Role.ADMIN, scope=Scope.WRITE))]
AdminRead = Annotated[Principal, Depends(require(Role.ADMIN))]
Clinical = Annotated[Principal, Depends(require(Role.THERAPIST, Role.RESEARCHER))]
"""Reads clinical data (researchers: pseudonymised, read-only)."""
TherapistWrite = Annotated[Principal, Depends(require(Role.THERAPIST, scope=Scope.WRITE))]
TherapistControl = Annotated[Principal, Depends(require(Role.THERAPIST, scope=Scope.CONTROL))]


def expires_in(seconds: float) -> dt.datetime:
    """Now plus ``seconds`` (UTC)."""
    return utcnow() + dt.timedelta(seconds=seconds)
