"""Users (admins only) (layer: backend app)."""

from __future__ import annotations

import uuid

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import not_found
from backend.app.api.convert import token_public as _token_public
from backend.app.db.models import ApiToken, AuthSession, Role, User
from backend.app.deps import Admin, AdminRead, CtxDep, ReadDb, short_read
from backend.app.schemas.accounts import ApiTokenPublic, UserCreate, UserPublic, UserUpdate
from backend.app.schemas.common import Message, errors

router = APIRouter(prefix="/users", tags=["users"])


@router.get("", response_model=list[UserPublic], responses=errors(401, 403), summary="List users")
@short_read
def list_users(_p: AdminRead, db: ReadDb) -> list[UserPublic]:
    return [UserPublic.model_validate(u) for u in db.scalars(select(User).order_by(User.username))]


@router.post(
    "",
    response_model=UserPublic,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 409, 422),
    summary="Create a user",
)
def create_user(body: UserCreate, p: Admin, ctx: CtxDep) -> UserPublic:
    password_hash = ctx.passwords.hash(body.password)
    with ctx.db.writer() as s:
        taken = select(User).where(func.lower(User.username) == body.username.lower())
        if s.scalars(taken).first() is not None:
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                detail="that user name is taken (user names do not distinguish case)",
            )
        u = User(
            username=body.username,
            password_hash=password_hash,
            role=body.role,
            password_change_required=body.password_change_required,
        )
        s.add(u)
        s.flush()
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="user.create",
            target=f"user {u.id}",
            to_value={
                "username": u.username,
                "role": str(u.role),
                "password_change_required": u.password_change_required,
            },
        )
        return UserPublic.model_validate(u)


@router.patch(
    "/{user_id}",
    response_model=UserPublic,
    responses=errors(401, 403, 404, 409, 422),
    summary="Change a user's role, password or active flag",
)
def update_user(user_id: uuid.UUID, body: UserUpdate, p: Admin, ctx: CtxDep) -> UserPublic:
    """Deactivating a user or changing the password revokes their log-ins and API tokens
    (re-activating does not bring them back). A password set here is a temporary one: its
    owner must choose their own at the next log-in, unless ``password_change_required`` is
    false."""
    new_hash = None if body.password is None else ctx.passwords.hash(body.password)
    with ctx.db.writer() as s:
        u = s.get(User, user_id)
        if u is None:
            raise not_found("user")
        if u.id == p.user_id and (body.active is False or body.role not in (None, Role.ADMIN)):
            raise HTTPException(
                status.HTTP_409_CONFLICT, detail="an admin cannot demote or deactivate themself"
            )
        before: dict[str, object] = {
            "role": str(u.role),
            "active": u.active,
            "password_change_required": u.password_change_required,
        }
        if body.role is not None:
            u.role = body.role
        if body.active is not None:
            u.active = body.active
        if new_hash is not None:
            u.password_hash = new_hash
            u.password_change_required = True
        if body.password_change_required is not None:
            u.password_change_required = body.password_change_required
        if new_hash is not None or body.active is False:
            _revoke_all(s, u.id)
        after: dict[str, object] = {
            "role": str(u.role),
            "active": u.active,
            "password_change_required": u.password_change_required,
        }
        if new_hash is not None:
            after["password"] = "reset"
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="user.update",
            target=f"user {u.id}",
            from_value=before,
            to_value=after,
        )
        return UserPublic.model_validate(u)


def _revoke_tokens(s: Session, user_id: uuid.UUID) -> int:
    """Revoke every API token of ``user_id`` (ORM rows, so the credential cache sees the
    change at once); how many were live."""
    rows = s.scalars(
        select(ApiToken).where(ApiToken.user_id == user_id, ApiToken.revoked.is_(False))
    ).all()
    for t in rows:
        t.revoked = True
    return len(rows)


def _revoke_all(s: Session, user_id: uuid.UUID) -> None:
    """Revoke every log-in and API token of ``user_id``."""
    for sess in s.scalars(select(AuthSession).where(AuthSession.user_id == user_id)):
        sess.revoked = True
    _revoke_tokens(s, user_id)


@router.delete(
    "/{user_id}/api-tokens",
    response_model=Message,
    responses=errors(401, 403, 404, 422),
    summary="Revoke all API tokens of a user",
)
def revoke_user_api_tokens(user_id: uuid.UUID, p: Admin, ctx: CtxDep) -> Message:
    """For a lost laptop or a leaked script: every API token of the user stops working at the
    next request. Their password log-ins stay (change the password to end those too)."""
    with ctx.db.writer() as s:
        u = s.get(User, user_id)
        if u is None:
            raise not_found("user")
        n = _revoke_tokens(s, user_id)
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="api_token.revoke_all",
            target=f"user {u.id}",
            to_value={"revoked": n},
        )
        name = u.username
    return Message(message=f"revoked {n} API token(s) of {name}")


@router.get(
    "/{user_id}/api-tokens",
    response_model=list[ApiTokenPublic],
    responses=errors(401, 403, 404, 422),
    summary="A user's API tokens",
)
@short_read
def list_user_api_tokens(user_id: uuid.UUID, _p: AdminRead, db: ReadDb) -> list[ApiTokenPublic]:
    """Newest first; revoked and expired ones included (their dates say which)."""
    if db.get(User, user_id) is None:
        raise not_found("user")
    rows = db.scalars(
        select(ApiToken).where(ApiToken.user_id == user_id).order_by(ApiToken.created_at.desc())
    ).all()
    return [_token_public(t) for t in rows]


@router.delete(
    "/{user_id}/api-tokens/{token_id}",
    response_model=ApiTokenPublic,
    responses=errors(401, 403, 404, 422),
    summary="Revoke one API token of a user",
)
def revoke_user_api_token(
    user_id: uuid.UUID, token_id: uuid.UUID, p: Admin, ctx: CtxDep
) -> ApiTokenPublic:
    with ctx.db.writer() as s:
        row = s.get(ApiToken, token_id)
        if row is None or row.user_id != user_id:
            raise not_found("API token")
        was_live = not row.revoked
        row.revoked = True
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="api_token.revoke",
            target=f"api_token {row.id}",
            from_value={"user": str(user_id), "revoked": not was_live},
            to_value={"revoked": True},
        )
        return _token_public(row)
