"""The accounts behind bearer tokens, remembered for a moment so a request needs no query to know its user.

A token is still verified on every request (signature and expiry: exact, no I/O); what is cached
is the account row it names — role, ``is_active``, ``token_version`` — which decides whether the
token still counts. Staleness is bounded two ways:

* **Exact within the server process.** Every change to an account through the API ends its entry
  (``invalidate`` in :mod:`server.auth.router`); a password change, a disabling or a role change
  bump ``token_version``, so the account's open tokens stop working at the next request.
* **``ttl_s`` across processes** (``PHRI_AUTH_CACHE_TTL_S``, default 2 s; 0 turns the cache off):
  an account changed by another process — a second server on the same database, a script — is
  seen at the latest ``ttl_s`` later. Only acceptances come from the cache: a token the cached
  row would refuse is checked against the database (:mod:`server.auth.dependencies`), so a stale
  entry can never lock out a fresh login.

A lookup that raced an invalidation is not stored (``generation``), so an entry is never older
than the last change this process made. The cached :class:`User` is detached from any database
session and shared by concurrent requests: read it, never change it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from server.auth.models import User

MAX_ENTRIES = 10_000


class UserCache:
    def __init__(self, ttl_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.ttl_s = ttl_s
        self._clock = clock
        self._entries: dict[int, tuple[float, User]] = {}
        self._lock = threading.Lock()
        self._generation = 0

    @property
    def generation(self) -> int:
        """Read before looking an account up; hand it to :meth:`put` with the result."""
        return self._generation

    def get(self, user_id: int) -> User | None:
        entry = self._entries.get(user_id)
        if entry is None:
            return None
        expires, user = entry
        if self._clock() >= expires:
            with self._lock:
                if self._entries.get(user_id) is entry:
                    del self._entries[user_id]
            return None
        return user

    def put(self, user: User, generation: int) -> None:
        """Remember ``user`` unless an invalidation happened since ``generation`` was read."""
        if self.ttl_s <= 0:
            return
        with self._lock:
            if generation != self._generation:
                return
            if len(self._entries) >= MAX_ENTRIES:
                self._entries.clear()
            self._entries[user.id] = (self._clock() + self.ttl_s, user)

    def invalidate(self, user_id: int | None = None) -> None:
        """Forget one account (or all): the next request reads it from the database."""
        with self._lock:
            self._generation += 1
            if user_id is None:
                self._entries.clear()
            else:
                self._entries.pop(user_id, None)
