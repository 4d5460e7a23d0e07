"""The SDK against a real server: both transports, sync and async, errors, healing."""

from __future__ import annotations

import asyncio
import importlib
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sattn_client
from sattn_client import AsyncClient, Client, Detection, Frame, InvalidArgument, NotFound, _wire

WINDOW = {"p1": [[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [1.2, 0.05]],
          "p2": [[3.0, 1.0], None, [2.6, 1.0]]}
ROOT = Path(__file__).resolve().parents[2]


def urls(server) -> list[str]:
    return [server.url, f"grpc://{server.target}"]


def test_the_same_window_gives_the_same_prediction_on_both_transports(server):
    preds = []
    for url in urls(server):
        with Client(url) as c:
            preds.append(c.predict(WINDOW, samples=2))
    for p in preds:
        assert [a.id for a in p.agents] == ["p1", "p2"]
        assert len(p.agents[0].samples) == 2 and set(p.agent("p1").attention) == {"p2"}
    np.testing.assert_allclose(preds[0].agent("p1").mean, preds[1].agent("p1").mean, atol=1e-6)
    arr = preds[0].agent("p1").as_numpy()
    assert arr["mean"].shape == (12, 2) and arr["samples"].shape == (2, 12, 2)


def test_async_clients_agree_with_sync(server):
    async def run() -> list:
        out = []
        for url in urls(server):
            async with AsyncClient(url) as c:
                out.append(await c.predict(WINDOW))
                async with await c.session() as s:
                    u = None
                    for k in range(5):
                        u = await s.push(0.1 * k, [("a", 0.1 * k, 0.0)])
                    assert u is not None and u.steps == 2
        return out

    a, b = asyncio.run(run())
    with Client(server.url) as c:
        ref = c.predict(WINDOW)
    for p in (a, b):
        np.testing.assert_allclose(p.agent("p2").mean, ref.agent("p2").mean, atol=1e-6)


def test_sessions_push_and_are_deleted_at_the_end(server):
    for url in urls(server):
        with Client(url) as c, c.session() as s:
            sid = s.session_id
            u = s.push(1.0, [("a", 0.0, 0.0), {"id": "b", "x": 1.0, "y": 0.0},
                             Detection("c", 2.0, 0.0)])
            assert u.session_id == sid and u.steps == 1 and len(u.prediction.agents) == 3
            assert [t.id for t in s.info().tracks] == ["a", "b", "c"]
        with Client(url) as c, pytest.raises(NotFound):
            c.get_session(sid)


def test_errors_are_typed_and_keep_the_message_and_field(server):
    for url in urls(server):
        with Client(url) as c:
            with pytest.raises(InvalidArgument, match=r"agents\[0\]\.positions\[0\]") as e:
                c.predict({"p1": [[float("nan"), 0.0]]})
            assert e.value.field == "agents[0].positions[0]" and e.value.code == "INVALID_ARGUMENT"
            with pytest.raises(NotFound, match="does not exist") as e:
                c.delete_session("nope")
            assert e.value.field == "session_id"


def test_a_stream_error_names_the_field(server):
    frames = [Frame(0.0, (Detection("a", 0.0, 0.0),)), Frame(0.4, (Detection("a", 2e4, 0.0),))]
    with Client(f"grpc://{server.target}") as c, pytest.raises(InvalidArgument) as e:
        list(c.stream(frames))
    assert e.value.field == "detections[0].x"


def test_grpc_stream_yields_one_update_per_frame(server):
    frames = [Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),)) for k in range(9)]
    with Client(f"grpc://{server.target}") as c:
        updates = list(c.stream(frames))
    assert [u.steps for u in updates] == [1, 1, 1, 1, 2, 2, 2, 2, 3]


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_a_session_deleted_behind_the_clients_back_heals(server, transport):
    url = server.url if transport == "rest" else f"grpc://{server.target}"

    def frames():
        for k in range(40):  # 4 s at 10 Hz
            if k == 20:  # the server forgets the session (as if it expired or restarted)
                assert server.run(_release(server, c_session.session_id))
            yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0), Detection("b", 2.0, 0.1 * k)))

    with Client(url) as c, c.session() as c_session:
        first = c_session.session_id
        updates = list(c_session.stream(frames()))
    assert len(updates) == 40 and c_session.healed == 1 and c_session.session_id != first
    healed = updates[-1]
    assert healed.session_id == c_session.session_id
    # the new session was rebuilt from the last 8 grid steps: it knows both tracks and predicts
    # a moving on at 1 m/s
    assert {a.id for a in healed.prediction.agents} == {"a", "b"}
    assert healed.steps >= 9
    assert abs(healed.prediction.agent("a").mean[0][0] - (healed.prediction.t0 + 0.4)) < 0.15


def _paced(server, box: dict, n: int = 60, at: int = 20):
    """Frames at 50 Hz (0.1 s apart in t); at frame `at` the server forgets the session."""
    for k in range(n):
        if k == at:
            assert server.run(_release(server, box["session"].session_id))
        time.sleep(0.02)
        yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0), Detection("b", 2.0, 0.1 * k)))


def _check_healed_stream(updates: list, session) -> None:
    assert len(updates) == 60 and session.healed == 1
    assert [u.t for u in updates] == pytest.approx([0.1 * k for k in range(60)])
    steps = [u.steps for u in updates]
    assert steps == sorted(steps[:20]) + sorted(steps[20:])  # in order within each session
    assert updates[-1].session_id == session.session_id and steps[-1] >= 9


def test_healing_a_live_stream_replays_before_any_newer_frame(server):
    # While the new session is rebuilt from history, the robot goes on sending: no newer frame
    # may reach the new session before the replay, and the caller sees no error.
    box: dict = {}
    with Client(f"grpc://{server.target}") as c, c.session() as s:
        box["session"] = s
        updates = list(s.stream(_paced(server, box)))
    _check_healed_stream(updates, s)


def test_healing_a_live_async_stream_replays_before_any_newer_frame(server):
    async def frames(box: dict):
        for f in _paced(server, box):
            await asyncio.sleep(0)
            yield f

    async def run() -> tuple[list, object]:
        box: dict = {}
        async with AsyncClient(f"grpc://{server.target}") as c, await c.session() as s:
            box["session"] = s
            return [u async for u in s.stream(frames(box))], s

    updates, s = asyncio.run(run())
    _check_healed_stream(updates, s)


async def _release(server, sid: str) -> bool:
    return bool(server.core.store.release(sid))


def test_a_restarted_server_is_healed_over(make_server):
    s = make_server()
    with Client(s.url) as c, c.session() as sess:
        for k in range(12):
            sess.push(0.1 * k, [("a", 0.1 * k, 0.0)])
        for sid in list(s.core.store._sessions):  # every session lost, as in a restart
            s.core.store.release(sid)
        u = sess.push(1.2, [("a", 1.2, 0.0)])
        assert sess.healed == 1 and u.steps >= 3


def test_unavailable_is_retried_then_raised(make_server):
    s = make_server()
    s.core.draining = True  # answers 503 / UNAVAILABLE to everything
    for url in (s.url, f"grpc://{s.target}"):
        with Client(url, reconnect_s=0.3, backoff_s=0.01) as c, pytest.raises(
                sattn_client.Unavailable):
            c.predict(WINDOW)
    assert s.metric('sattn_errors_total{kind="UNAVAILABLE"}') >= 6  # retried for 0.3 s
    s.core.draining = False


def test_public_names_are_exactly_all():
    names = {n for n in dir(sattn_client) if not n.startswith("_")}
    modules = {n for n in names if type(getattr(sattn_client, n)).__name__ == "module"}
    assert names - modules == set(sattn_client.__all__)
    for n in sattn_client.__all__:
        assert getattr(sattn_client, n).__doc__ or n in ("DT", "HORIZON", "OBS_LEN", "Point")
    assert importlib.import_module("sattn_client").__version__


def test_the_sdk_imports_without_torch():
    code = ("import sys; sys.modules['torch'] = None; import sattn_client; "
            "from sattn_client import Client; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_a_stream_survives_a_real_server_restart(engine):
    """As the async test below: the restart comes once frames 0-14 are answered, so that the
    open call itself breaks and the client must reconnect and heal."""
    from tests.service.conftest import Running, settings

    first = Running(settings(grace_s=0.5), engine)
    ports = {"http_port": first.service.http_port, "grpc_port": first.service.grpc_port}
    box = {"server": first}
    answered = threading.Event()

    def frames():
        for k in range(30):
            if k == 15:  # the server process goes away and a new one comes up on its ports
                assert answered.wait(30)
                box["server"].close()
                box["server"] = Running(settings(grace_s=0.5, **ports), engine)
            yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),))

    try:
        with Client(f"grpc://{first.target}", reconnect_s=20) as c:
            s = c.session()
            updates = []
            for u in s.stream(frames()):
                updates.append(u)
                if len(updates) == 15:
                    answered.set()
        assert len(updates) == 30 and s.healed == 1
        assert updates[-1].session_id == s.session_id and updates[-1].steps >= 3
        assert box["server"].core.store.get(s.session_id)
    finally:
        box["server"].close()


def test_an_async_stream_survives_a_real_server_restart(engine):
    """The restart comes while the stream is idle, every frame sent so far answered: the call
    fails, the client reconnects to the new server and heals the session from its history."""
    from tests.service.conftest import Running, settings

    first = Running(settings(grace_s=0.5), engine)
    ports = {"http_port": first.service.http_port, "grpc_port": first.service.grpc_port}
    box = {"server": first}

    def restart() -> None:
        box["server"].close()
        box["server"] = Running(settings(grace_s=0.5, **ports), engine)

    async def run():
        answered = asyncio.Event()

        async def frames():
            for k in range(30):
                if k == 15:  # once frames 0-14 are answered, the server goes away and a new
                    await answered.wait()  # one comes up on its ports (off the client's loop)
                    await asyncio.to_thread(restart)
                yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),))

        updates = []
        async with AsyncClient(f"grpc://{first.target}", reconnect_s=20) as c:
            s = await c.session()
            async for u in s.stream(frames()):
                updates.append(u)
                if len(updates) == 15:
                    answered.set()
        return updates, s

    try:
        updates, s = asyncio.run(run())
        assert len(updates) == 30 and s.healed == 1
        assert [u.t for u in updates] == pytest.approx([0.1 * k for k in range(30)])
        assert len({u.session_id for u in updates[:15]}) == 1
        assert updates[0].session_id != s.session_id  # the first server's session
        assert {u.session_id for u in updates[15:]} == {s.session_id}
        # the new session was rebuilt from the last 8 grid steps before frame 15
        assert updates[15].steps >= 3 and updates[-1].steps >= 5
        assert box["server"].core.store.get(s.session_id)  # it lives on the new server
    finally:
        box["server"].close()


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_the_sdk_proposes_a_random_session_id(server, scheme, monkeypatch):
    url = server.url if scheme == "http" else f"grpc://{server.target}"
    a, b = _wire.new_session_id(), _wire.new_session_id()
    assert a != b and len(a) == 32 and int(a, 16) >= 0  # 128 random bits, hex
    proposed = iter([f"proposed-{scheme}-1", f"proposed-{scheme}-2"])
    monkeypatch.setattr(_wire, "new_session_id", lambda: next(proposed))
    with Client(url) as c:  # the server takes the SDK's id (it would make its own otherwise)
        assert c.create_session() == f"proposed-{scheme}-1"
        assert server.core.peek_session(f"proposed-{scheme}-1") is not None
        with c.session() as sess:
            assert sess.session_id == f"proposed-{scheme}-2"
        assert c.create_session("mine-1") == "mine-1"


@pytest.mark.parametrize("status, error", [
    (502, sattn_client.Unavailable), (503, sattn_client.Unavailable),
    (504, sattn_client.DeadlineExceeded), (500, sattn_client.SattnError),
    (404, sattn_client.SattnError)])
def test_a_proxys_own_page_is_typed_by_its_status(status, error):
    """A page that is not ours (nginx's HTML): the gateway statuses become the errors the SDK
    retries or reports as ours are; any other status stays a plain SattnError, so that a proxy's
    404 page is not taken for a lost session."""
    with pytest.raises(sattn_client.SattnError) as got:
        _wire.http_decode("predict", status, b"<html><body>Bad Gateway</body></html>")
    assert type(got.value) is error and f"HTTP {status}" in str(got.value)


def test_our_problem_json_is_typed_by_its_code_not_its_status():
    """Even under a gateway status, which a proxy's own page would be typed by."""
    body = json.dumps({"code": "NOT_FOUND", "detail": "session 'x' does not exist",
                       "field": "session_id"}).encode()
    with pytest.raises(NotFound) as got:
        _wire.http_decode("get", 502, body)
    assert got.value.field == "session_id"


def test_closing_a_grpc_client_waits_for_grpcs_connectivity_poller(server):
    """Client.close lets grpc's poller thread stop before it closes the channel: a channel
    closed under the poller made that thread raise "Cannot monitor channel state: Channel
    closed!" (about 1 close in 150, right after connecting)."""
    for _ in range(3):
        c = Client(f"grpc://{server.target}")
        c.create_session()
        channel, polling_at_close = c._channel, []
        assert channel is not None and channel._connectivity_state.polling
        real_close = channel.close

        def close(channel=channel, seen=polling_at_close, real_close=real_close) -> None:
            seen.append(channel._connectivity_state.polling)
            real_close()

        channel.close = close  # type: ignore[method-assign]
        c.close()
        assert polling_at_close == [False]


class SilentProxy:
    """A TCP forwarder to a server's port. silence() stops it passing bytes on the connections
    open then, which stay open (a NAT that forgot them: nothing arrives, nothing fails); new
    connections are passed as before."""

    def __init__(self, port: int) -> None:
        self.upstream = port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.connections: list[Any] = []  # (client socket, server socket, silenced event)
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            server = socket.create_connection(("127.0.0.1", self.upstream))
            silent = threading.Event()
            self.connections.append((client, server, silent))
            for src, dst in ((client, server), (server, client)):
                threading.Thread(target=self._pipe, args=(src, dst, silent), daemon=True).start()

    @staticmethod
    def _pipe(src: Any, dst: Any, silent: Any) -> None:
        try:
            while data := src.recv(65536):
                if not silent.is_set():  # (silenced: read and dropped, so no side sees an error)
                    dst.sendall(data)
        except OSError:
            pass

    def silence(self) -> None:
        for _, _, silent in self.connections:
            silent.set()

    def close(self) -> None:
        self.listener.close()
        for client, server, _ in self.connections:
            client.close()
            server.close()


def test_a_stream_whose_connection_goes_silent_goes_on_over_a_new_one(server):
    """Halfway through a stream its connection stops carrying anything without closing: the
    SDK's keepalive ping goes unanswered, the stream is reopened on a new connection, and every
    frame is answered, in the same session. Without the pings it would wait for ever."""
    proxy = SilentProxy(server.service.grpc_port)
    got: list[Any] = []
    half = threading.Event()

    def frames():
        for k in range(20):
            if k == 10:
                assert half.wait(30)
                proxy.silence()
            yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),))

    def run() -> None:
        for u in s.stream(frames()):
            got.append(u)
            if len(got) == 10:
                half.set()

    try:
        with Client(f"grpc://127.0.0.1:{proxy.port}", reconnect_s=30, keepalive_s=1.0) as c:
            s = c.session()
            t = threading.Thread(target=run, daemon=True)
            t.start()
            t.join(30)
            assert not t.is_alive(), f"the stream hung after {len(got)} updates"
        assert len(got) == 20 and len(proxy.connections) >= 2
        assert s.healed == 0 and {u.session_id for u in got} == {s.session_id}
        assert got[-1].steps == 5
    finally:
        proxy.close()
