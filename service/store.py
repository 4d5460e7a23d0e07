"""The session store: the one owner of session lifetime, TTL, the session cap and release."""

from __future__ import annotations

import asyncio
import time
import uuid
from collections import OrderedDict
from collections.abc import Callable

from sattn.service import logs, memory, rules
from sattn.service.metrics import Metrics
from sattn.service.rules import Limits
from sattn.service.session import Session
from sattn_client.errors import NotFound, ResourceExhausted

__all__ = ["SessionStore"]

_REMEMBER = 10_000  # released ids kept, to say "expired" rather than "unknown"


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
        """A new session: with a server-made id, or with the caller's (rules.check_session_id); a
        caller's id that is open already gives that session back (creating is idempotent)."""
        if session_id is not None:
            rules.check_session_id(session_id)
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
        rules.check_session_ref(session_id)
        s = self._sessions.get(session_id)
        if s is None:
            why = self._released.get(session_id) or "does not exist"
            raise NotFound(f"session_id: session {session_id!r} {why}", "session_id")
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
