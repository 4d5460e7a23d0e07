"""The asyncio client: the same calls as Client, awaited; sessions heal the same way."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterable, AsyncIterator, Iterable
from typing import Any

import grpc
import httpx

from . import _transport as net
from . import _wire as w
from .convert_pb import frame_to_pb
from .errors import DeadlineExceeded, SattnError, Unavailable
from .proto import predictor_pb2_grpc as pb_grpc
from .types import Frame, Prediction, SessionInfo, SessionUpdate

__all__ = ["AsyncClient", "AsyncSession"]

Frames = AsyncIterable[w.FrameLike] | Iterable[w.FrameLike]


class AsyncClient(w.ClientCore):
    """`AsyncClient("http://host:8000")` or `AsyncClient("grpc://host:50051")`; see Client."""

    _http: httpx.AsyncClient | None = None
    _channel: grpc.aio.Channel | None = None

    def _connect(self, headers: dict[str, str], ca: str | None, keepalive_s: float) -> None:
        if self.target.is_grpc:
            self._channel = net.grpc_channel(self.target, ca, aio=True, keepalive_s=keepalive_s)
            self._stub = pb_grpc.PredictorStub(self._channel)
        else:
            self._http = httpx.AsyncClient(base_url=self.target.url, timeout=self.timeout,
                                           headers=headers, verify=net.http_verify(ca))

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._http is not None:
            await self._http.aclose()
        if self._channel is not None:
            await self._channel.close()

    async def _once(self, op: str, **kw: Any) -> Any:
        if self._http is not None:
            method, path, args = w.http_request(op, **kw)
            try:  # (the whole call: httpx's timeout bounds each read, not a trickled answer)
                async with (asyncio.timeout(self.timeout),
                            self._http.stream(method, path, **args) as r):
                    self._reached = True
                    content = w.CappedBody()
                    async for chunk in r.aiter_bytes():
                        content.add(chunk)
            except TimeoutError as err:
                raise DeadlineExceeded(f"no whole answer within {self.timeout:g} s") from err
            except (httpx.TransportError, httpx.DecodingError) as err:
                raise w.http_transport_error(err) from err
            return w.http_decode(op, r.status_code, bytes(content), r.headers.get("retry-after"))
        name, req, meta = w.grpc_request(op, **kw)
        try:
            m = await getattr(self._stub, name)(req, timeout=self.timeout,
                                                metadata=meta + self._auth)
        except grpc.RpcError as err:
            raise w.grpc_error(err) from err
        self._reached = True
        return w.grpc_decode(op, m)

    async def _wait(self, budget: w.Budget, err: SattnError) -> None:
        """As Client._wait."""
        if not self._reached:
            w.first_contact(self.target, err, await asyncio.to_thread(net.probe, self.target))
            self._reached = True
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

    async def predict(self, window: w.WindowLike, samples: int = 0, modes: int = 0,
                      levels: Iterable[float] = ()) -> Prediction:
        """As Client.predict."""
        return await self._call(
            "predict", window=w.to_window(window, samples, modes, levels))

    async def create_session(self, session_id: str | None = None,
                             heals: str | None = None) -> str:
        """As Client.create_session."""
        return await self._call("create", session_id=session_id or w.new_session_id(),
                                heals=heals)

    async def get_session(self, session_id: str) -> SessionInfo:
        return await self._call("get", session_id=session_id)

    async def delete_session(self, session_id: str, retry: bool = True) -> None:
        """As Client.delete_session."""
        await (self._call if retry else self._once)("delete", session_id=session_id)

    async def push(self, session_id: str, t: float, detections: Iterable[w.DetectionLike],
                   samples: int = 0, modes: int = 0, levels: Iterable[float] = ()
                   ) -> SessionUpdate:
        return await self._call("push", session_id=session_id,
                                frame=w.to_frame(t, detections, samples, modes, levels))

    async def session(self, session_id: str | None = None) -> AsyncSession:
        """A new session; `async with await client.session() as s:` deletes it at the end."""
        return AsyncSession(self, session_id or await self.create_session())

    async def stream(self, frames: Frames, session: AsyncSession | None = None,
                     ) -> AsyncIterator[SessionUpdate]:
        """As Client.stream; the frames may come from an async iterable too."""
        if session is None:
            async with await self.session() as s:
                async for update in self.stream(frames, s):
                    yield update
            return
        items = _frames(frames)
        if not self.target.is_grpc:
            async for f in items:
                yield await session.push(f.t, f.detections, f.samples, f.modes, f.levels)
            return
        feed = _AsyncFeed(items, self.timeout)
        steps = w.Steps(session.streaming(feed))
        try:
            for cmd in steps:
                if (u := await self._do(cmd, feed, steps)) is not None:
                    yield u
        finally:
            feed.shut()

    async def _do(self, cmd: Any, feed: _AsyncFeed, steps: w.Steps) -> SessionUpdate | None:
        """As Client._do."""
        if isinstance(cmd, SessionUpdate):
            return cmd
        try:
            if isinstance(cmd, w.Call):
                steps.answer = await getattr(self, cmd.method)(*cmd.args)
            elif isinstance(cmd, w.Wait):
                await self._wait(cmd.budget, cmd.error)
            elif isinstance(cmd, w.Open):
                feed.open(self._stub.StreamFrames(feed.requests(cmd.session_id), metadata=(
                    (w.SESSION_HEADER, cmd.session_id), *self._auth)))
            else:
                steps.answer = await feed.read() if cmd == w.READ else feed.shut()
        except SattnError as err:
            steps.error = err
        return None


async def _frames(frames: Frames) -> AsyncIterator[Frame]:
    if isinstance(frames, AsyncIterable):
        async for f in frames:
            yield w.as_frame(f)
    else:
        for f in frames:
            yield w.as_frame(f)


class _AsyncFeed(w.Feed):
    """As client._Feed, for one event loop: grpc.aio pulls its requests in a task of its own,
    and a task watches the open call."""

    def __init__(self, frames: AsyncIterator[Frame], timeout: float | None) -> None:
        super().__init__()
        self._frames, self._timeout = frames, timeout
        self._pull = asyncio.Lock()
        self._pulling: asyncio.Future[Frame | None] | None = None
        self._watchdog: asyncio.Future[None] | None = None

    async def requests(self, session_id: str) -> AsyncIterator[Any]:
        epoch = self.epoch
        while True:
            async with self._pull:
                f = self.take()
                f = self.sending(epoch, await self._next() if f is None else f)
            if f is None:
                return
            yield frame_to_pb(f, session_id)

    async def _next(self) -> Frame | Exception | None:
        """The next of the caller's frames, or their exception. A call cancelled while it waits
        leaves the pull running, for the next call to take its frame."""
        if self._pulling is None:
            self._pulling = asyncio.ensure_future(anext(self._frames, None))
        try:
            got: Frame | Exception | None = await asyncio.shield(self._pulling)
        except Exception as err:  # noqa: BLE001  (the caller's, raised by stream)
            got = err
        self._pulling = None
        return got

    def open(self, call: Any) -> None:
        self.call = call
        if self._timeout is not None:  # (held: a task only the loop holds may be collected)
            self._watchdog = asyncio.ensure_future(self._watch(self.epoch, self._timeout))

    async def _watch(self, epoch: int, timeout: float) -> None:
        while self.watching(epoch, timeout):
            await asyncio.sleep(min(0.05, timeout / 4))

    async def read(self) -> Any:
        try:
            m = await self.call.read()
        except (grpc.RpcError, asyncio.CancelledError) as err:
            if isinstance(err, asyncio.CancelledError) and self.cancelled != self.epoch:
                raise  # (the caller's task is cancelled; grpc.aio ends a call so cancelled)
            return err
        return None if m is grpc.aio.EOF else m


class AsyncSession(w.SessionCore):
    """As Session: heals on NOT_FOUND by replaying the last 8 grid steps."""

    client: AsyncClient

    async def __aenter__(self) -> AsyncSession:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """As Session.close: one try."""
        await self._run(self.closing())

    async def info(self) -> SessionInfo:
        return await self.client.get_session(self.session_id)

    async def push(self, t: float, detections: Iterable[w.DetectionLike],
                   samples: int = 0, modes: int = 0, levels: Iterable[float] = ()
                   ) -> SessionUpdate:
        return await self._run(self.pushing(w.to_frame(t, detections, samples, modes, levels)))

    def stream(self, frames: Frames) -> AsyncIterator[SessionUpdate]:
        """As Session.stream: one update per frame, in order."""
        return self.client.stream(frames, self)

    async def _run(self, program: w.Program[Any]) -> Any:
        steps = w.Steps(program)
        for call in steps:
            try:
                steps.answer = await getattr(self.client, call.method)(*call.args)
            except SattnError as err:
                steps.error = err
        return steps.result
