"""The synchronous client: REST or gRPC by URL, sessions that heal themselves."""

from __future__ import annotations

import contextlib
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from types import TracebackType
from typing import Any

import grpc
import httpx

from . import _wire as w
from .convert_pb import frame_to_pb, update_from_pb
from .errors import DeadlineExceeded, FailedPrecondition, NotFound, SattnError, Unavailable
from .proto import predictor_pb2_grpc as pb_grpc
from .types import Frame, Prediction, SessionInfo, SessionUpdate

__all__ = ["Client", "Session"]


class Client:
    """`Client("http://host:8000")` or `Client("grpc://host:50051")`.

    timeout: seconds, the deadline of every unary call. reconnect_s: seconds for which a call
    that meets UNAVAILABLE / 503 (overloaded, restarting, unreachable) is retried, with backoff
    from `backoff_s` doubling up to 1 s; a gRPC client retries as soon as its channel is back.
    api_key: sent with every call, when the server wants one. https:// and grpcs:// speak TLS,
    trusting the CA certificate file `ca` (default: the system's roots). keepalive_s (gRPC):
    during a call, a ping every keepalive_s seconds; one unanswered as long means the
    connection went silent, and the call is retried on a new one (0: no pings).
    """

    def __init__(self, url: str, timeout: float | None = 10.0, reconnect_s: float = 30.0,
                 backoff_s: float = 0.1, api_key: str | None = None,
                 ca: str | None = None, keepalive_s: float = w.KEEPALIVE_S) -> None:
        self.target = w.Target(url)
        self._auth = w.auth_metadata(api_key)
        self.timeout, self.reconnect_s, self.backoff_s = timeout, reconnect_s, backoff_s
        self._http: httpx.Client | None = None
        self._channel: grpc.Channel | None = None
        if self.target.is_grpc:
            self._channel = w.grpc_channel(self.target, ca, keepalive_s=keepalive_s)
            self._state = grpc.ChannelConnectivity.IDLE
            self._channel.subscribe(self._on_state)
            self._stub = pb_grpc.PredictorStub(self._channel)
        else:
            self._http = httpx.Client(base_url=self.target.url, timeout=timeout,
                                      headers=w.http_headers(timeout, api_key),
                                      transport=w.http_transport(ca))

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._http is not None:
            self._http.close()
        if self._channel is not None:
            w.close_watched(self._channel, self._on_state)

    def _on_state(self, state: grpc.ChannelConnectivity) -> None:
        self._state = state

    def _once(self, op: str, **kw: Any) -> Any:
        if self._http is not None:
            method, path, body = w.http_request(op, **kw)
            try:
                with (w.call_deadline(self.timeout),  # (the whole call, not each read)
                      self._http.stream(method, path, **w.http_body(body)) as r):
                    body_read = w.CappedBody()
                    for chunk in r.iter_bytes():
                        body_read.add(chunk)
                    content = body_read.content
            except (httpx.TransportError, httpx.DecodingError) as err:
                raise w.http_transport_error(err) from err
            return w.http_decode(op, r.status_code, content, r.headers.get("retry-after"))
        name, req, meta = w.grpc_request(op, **kw)
        try:
            return w.grpc_decode(op, getattr(self._stub, name)(req, timeout=self.timeout,
                                                               metadata=meta + self._auth))
        except grpc.RpcError as err:
            raise w.grpc_error(err) from err

    def _wait(self, budget: w.Budget, err: Unavailable) -> None:
        """Back off before a retry; raise `err` when the budget is spent. A gRPC channel that
        is not connected is waited on until it is (within the backoff)."""
        delay = budget.next_delay()
        if delay is None:
            raise err
        if self._channel is None or self._state == grpc.ChannelConnectivity.READY:
            time.sleep(delay)  # (connected: the server itself asked us to wait)
            return
        ready = grpc.channel_ready_future(self._channel)
        try:
            ready.result(timeout=delay)
        except grpc.FutureTimeoutError:
            ready.cancel()  # (else it stays subscribed to the channel, one per retry)

    def _call(self, op: str, **kw: Any) -> Any:
        """One call, retried with backoff while the server is unavailable, for reconnect_s."""
        budget = w.Budget(self.reconnect_s, self.backoff_s)
        while True:
            try:
                return self._once(op, **kw)
            except Unavailable as err:
                self._wait(budget, err)

    def predict(self, window: w.WindowLike, samples: int = 0, modes: int = 0) -> Prediction:
        """Predict one window: {"p1": [[x, y], ...], ...}, up to 8 positions (m) 0.4 s apart,
        oldest first, the last at the present, None where not seen."""
        return self._call("predict", window=w.to_window(window, samples, modes))

    def create_session(self, session_id: str | None = None) -> str:
        """A new session, with the id given or a random one the client makes (so that a proxy
        routing on the session id sends every call of it, the first too, to one replica)."""
        return self._call("create", session_id=session_id or w.new_session_id())

    def get_session(self, session_id: str) -> SessionInfo:
        return self._call("get", session_id=session_id)

    def delete_session(self, session_id: str) -> None:
        self._call("delete", session_id=session_id)

    def push(self, session_id: str, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0, modes: int = 0) -> SessionUpdate:
        """One frame into a session, without healing (see Session.push)."""
        return self._call(
            "push", session_id=session_id, frame=w.to_frame(t, detections, samples, modes))

    def session(self, session_id: str | None = None) -> Session:
        """A new session (or one that exists); as a context manager it is deleted at the end."""
        return Session(self, session_id or self.create_session())

    def stream(self, frames: Iterable[Frame | tuple[float, Iterable[w.DetectionLike]]],
               ) -> Iterator[SessionUpdate]:
        """Frames in, one update per frame out, through a new session (deleted at the end)."""
        with self.session() as s:
            yield from s.stream(frames)


class _Feed:
    """The frames of one `Session.stream`, fed to one gRPC call at a time.

    grpc pulls a call's requests on its own thread. `close` ends the current call's requests
    and hands back the frames it sent that were not answered; a frame pulled after that is
    kept for the next call, so that no frame reaches a session before older ones. An exception
    of the caller's frames ends the requests and is kept in `error`, for the stream to raise
    (grpc would report it as its own "Exception iterating requests!")."""

    def __init__(self, frames: Iterator[Frame]) -> None:
        self._frames = frames
        self._lock = threading.Lock()  # guards the fields below
        self._pull = threading.Lock()  # one reader of `frames` at a time
        self._epoch = 0  # the current call
        self._sent: deque[tuple[Frame, float]] = deque()  # sent in this call, unanswered, when
        self._kept: deque[Frame] = deque()  # pulled for a closed call, not sent
        self.finished = False  # every frame pulled
        self.error: Exception | None = None

    def requests(self, session_id: str) -> Iterator[Any]:
        with self._lock:
            epoch = self._epoch
        while True:
            with self._pull:
                with self._lock:
                    if epoch != self._epoch:
                        return
                    f = self._kept.popleft() if self._kept else None
                if f is None:
                    try:
                        f = next(self._frames, None)
                    except Exception as err:  # noqa: BLE001  (the caller's, raised by stream)
                        self.error, self.finished = err, True
                        return
                    if f is None:
                        self.finished = True
                        return
                with self._lock:
                    if epoch != self._epoch:
                        self._kept.appendleft(f)
                        return
                    self._sent.append((f, time.monotonic()))
            yield frame_to_pb(f, session_id)

    def answered(self) -> Frame:
        """The oldest frame sent and not yet answered, which an update answers."""
        with self._lock:
            if not self._sent:
                raise SattnError("the server sent an update that answers no frame")
            return self._sent.popleft()[0]

    def waiting_since(self) -> float | None:
        """When the oldest frame not yet answered was sent (None: none waits)."""
        with self._lock:
            return self._sent[0][1] if self._sent else None

    def close(self) -> list[Frame]:
        """End the current call's requests; its unanswered frames, oldest first."""
        with self._lock:
            self._epoch += 1
            lost = [f for f, _ in self._sent]
            self._sent.clear()
        return lost


class _Watchdog:
    """Cancels a stream call whose oldest unanswered frame has waited `timeout` seconds for its
    update: a server that takes frames and never answers held a stream for ever (its pings
    still answered, so keepalive saw nothing)."""

    def __init__(self, call: Any, feed: _Feed, timeout: float | None) -> None:
        self.fired = False
        self._stop = threading.Event()
        if timeout is not None:
            threading.Thread(target=self._run, args=(call, feed, timeout), daemon=True).start()

    def _run(self, call: Any, feed: _Feed, timeout: float) -> None:
        while not self._stop.wait(min(0.05, timeout / 4)):
            since = feed.waiting_since()
            if since is not None and time.monotonic() - since > timeout:
                self.fired = True
                call.cancel()
                return

    def stop(self) -> None:
        self._stop.set()


class Session:
    """A session that heals: on NOT_FOUND (expired, or its server restarted) it opens a new
    session, replays the last 8 grid steps it sent, and goes on."""

    def __init__(self, client: Client, session_id: str) -> None:
        self.client = client
        self.session_id = session_id
        self.healed = 0  # how many times the session was rebuilt
        self._history = w.History()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Delete the session on the server: one try, whatever comes of it (already gone, or
        the server away: it expires by itself after its idle time), so that leaving a `with`
        block neither waits out a retry budget nor hides the error that ended the block."""
        with contextlib.suppress(SattnError):
            self.client._once("delete", session_id=self.session_id)

    def info(self) -> SessionInfo:
        return self.client.get_session(self.session_id)

    def push(self, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0, modes: int = 0) -> SessionUpdate:
        """One frame at t seconds: detections as (id, x, y), {"id", "x", "y"} or Detection."""
        return self._push(w.to_frame(t, detections, samples, modes))

    def _push(self, frame: Frame) -> SessionUpdate:
        try:
            u: SessionUpdate = self.client._call("push", session_id=self.session_id, frame=frame)
        except NotFound:
            self._heal()
            try:
                u = self.client._call("push", session_id=self.session_id, frame=frame)
            except NotFound:  # unknown as soon as made: the calls do not reach where it was
                self.close()  # made (a proxy that routes them elsewhere); not one per frame
                raise
        self._history.add(frame)
        return u

    def _resend(self, frame: Frame) -> SessionUpdate:
        """Push a frame that went out on a broken stream: the server may have taken it."""
        try:
            return self._push(frame)
        except FailedPrecondition:  # it did: the session is already past it
            info = self.info()
            if info.prediction is None:
                raise
            self._history.add(frame)
            return SessionUpdate(info.session_id, frame.t, info.steps, info.prediction)

    def _heal(self) -> None:
        self.session_id = self.client._call("create", session_id=w.new_session_id(),
                                            heals=self.session_id)
        self.healed += 1
        for f in self._history.replay():
            with contextlib.suppress(SattnError):  # a frame it cannot take changes nothing
                self.client._call("push", session_id=self.session_id, frame=f)

    def stream(self, frames: Iterable[Frame | tuple[float, Iterable[w.DetectionLike]]],
               ) -> Iterator[SessionUpdate]:
        """One update per frame, in order: a gRPC bidirectional stream (REST: one push each).
        A frame the server rejects raises its error here; NOT_FOUND heals the session, and a
        broken stream is reopened for up to the client's reconnect_s."""
        items = (f if isinstance(f, Frame) else w.to_frame(f[0], f[1]) for f in frames)
        if not self.client.target.is_grpc:
            for f in items:
                yield self._push(f)
            return
        yield from self._grpc_stream(items)

    def _grpc_stream(self, items: Iterator[Frame]) -> Iterator[SessionUpdate]:
        feed = _Feed(items)
        budget = w.Budget(self.client.reconnect_s, self.client.backoff_s)
        timeout = self.client.timeout
        while True:
            call = self.client._stub.StreamFrames(
                feed.requests(self.session_id),
                metadata=((w.SESSION_HEADER, self.session_id), *self.client._auth))
            watchdog = _Watchdog(call, feed, timeout)
            refused: list[Frame] = []  # refused, retryably: not taken
            lost: list[Frame] = []  # sent, never answered: taken or not
            try:
                for m in call:
                    f = feed.answered()
                    err = w.update_error(m)
                    if err is None:
                        budget.reset()
                        self._history.add(f)
                        yield update_from_pb(m)
                    elif isinstance(err, NotFound | Unavailable):  # heal, or retry
                        refused = [f]
                        break
                    else:
                        raise err
                else:
                    if feed.error is not None:
                        raise feed.error
                    if feed.finished and feed.waiting_since() is None:
                        return  # every frame sent and answered
                    # the server ended the stream with frames unsent or unanswered: reopen
                    self.client._wait(budget, Unavailable("the stream ended early"))
            except grpc.RpcError as rpc:
                if watchdog.fired:
                    raise DeadlineExceeded(f"no update for a frame within {timeout:g} s"
                                           ) from rpc
                if feed.error is not None:
                    raise feed.error from None
                e = w.stream_error(rpc)
                if not isinstance(e, Unavailable):
                    raise e from rpc
                self.client._wait(budget, e)
            finally:
                watchdog.stop()
                lost += feed.close()  # this call sends nothing more; a new one takes over
                call.cancel()
            for f in refused:  # in order, before any newer frame (healing first if need be)
                yield self._push(f)
            for f in lost:
                yield self._resend(f)
            if refused or lost:
                budget.reset()  # (they went through: the stream is making progress)
