"""The synchronous client: REST or gRPC by URL, sessions that heal themselves."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any

import grpc
import httpx

from . import _transport as net
from . import _wire as w
from .convert_pb import frame_to_pb
from .errors import SattnError, Unavailable
from .proto import predictor_pb2_grpc as pb_grpc
from .types import Frame, Prediction, SessionInfo, SessionUpdate

__all__ = ["Client", "Session"]


class Client(w.ClientCore):
    """`Client("http://host:8000")` or `Client("grpc://host:50051")`.

    timeout: seconds, the deadline of every unary call. reconnect_s: seconds for which a call
    that meets UNAVAILABLE / 503 (overloaded, restarting, unreachable) is retried, with backoff
    from `backoff_s` doubling up to 1 s; a gRPC client retries as soon as its channel is back.
    A server never reached is not waited for: the first call fails at once, saying what answers
    at the port (nothing, or the other wire). api_key: sent with every call, when the server
    wants one. https:// and grpcs:// speak TLS, trusting the CA certificate file `ca` (default:
    the system's roots). keepalive_s (gRPC): during a call, a ping every keepalive_s seconds;
    one unanswered as long means the connection went silent, and the call is retried on a new
    one (0: no pings).
    """

    _http: httpx.Client | None = None
    _channel: grpc.Channel | None = None

    def _connect(self, headers: dict[str, str], ca: str | None, keepalive_s: float) -> None:
        if self.target.is_grpc:
            self._channel = net.grpc_channel(self.target, ca, keepalive_s=keepalive_s)
            self._state = grpc.ChannelConnectivity.IDLE
            self._channel.subscribe(self._on_state)
            self._stub = pb_grpc.PredictorStub(self._channel)
        else:
            self._http = httpx.Client(base_url=self.target.url, timeout=self.timeout,
                                      headers=headers, transport=net.http_transport(ca))

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._http is not None:
            self._http.close()
        if self._channel is not None:
            net.close_watched(self._channel, self._on_state)

    def _on_state(self, state: grpc.ChannelConnectivity) -> None:
        self._state = state

    def _once(self, op: str, **kw: Any) -> Any:
        if self._http is not None:
            method, path, args = w.http_request(op, **kw)
            try:
                with (net.call_deadline(self.timeout),  # (the whole call, not each read)
                      self._http.stream(method, path, **args) as r):
                    self._reached = True
                    content = w.CappedBody()
                    for chunk in r.iter_bytes():
                        content.add(chunk)
            except (httpx.TransportError, httpx.DecodingError) as err:
                raise w.http_transport_error(err) from err
            return w.http_decode(op, r.status_code, bytes(content), r.headers.get("retry-after"))
        name, req, meta = w.grpc_request(op, **kw)
        try:
            m = getattr(self._stub, name)(req, timeout=self.timeout, metadata=meta + self._auth)
        except grpc.RpcError as err:
            raise w.grpc_error(err) from err
        self._reached = True
        return w.grpc_decode(op, m)

    def _wait(self, budget: w.Budget, err: SattnError) -> None:
        """Back off before a retry; raise `err` when the budget is spent, or before any answer
        came, what answers at the port instead (w.first_contact). A gRPC channel that is not
        connected is waited on until it is (within the backoff)."""
        if not self._reached:
            w.first_contact(self.target, err, net.probe(self.target))
            self._reached = True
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

    def predict(self, window: w.WindowLike, samples: int = 0, modes: int = 0,
                levels: Iterable[float] = ()) -> Prediction:
        """Predict one window: {"p1": [[x, y], ...], ...}, up to 8 positions (m) 0.4 s apart,
        oldest first, the last at the present, None where not seen."""
        return self._call("predict", window=w.to_window(window, samples, modes, levels))

    def create_session(self, session_id: str | None = None, heals: str | None = None) -> str:
        """A new session, with the id given or a random one the client makes (so that a proxy
        routing on the session id sends every call of it, the first too, to one replica);
        heals: the id of a lost session that this one rebuilds (the server logs it)."""
        return self._call("create", session_id=session_id or w.new_session_id(), heals=heals)

    def get_session(self, session_id: str) -> SessionInfo:
        return self._call("get", session_id=session_id)

    def delete_session(self, session_id: str, retry: bool = True) -> None:
        """Delete a session; retry=False: one try, not retried while the server is away."""
        (self._call if retry else self._once)("delete", session_id=session_id)

    def push(self, session_id: str, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0, modes: int = 0, levels: Iterable[float] = ()
             ) -> SessionUpdate:
        """One frame into a session, without healing (see Session.push)."""
        return self._call("push", session_id=session_id,
                          frame=w.to_frame(t, detections, samples, modes, levels))

    def session(self, session_id: str | None = None) -> Session:
        """A new session (or one that exists); as a context manager it is deleted at the end."""
        return Session(self, session_id or self.create_session())

    def stream(self, frames: Iterable[w.FrameLike], session: Session | None = None,
               ) -> Iterator[SessionUpdate]:
        """Frames (Frame, or (t, detections) as push takes them) in, one update per frame out,
        in order, through `session` (by default a new one, deleted at the end): over gRPC a
        bidirectional stream (see Session.stream), over REST one push each."""
        if session is None:
            with self.session() as s:
                yield from self.stream(frames, s)
            return
        items = (w.as_frame(f) for f in frames)
        if not self.target.is_grpc:
            for f in items:
                yield session.push(f.t, f.detections, f.samples, f.modes, f.levels)
            return
        feed = _Feed(items, self.timeout)
        steps = w.Steps(session.streaming(feed))
        try:
            for cmd in steps:
                if (u := self._do(cmd, feed, steps)) is not None:
                    yield u
        finally:
            feed.shut()

    def _do(self, cmd: Any, feed: _Feed, steps: w.Steps) -> SessionUpdate | None:
        """Carry out what a stream's program asks (w.SessionCore.streaming), giving `steps` its
        answer or error; an update to give the caller."""
        if isinstance(cmd, SessionUpdate):
            return cmd
        try:
            if isinstance(cmd, w.Call):
                steps.answer = getattr(self, cmd.method)(*cmd.args)
            elif isinstance(cmd, w.Wait):
                self._wait(cmd.budget, cmd.error)
            elif isinstance(cmd, w.Open):
                feed.open(self._stub.StreamFrames(feed.requests(cmd.session_id), metadata=(
                    (w.SESSION_HEADER, cmd.session_id), *self._auth)))
            else:
                steps.answer = feed.read() if cmd == w.READ else feed.shut()
        except SattnError as err:
            steps.error = err
        return None


class _Feed(w.Feed):
    """A stream's w.Feed, whose requests grpc pulls on its own thread, and its open call, which
    a watchdog thread cancels once a frame has waited `timeout` seconds for its update."""

    def __init__(self, frames: Iterator[Frame], timeout: float | None) -> None:
        super().__init__()
        self._frames, self._timeout = frames, timeout
        self._pull = threading.Lock()  # one reader of `frames` at a time

    def requests(self, session_id: str) -> Iterator[Any]:
        epoch = self.epoch
        while True:
            with self._pull:
                f = self.take()
                f = self.sending(epoch, self._next() if f is None else f)
            if f is None:
                return
            yield frame_to_pb(f, session_id)

    def _next(self) -> Frame | Exception | None:
        try:
            return next(self._frames, None)
        except Exception as err:  # noqa: BLE001  (the caller's, raised by stream)
            return err

    def open(self, call: Any) -> None:
        self.call = call
        if self._timeout is not None:
            threading.Thread(target=self._watch, args=(self.epoch, self._timeout),
                             daemon=True).start()

    def _watch(self, epoch: int, timeout: float) -> None:
        while self.watching(epoch, timeout):
            time.sleep(min(0.05, timeout / 4))

    def read(self) -> Any:
        try:
            return next(self.call, None)
        except grpc.RpcError as err:
            return err


class Session(w.SessionCore):
    """A session that heals: on NOT_FOUND (expired, or its server restarted) it opens a new
    session, replays the last 8 grid steps it sent, and goes on."""

    client: Client

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Delete the session on the server: one try (w.SessionCore.closing)."""
        self._run(self.closing())

    def info(self) -> SessionInfo:
        return self.client.get_session(self.session_id)

    def push(self, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0, modes: int = 0, levels: Iterable[float] = ()
             ) -> SessionUpdate:
        """One frame at t seconds: detections as (id, x, y), {"id", "x", "y"} or Detection."""
        return self._run(self.pushing(w.to_frame(t, detections, samples, modes, levels)))

    def stream(self, frames: Iterable[w.FrameLike]) -> Iterator[SessionUpdate]:
        """One update per frame, in order: a gRPC bidirectional stream (REST: one push each).
        A frame the server rejects raises its error; NOT_FOUND heals the session, and a
        broken stream is reopened for up to the client's reconnect_s."""
        return self.client.stream(frames, self)

    def _run(self, program: w.Program[Any]) -> Any:
        steps = w.Steps(program)
        for call in steps:
            try:
                steps.answer = getattr(self.client, call.method)(*call.args)
            except SattnError as err:
                steps.error = err
        return steps.result
