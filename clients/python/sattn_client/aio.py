"""The asyncio client: the same calls as Client, awaited; sessions heal the same way."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import AsyncIterable, AsyncIterator, Iterable
from typing import Any

import grpc
import httpx

from . import _wire as w
from .convert_pb import frame_to_pb, update_from_pb
from .errors import DeadlineExceeded, FailedPrecondition, NotFound, SattnError, Unavailable
from .proto import predictor_pb2_grpc as pb_grpc
from .types import Frame, Prediction, SessionInfo, SessionUpdate

__all__ = ["AsyncClient", "AsyncSession"]


class AsyncClient:
    """`AsyncClient("http://host:8000")` or `AsyncClient("grpc://host:50051")`; see Client."""

    def __init__(self, url: str, timeout: float | None = 10.0, reconnect_s: float = 30.0,
                 backoff_s: float = 0.1, api_key: str | None = None,
                 ca: str | None = None, keepalive_s: float = w.KEEPALIVE_S) -> None:
        self.target = w.Target(url)
        self._auth = w.auth_metadata(api_key)
        self.timeout, self.reconnect_s, self.backoff_s = timeout, reconnect_s, backoff_s
        self._http: httpx.AsyncClient | None = None
        self._channel: grpc.aio.Channel | None = None
        if self.target.is_grpc:
            self._channel = w.grpc_channel(self.target, ca, aio=True, keepalive_s=keepalive_s)
            self._stub = pb_grpc.PredictorStub(self._channel)
        else:
            self._http = httpx.AsyncClient(base_url=self.target.url, timeout=timeout,
                                    headers=w.http_headers(timeout, api_key),
                                    verify=w.http_verify(ca))

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._http is not None:
            await self._http.aclose()
        if self._channel is not None:
            await self._channel.close()

    async def _fetch(self, method: str, path: str, body: Any) -> tuple[httpx.Response, bytes]:
        assert self._http is not None
        async with self._http.stream(method, path, **w.http_body(body)) as r:
            body_read = w.CappedBody()
            async for chunk in r.aiter_bytes():
                body_read.add(chunk)
            return r, body_read.content

    async def _once(self, op: str, **kw: Any) -> Any:
        if self._http is not None:
            method, path, body = w.http_request(op, **kw)
            try:
                # (the whole call: httpx's timeout bounds each read, not a trickled answer)
                r, content = await asyncio.wait_for(self._fetch(method, path, body),
                                                    self.timeout)
            except TimeoutError as err:
                raise DeadlineExceeded(f"no whole answer within {self.timeout:g} s") from err
            except (httpx.TransportError, httpx.DecodingError) as err:
                raise w.http_transport_error(err) from err
            return w.http_decode(op, r.status_code, content, r.headers.get("retry-after"))
        name, req, meta = w.grpc_request(op, **kw)
        try:
            m = await getattr(self._stub, name)(req, timeout=self.timeout,
                                                metadata=meta + self._auth)
        except grpc.RpcError as err:
            raise w.grpc_error(err) from err
        return w.grpc_decode(op, m)

    async def _wait(self, budget: w.Budget, err: Unavailable) -> None:
        """As Client._wait."""
        delay = budget.next_delay()
        if delay is None:
            raise err
        ch = self._channel
        if ch is None or ch.get_state(try_to_connect=True) == grpc.ChannelConnectivity.READY:
            await asyncio.sleep(delay)
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ch.channel_ready(), delay)

    async def _call(self, op: str, **kw: Any) -> Any:
        budget = w.Budget(self.reconnect_s, self.backoff_s)
        while True:
            try:
                return await self._once(op, **kw)
            except Unavailable as err:
                await self._wait(budget, err)

    async def predict(self, window: w.WindowLike, samples: int = 0, modes: int = 0) -> Prediction:
        """As Client.predict."""
        return await self._call(
            "predict", window=w.to_window(window, samples, modes))

    async def create_session(self, session_id: str | None = None) -> str:
        """As Client.create_session."""
        return await self._call("create", session_id=session_id or w.new_session_id())

    async def get_session(self, session_id: str) -> SessionInfo:
        return await self._call("get", session_id=session_id)

    async def delete_session(self, session_id: str) -> None:
        await self._call("delete", session_id=session_id)

    async def push(self, session_id: str, t: float, detections: Iterable[w.DetectionLike],
                   samples: int = 0, modes: int = 0) -> SessionUpdate:
        return await self._call(
            "push", session_id=session_id, frame=w.to_frame(t, detections, samples, modes))

    async def session(self, session_id: str | None = None) -> AsyncSession:
        """A new session; `async with await client.session() as s:` deletes it at the end."""
        return AsyncSession(self, session_id or await self.create_session())


class AsyncSession:
    """As Session: heals on NOT_FOUND by replaying the last 8 grid steps."""

    def __init__(self, client: AsyncClient, session_id: str) -> None:
        self.client = client
        self.session_id = session_id
        self.healed = 0
        self._history = w.History()

    async def __aenter__(self) -> AsyncSession:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """As Session.close: one try."""
        with contextlib.suppress(SattnError):
            await self.client._once("delete", session_id=self.session_id)

    async def info(self) -> SessionInfo:
        return await self.client.get_session(self.session_id)

    async def push(self, t: float, detections: Iterable[w.DetectionLike],
                   samples: int = 0, modes: int = 0) -> SessionUpdate:
        return await self._push(w.to_frame(t, detections, samples, modes))

    async def _push(self, frame: Frame) -> SessionUpdate:
        try:
            u: SessionUpdate = await self.client._call(
                "push", session_id=self.session_id, frame=frame)
        except NotFound:
            await self._heal()
            try:
                u = await self.client._call("push", session_id=self.session_id, frame=frame)
            except NotFound:  # (as Session._push)
                await self.close()
                raise
        self._history.add(frame)
        return u

    async def _heal(self) -> None:
        self.session_id = await self.client._call("create", session_id=w.new_session_id(),
                                                  heals=self.session_id)
        self.healed += 1
        for f in self._history.replay():
            with contextlib.suppress(SattnError):
                await self.client._call("push", session_id=self.session_id, frame=f)

    async def _resend(self, frame: Frame) -> SessionUpdate:
        """As Session._resend."""
        try:
            return await self._push(frame)
        except FailedPrecondition:
            info = await self.info()
            if info.prediction is None:
                raise
            self._history.add(frame)
            return SessionUpdate(info.session_id, frame.t, info.steps, info.prediction)

    async def stream(self, frames: AsyncIterable[Frame] | Iterable[Frame],
                     ) -> AsyncIterator[SessionUpdate]:
        """As Session.stream: one update per frame, in order (gRPC: a bidirectional stream that
        heals and reconnects; REST: pushes)."""
        if not self.client.target.is_grpc:
            async for f in _aiter(frames):
                yield await self._push(f)
            return
        feed = _AsyncFeed(_aiter(frames))
        budget = w.Budget(self.client.reconnect_s, self.client.backoff_s)
        timeout = self.client.timeout
        while True:
            call = self.client._stub.StreamFrames(
                feed.requests(self.session_id),
                metadata=((w.SESSION_HEADER, self.session_id), *self.client._auth))
            fired: list[bool] = []
            watchdog = None if timeout is None else asyncio.ensure_future(
                _watch(call, feed, timeout, fired))
            refused: list[Frame] = []
            lost: list[Frame] = []
            try:
                async for m in call:
                    f = feed.answered()
                    err = w.update_error(m)
                    if err is None:
                        budget.reset()
                        self._history.add(f)
                        yield update_from_pb(m)
                    elif isinstance(err, NotFound | Unavailable):
                        refused = [f]
                        break
                    else:
                        raise err
                else:
                    if feed.error is not None:
                        raise feed.error
                    if feed.finished and feed.waiting_since() is None:
                        return
                    await self.client._wait(budget, Unavailable("the stream ended early"))
            except (grpc.RpcError, asyncio.CancelledError) as rpc:
                if fired:  # (grpc.aio ends a cancelled call's iteration with CancelledError)
                    raise DeadlineExceeded(f"no update for a frame within {timeout:g} s"
                                           ) from rpc
                if isinstance(rpc, asyncio.CancelledError):
                    raise
                if feed.error is not None:
                    raise feed.error from None
                e = w.stream_error(rpc)
                if not isinstance(e, Unavailable):
                    raise e from rpc
                await self.client._wait(budget, e)
            finally:
                if watchdog is not None:
                    watchdog.cancel()
                lost += feed.close()
                call.cancel()
            for f in refused:
                yield await self._push(f)
            for f in lost:
                yield await self._resend(f)
            if refused or lost:
                budget.reset()


class _AsyncFeed:
    """As client._Feed, for one event loop: a frame pulled for a closed call waits for the
    next one, so that no frame reaches a session before older ones; an exception of the
    caller's frames ends the requests and is kept in `error`."""

    def __init__(self, frames: AsyncIterator[Frame]) -> None:
        self._frames = frames
        self._pull = asyncio.Lock()
        self._epoch = 0
        self._sent: deque[tuple[Frame, float]] = deque()
        self._kept: deque[Frame] = deque()
        self._pulling: asyncio.Future[Frame | None] | None = None
        self.finished = False
        self.error: Exception | None = None

    async def requests(self, session_id: str) -> AsyncIterator[Any]:
        epoch = self._epoch
        while True:
            async with self._pull:
                if epoch != self._epoch:
                    return
                if self._kept:
                    f = self._kept.popleft()
                else:
                    if (got := await self._next()) is None:
                        return
                    f = got
                    if epoch != self._epoch:
                        self._kept.appendleft(f)
                        return
                self._sent.append((f, time.monotonic()))
            yield frame_to_pb(f, session_id)

    async def _next(self) -> Frame | None:
        """The next frame (None at the end, or when the caller's frames raised). A call
        cancelled while it waits leaves the pull running, for the next call to take its
        frame."""
        if self._pulling is None:
            self._pulling = asyncio.ensure_future(anext(self._frames, None))
        try:
            f = await asyncio.shield(self._pulling)  # (cancelled: the pull, done or not, stays)
        except Exception as err:  # noqa: BLE001  (the caller's, raised by stream)
            self._pulling = None
            self.error, self.finished = err, True
            return None
        self._pulling = None
        if f is None:
            self.finished = True
        return f

    def answered(self) -> Frame:
        if not self._sent:
            raise SattnError("the server sent an update that answers no frame")
        return self._sent.popleft()[0]

    def waiting_since(self) -> float | None:
        return self._sent[0][1] if self._sent else None

    def close(self) -> list[Frame]:
        self._epoch += 1
        lost = [f for f, _ in self._sent]
        self._sent.clear()
        return lost


async def _watch(call: Any, feed: _AsyncFeed, timeout: float, fired: list[bool]) -> None:
    """As client._Watchdog: cancels the call once a frame has waited `timeout` s."""
    while True:
        await asyncio.sleep(min(0.05, timeout / 4))
        since = feed.waiting_since()
        if since is not None and time.monotonic() - since > timeout:
            fired.append(True)
            call.cancel()
            return


async def _aiter(frames: AsyncIterable[Frame] | Iterable[Frame]) -> AsyncIterator[Frame]:
    if isinstance(frames, AsyncIterable):
        async for f in frames:
            yield f
    else:
        for f in frames:
            yield f
