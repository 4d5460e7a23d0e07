"""The SDK's one core, without I/O: a session's programs driven by hand, and sessions that reach
their client through its public methods only, on a real server."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from sattn_client import AsyncClient, AsyncSession, Client, Detection, Frame, NotFound, Session
from sattn_client import _wire as w
from sattn_client.types import Prediction, SessionUpdate


def update(sid: str, t: float) -> SessionUpdate:
    return SessionUpdate(sid, t, 1, Prediction(t, 0.4, ()))


def test_a_push_that_meets_not_found_heals_by_the_programs_calls_alone():
    """The program says what to call; what came of each call is fed back: nothing else."""
    s = w.SessionCore(None, "old")
    for k in range(3):  # frames 0.4 s apart, answered: the history to replay
        steps = w.Steps(s.pushing(w.to_frame(0.4 * k, [("a", 0.4 * k, 0.0)])))
        assert next(steps) == w.Call("push", ("old", 0.4 * k, (Detection("a", 0.4 * k, 0.0),),
                                               0, 0, ()))
        steps.answer = update("old", 0.4 * k)
        assert list(steps) == [] and steps.result.t == 0.4 * k
    steps = w.Steps(s.pushing(Frame(1.2, (Detection("a", 1.2, 0.0),))))
    calls = []
    for call in steps:
        calls.append((call.method, call.args[:2]))
        if call.method == "push" and call.args[0] == "old":
            steps.error = NotFound("gone")
        elif call.method == "create_session":
            steps.answer = call.args[0]
        else:
            steps.answer = update(call.args[0], call.args[1])
    new = calls[1][1][0]
    assert calls == [("push", ("old", 1.2)), ("create_session", (new, "old")),
                     ("push", (new, 0.0)), ("push", (new, 0.4)), ("push", (new, 0.8)),
                     ("push", (new, 1.2))]
    assert s.session_id == new != "old" and s.healed == 1 and steps.result.t == 1.2


class PublicOnly:
    """A client that refuses any private member: what a session may use of it."""

    def __init__(self, client: Any) -> None:
        object.__setattr__(self, "client", client)

    def __getattr__(self, name: str) -> Any:
        assert not name.startswith("_"), f"a session used the client's private {name}"
        return getattr(object.__getattribute__(self, "client"), name)


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_sessions_use_only_their_clients_public_methods(server, scheme):
    # Session reached into Client._call, _once, _stub, _auth and _wait
    url = server.url if scheme == "http" else f"grpc://{server.target}"
    frames = [(0.1 * k, [("a", 0.1 * k, 0.0)]) for k in range(12)]

    def lose(sid: str) -> None:  # the server forgets the session, as after a restart
        async def release() -> bool:
            return bool(server.core.store.release(sid))
        assert server.run(release())

    with Client(url) as c:
        s = Session(PublicOnly(c), c.create_session())
        ups = [s.push(t, d) for t, d in frames[:6]]
        lose(s.session_id)
        ups += list(s.stream(frames[6:]))
        s.close()
    assert s.healed == 1 and len(ups) == 12 and ups[-1].session_id == s.session_id

    async def run() -> tuple[AsyncSession, list[SessionUpdate]]:
        async with AsyncClient(url) as c:
            s = AsyncSession(PublicOnly(c), await c.create_session())
            ups = [await s.push(t, d) for t, d in frames[:6]]
            lose(s.session_id)
            ups += [u async for u in s.stream(frames[6:])]
            await s.close()
            return s, ups

    s, ups = asyncio.run(run())
    assert s.healed == 1 and len(ups) == 12 and ups[-1].session_id == s.session_id
