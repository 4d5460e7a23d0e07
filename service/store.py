"""The session store: the one owner of session lifetime, TTL, the session cap and release."""

from __future__ import annotations

import asyncio
import re
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable

from sattn.service import logs, memory
from sattn.service.metrics import Metrics
from sattn.service.session import Limits, Session
from sattn_client.errors import InvalidArgument, NotFound, ResourceExhausted
from sattn_client.types import MAX_ID_CHARS

__all__ = ["SessionStore"]

_REMEMBER = 10_000  # released ids kept, to say "expired" rather than "unknown"


SESSION_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")


def check_session_id(session_id: str) -> None:
    """A caller's session id: 1 to 64 of A-Z a-z 0-9 _ - (safe in a URL, a header, a hash)."""
    if not SESSION_ID.fullmatch(session_id):
        shown = session_id[:80]
        raise InvalidArgument(f"session_id: {shown!r} is not 1 to 64 characters of A-Z a-z 0-9 "
                              "_ -", "session_id")


class SessionStore:
    def __init__(
        self,
        limits: Limits,
        max_sessions: int,
        ttl_s: float,
        metrics: Metrics,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limits = limits
        self.max_sessions = max_sessions
        self.ttl_s = ttl_s
        self.metrics = metrics
        self.clock = clock
        self._sessions: dict[str, Session] = {}
        self._released: OrderedDict[str, str] = OrderedDict()  # id -> why
        self.released_since_trim = 0  # sessions whose memory may wait in the allocator

    def __len__(self) -> int:
        return len(self._sessions)

    def create(self, session_id: str | None = None) -> Session:
        """A new session: with a server-made id, or with the caller's (check_session_id); a
        caller's id that is open already gives that session back (creating is idempotent)."""
        if session_id is not None:
            check_session_id(session_id)
            if (old := self._sessions.get(session_id)) is not None:
                old.last_used = self.clock()
                return old
        if len(self._sessions) >= self.max_sessions:
            oldest = min(s.last_used for s in self._sessions.values())
            raise ResourceExhausted(
                f"{len(self._sessions)} sessions are open, MAX_SESSIONS = {self.max_sessions}; "
                "delete one or wait for idle ones to expire",
                retry_after_s=max(1.0, oldest + self.ttl_s - self.clock()))
        s = Session(session_id or uuid.uuid4().hex, self.limits, self.clock())
        self._released.pop(s.id, None)
        logs.event("created", s.id)
        self._sessions[s.id] = s
        self.metrics.sessions.set(len(self._sessions))
        return s

    def sessions(self) -> list[Session]:
        """The open sessions."""
        return list(self._sessions.values())

    def find(self, session_id: str) -> Session | None:
        """The live session, or None; its last use is left as it was."""
        return self._sessions.get(session_id)

    def get(self, session_id: str) -> Session:
        """The live session, marked as used now; NotFound for an unknown or released one."""
        if len(session_id) > MAX_ID_CHARS:  # (and no message repeats a huge id)
            raise InvalidArgument(f"session_id: {len(session_id)} characters, more than "
                                  f"MAX_ID_CHARS = {MAX_ID_CHARS}", "session_id")
        s = self._sessions.get(session_id)
        if s is None:
            why = self._released.get(session_id)
            msg = f"session_id: session {session_id!r} " + (why or "does not exist")
            raise NotFound(msg, "session_id")
        s.last_used = self.clock()
        return s

    def release(self, session_id: str, why: str = "was deleted") -> bool:
        """Forget a session; True if it was there (releasing twice is harmless)."""
        s = self._sessions.pop(session_id, None)
        if s is None:
            return False
        self.metrics.tracks.dec(s.tracks)
        self.released_since_trim += 1
        self._released[session_id] = why
        logs.event("expired" if why.startswith("expired") else "deleted", session_id, why=why)
        while len(self._released) > _REMEMBER:
            self._released.popitem(last=False)
        self.metrics.sessions.set(len(self._sessions))
        return True

    def reap(self) -> list[str]:
        """Release every session idle for the TTL and not busy with a frame; their ids."""
        now = self.clock()
        idle = [i for i, s in self._sessions.items()
                if now - s.last_used > self.ttl_s and not s.lock.locked()]
        gone = [i for i in idle if self.release(i, f"expired after {self.ttl_s:g} s idle")]
        self.metrics.evictions.inc(len(gone))
        return gone

    async def run_reaper(self) -> None:
        """Reap every quarter TTL (at most 1 s apart), until cancelled; then give the memory
        of released sessions back to the system (glibc would keep it: a session's state is
        about 0.3 MB at 10 pedestrians)."""
        while True:
            await asyncio.sleep(min(self.ttl_s / 4, 1.0))
            self.reap()
            if self.released_since_trim:
                self.released_since_trim = 0
                await asyncio.to_thread(memory.trim)

    def tracks_changed(self, s: Session, delta: int) -> None:
        """Session s now has `delta` more tracks (a running sum, not recounted per frame)."""
        if self._sessions.get(s.id) is s:  # (one released meanwhile was subtracted already)
            self.metrics.tracks.inc(delta)
