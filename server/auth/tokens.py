"""Bearer tokens: ``base64url(payload JSON) "." base64url(HMAC-SHA256(key, payload))``.

The payload is ``{"sub": user id, "ver": the user's token_version, "iat", "exp"}`` (Unix seconds).
Only the standard library: a token is checked by recomputing its MAC in constant time.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import time
from dataclasses import dataclass


class TokenError(Exception):
    """The token is malformed, forged or expired (the message says which)."""


@dataclass(frozen=True)
class TokenClaims:
    user_id: int
    version: int
    issued_at: int
    expires_at: int


def _b64(b: bytes) -> str:
    return base64.urlsafe_b64encode(b).rstrip(b"=").decode()


def _unb64(s: str) -> bytes:
    return base64.urlsafe_b64decode(s + "=" * (-len(s) % 4))


def _mac(key: bytes, payload: str) -> str:
    return _b64(hmac.new(key, payload.encode(), hashlib.sha256).digest())


def issue(
    key: bytes, user_id: int, version: int, ttl_s: float, *, now: float | None = None
) -> tuple[str, int]:
    """A signed token for ``user_id`` and its expiry (Unix seconds)."""
    iat = int(time.time() if now is None else now)
    exp = int(iat + ttl_s)
    body = json.dumps({"sub": user_id, "ver": version, "iat": iat, "exp": exp}, separators=(",", ":"))
    payload = _b64(body.encode())
    return f"{payload}.{_mac(key, payload)}", exp


def verify(key: bytes, token: str, *, now: float | None = None) -> TokenClaims:
    payload, sep, mac = token.partition(".")
    if not sep or not payload or not mac:
        raise TokenError("malformed token")
    if not hmac.compare_digest(mac, _mac(key, payload)):
        raise TokenError("invalid token signature")
    try:
        claims = json.loads(_unb64(payload))
        out = TokenClaims(int(claims["sub"]), int(claims["ver"]), int(claims["iat"]), int(claims["exp"]))
    except (ValueError, KeyError, TypeError) as exc:
        raise TokenError("malformed token") from exc
    if out.expires_at <= (time.time() if now is None else now):
        raise TokenError("token expired")
    return out
