"""``CurrentUser`` (a valid bearer token of an active account) and ``AdminUser``."""

from __future__ import annotations

from typing import Annotated

from argon2 import PasswordHasher
from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.auth import tokens
from server.auth.models import User
from server.deps import DbDep
from server.errors import Forbidden, Unauthorized

bearer = HTTPBearer(auto_error=False, description="The `access_token` from `POST /api/v1/auth/login`.")


async def get_hasher(request: Request) -> PasswordHasher:
    return request.app.state.hasher


def get_current_user(
    request: Request,
    db: DbDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> User:
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise Unauthorized("missing bearer token: log in at POST /api/v1/auth/login")
    try:
        claims = tokens.verify(request.app.state.secret_key, credentials.credentials)
    except tokens.TokenError as exc:
        raise Unauthorized(str(exc)) from exc
    user = db.get(User, claims.user_id)
    if user is None or not user.is_active or user.token_version != claims.version:
        raise Unauthorized("token no longer valid: log in again")
    if request.method not in ("GET", "HEAD", "OPTIONS"):
        # End this read's transaction: on SQLite a writing request's transaction (and its write
        # lock) then starts at the service's first statement, not here.
        db.commit()
    return user


CurrentUser = Annotated[User, Depends(get_current_user)]
HasherDep = Annotated[PasswordHasher, Depends(get_hasher)]


async def require_admin(user: CurrentUser) -> User:
    if user.role != "admin":
        raise Forbidden("this needs an admin account")
    return user


AdminUser = Annotated[User, Depends(require_admin)]
