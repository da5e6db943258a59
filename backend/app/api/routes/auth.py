"""Log-in (OAuth2 password flow + HttpOnly cookie), log-out, me, API tokens (layer: backend
app)."""

from __future__ import annotations

import datetime as dt
import secrets
import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.security import OAuth2PasswordRequestForm
from sqlalchemy import func, select

from backend.app import audit
from backend.app.access import not_found
from backend.app.api.convert import token_public as _token_public
from backend.app.db.models import ApiToken, AuthSession, User, utcnow
from backend.app.deps import (
    COOKIE_NAME,
    AnyUser,
    CtxDep,
    ReadDb,
    SelfService,
    Via,
    expires_in,
    short_read,
)
from backend.app.schemas.accounts import (
    ApiTokenCreate,
    ApiTokenCreated,
    ApiTokenPublic,
    PasswordChange,
    TokenPublic,
    UserPublic,
)
from backend.app.schemas.common import Message, errors
from backend.app.security import (
    TooBusyError,
    TooManyAttemptsError,
    hash_api_token,
    make_access_token,
    new_api_token,
)

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post(
    "/token",
    response_model=TokenPublic,
    responses=errors(401, 422, 429, 503),
    summary="Log in (OAuth2 password flow); also sets the browser's session cookie",
)
def login(
    request: Request,
    response: Response,
    form: Annotated[OAuth2PasswordRequestForm, Depends()],
    ctx: CtxDep,
) -> TokenPublic:
    """A short-lived access token (``expires_in_s``) for ``Authorization: Bearer``, and the same
    token in an HttpOnly, SameSite=strict cookie for the dashboard. User names are matched
    case-insensitively. Failed attempts slow down their own client for that account (and a
    client failing on many accounts), never the account's owner elsewhere (429 with
    Retry-After)."""
    client = request.client.host if request.client else "?"
    username = form.username[:64]
    try:
        ctx.limiter.check(username, client)
    except TooManyAttemptsError as exc:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail=f"too many failed log-ins from this address: {exc}",
            headers={"Retry-After": str(int(exc.retry_after_s) + 1)},
        ) from exc
    with ctx.db.reader() as s:
        user = s.scalars(
            select(User).where(func.lower(User.username) == username.lower()).limit(1)
        ).first()
        stored = user.password_hash if user is not None and user.active else None
    try:
        ok, new_hash = ctx.passwords.verify(stored, form.password[:256])
    except TooBusyError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, detail=str(exc)) from exc
    if not ok or user is None:
        ctx.limiter.failed(username, client)
        with ctx.db.writer() as s:
            audit.record(
                s,
                actor_id=None,
                actor=username,
                action="auth.login",
                outcome="failed",
                to_value={"client": client},
            )
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="wrong user name or password",
            headers={"WWW-Authenticate": "Bearer"},
        )
    ctx.limiter.succeeded(username, client)
    ttl = ctx.settings.access_token_ttl_s
    jti = secrets.token_urlsafe(24)
    expires = expires_in(ttl)
    with ctx.db.writer() as s:
        s.add(AuthSession(id=jti, user_id=user.id, expires_at=expires))
        if new_hash is not None:
            row = s.get(User, user.id)
            if row is not None:
                row.password_hash = new_hash
        audit.record(
            s,
            actor_id=user.id,
            actor=user.username,
            action="auth.login",
            to_value={"client": client},
        )
    token = make_access_token(ctx.secret_key, user_id=user.id, jti=jti, expires_at=expires)
    response.set_cookie(
        COOKIE_NAME,
        token,
        max_age=ttl,
        httponly=True,
        samesite="strict",
        secure=ctx.settings.cookie_secure,
        path="/",
    )
    return TokenPublic(access_token=token, expires_in_s=ttl, role=user.role)


@router.post("/logout", response_model=Message, responses=errors(401), summary="Log out (revoke)")
def logout(p: SelfService, ctx: CtxDep, response: Response) -> Message:
    """Revokes this access token (or this API token) and clears the cookie."""
    with ctx.db.writer() as s:
        if p.via is Via.PASSWORD:
            row = s.get(AuthSession, p.credential_id)
            if row is not None:
                row.revoked = True
        else:
            tok = s.get(ApiToken, uuid.UUID(p.credential_id))
            if tok is not None:
                tok.revoked = True
        audit.record(s, actor_id=p.user_id, actor=p.username, action="auth.logout")
    response.delete_cookie(COOKIE_NAME, path="/")
    return Message(message="logged out")


@router.get("/me", response_model=UserPublic, responses=errors(401), summary="Who am I")
@short_read
def me(p: SelfService, db: ReadDb) -> UserPublic:
    user = db.get(User, p.user_id)
    if user is None:
        raise not_found("user")
    return UserPublic.model_validate(user)


@router.post(
    "/password",
    response_model=Message,
    responses=errors(401, 403, 409, 422, 429, 503),
    summary="Change my own password",
)
def change_password(request: Request, body: PasswordChange, p: SelfService, ctx: CtxDep) -> Message:
    """Needs the current password and a password log-in (an API token cannot change it). The
    other log-ins of the user end; this one and the API tokens stay. Clears the requirement to
    choose a new password (the first start's printed one, an administrator's reset). A wrong
    current password counts as a failed log-in for the throttle."""
    if p.via is not Via.PASSWORD:
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="log in with a password to do this")
    client = request.client.host if request.client else "?"
    try:
        ctx.limiter.check(p.username, client)
    except TooManyAttemptsError as exc:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail=f"too many wrong passwords from this address: {exc}",
            headers={"Retry-After": str(int(exc.retry_after_s) + 1)},
        ) from exc
    with ctx.db.reader() as s:
        user = s.get(User, p.user_id)
        stored = user.password_hash if user is not None else None
    try:
        ok, _rehash = ctx.passwords.verify(stored, body.current_password)
        same, _ = ctx.passwords.verify(stored, body.new_password) if ok else (False, None)
    except TooBusyError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, detail=str(exc)) from exc
    if not ok:
        ctx.limiter.failed(p.username, client)
        with ctx.db.writer() as s:
            audit.record(
                s,
                actor_id=p.user_id,
                actor=p.username,
                action="user.password_change",
                outcome="failed",
                target=f"user {p.user_id}",
            )
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="the current password is wrong")
    ctx.limiter.succeeded(p.username, client)
    if same:
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail="the new password must differ from the current one"
        )
    new_hash = ctx.passwords.hash(body.new_password)
    with ctx.db.writer() as s:
        row = s.get(User, p.user_id)
        if row is None:
            raise not_found("user")
        was_required = row.password_change_required
        row.password_hash = new_hash
        row.password_change_required = False
        ended = 0
        for sess in s.scalars(
            select(AuthSession).where(
                AuthSession.user_id == p.user_id,
                AuthSession.revoked.is_(False),
                AuthSession.id != p.credential_id,
            )
        ):
            sess.revoked = True
            ended += 1
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="user.password_change",
            target=f"user {p.user_id}",
            to_value={"was_required": was_required, "other_logins_ended": ended},
        )
    return Message(message="Your password has been changed.")


@router.post(
    "/api-tokens",
    response_model=ApiTokenCreated,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 422),
    summary="Create a long-lived API token for scripts (shown once)",
)
def create_api_token(body: ApiTokenCreate, p: AnyUser, ctx: CtxDep) -> ApiTokenCreated:
    """Only a password log-in may create tokens (a token cannot mint tokens)."""
    if p.via is not Via.PASSWORD:
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="log in with a password to do this")
    token = new_api_token()
    days = body.ttl_days or ctx.settings.api_token_ttl_days
    with ctx.db.writer() as s:
        row = ApiToken(
            user_id=p.user_id,
            name=body.name,
            token_hash=hash_api_token(token),
            scopes=",".join(sorted(set(body.scopes))),
            expires_at=utcnow() + dt.timedelta(days=days),
        )
        s.add(row)
        s.flush()
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="api_token.create",
            target=f"api_token {row.id}",
            to_value={"scopes": row.scopes},
        )
        out = _token_public(row)
    return ApiTokenCreated(**out.model_dump(), token=token)


@router.get(
    "/api-tokens",
    response_model=list[ApiTokenPublic],
    responses=errors(401),
    summary="My API tokens",
)
@short_read
def list_api_tokens(p: AnyUser, db: ReadDb) -> list[ApiTokenPublic]:
    rows = db.scalars(select(ApiToken).where(ApiToken.user_id == p.user_id)).all()
    return [_token_public(t) for t in rows]


@router.delete(
    "/api-tokens/{token_id}",
    response_model=ApiTokenPublic,
    responses=errors(401, 404, 422),
    summary="Revoke one of my API tokens",
)
def revoke_api_token(token_id: uuid.UUID, p: AnyUser, ctx: CtxDep) -> ApiTokenPublic:
    with ctx.db.writer() as s:
        row = s.get(ApiToken, token_id)
        if row is None or row.user_id != p.user_id:
            raise not_found("api token")
        row.revoked = True
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="api_token.revoke",
            target=f"api_token {row.id}",
        )
        return _token_public(row)
