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
from ._convert import frame_to_pb, update_from_pb
from ._proto import predictor_pb2_grpc as pb_grpc
from .errors import NotFound, SattnError, Unavailable
from .types import Frame, Prediction, SessionInfo, SessionUpdate

__all__ = ["Client", "Session"]


class Client:
    """`Client("http://host:8000")` or `Client("grpc://host:50051")`.

    timeout: seconds, the deadline of every unary call. retries: attempts after the first on
    UNAVAILABLE / 503 (overloaded or restarting), `backoff_s` apart, doubling.
    """

    def __init__(self, url: str, timeout: float = 10.0, retries: int = 3,
                 backoff_s: float = 0.2) -> None:
        self.target = w.Target(url)
        self.timeout, self.retries, self.backoff_s = timeout, retries, backoff_s
        self._http: httpx.Client | None = None
        self._channel: grpc.Channel | None = None
        if self.target.is_grpc:
            self._channel = grpc.insecure_channel(self.target.netloc)
            self._stub = pb_grpc.PredictorStub(self._channel)
        else:
            self._http = httpx.Client(base_url=self.target.url, timeout=timeout)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._http is not None:
            self._http.close()
        if self._channel is not None:
            self._channel.close()

    def _once(self, op: str, **kw: Any) -> Any:
        if self._http is not None:
            method, path, body = w.http_request(op, **kw)
            try:
                r = self._http.request(method, path, **w.http_body(body))
            except httpx.TransportError as err:
                raise Unavailable(f"{type(err).__name__}: {err}") from err
            return w.http_decode(op, r.status_code, r.content)
        name, req, meta = w.grpc_request(op, **kw)
        try:
            return w.grpc_decode(op, getattr(self._stub, name)(req, timeout=self.timeout,
                                                               metadata=meta))
        except grpc.RpcError as err:
            raise w.grpc_error(err) from err

    def _call(self, op: str, **kw: Any) -> Any:
        """One call, retried with backoff while the server is unavailable."""
        for attempt in range(self.retries + 1):
            try:
                return self._once(op, **kw)
            except Unavailable:
                if attempt == self.retries:
                    raise
                time.sleep(w.backoff_s(attempt, self.backoff_s))
        raise AssertionError("unreachable")

    def predict(self, window: w.WindowLike, samples: int = 0) -> Prediction:
        """Predict one window: {"p1": [[x, y], ...], ...}, up to 8 positions (m) 0.4 s apart,
        oldest first, the last at the present, None where not seen."""
        return self._call("predict", window=w.to_window(window, samples))

    def create_session(self) -> str:
        return self._call("create")

    def get_session(self, session_id: str) -> SessionInfo:
        return self._call("get", session_id=session_id)

    def delete_session(self, session_id: str) -> None:
        self._call("delete", session_id=session_id)

    def push(self, session_id: str, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0) -> SessionUpdate:
        """One frame into a session, without healing (see Session.push)."""
        return self._call(
            "push", session_id=session_id, frame=w.to_frame(t, detections, samples))

    def session(self, session_id: str | None = None) -> Session:
        """A new session (or one that exists); as a context manager it is deleted at the end."""
        return Session(self, session_id or self.create_session())

    def stream(self, frames: Iterable[Frame | tuple[float, Iterable[w.DetectionLike]]],
               ) -> Iterator[SessionUpdate]:
        """Frames in, one update per frame out, through a new session (deleted at the end)."""
        with self.session() as s:
            yield from s.stream(frames)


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
        """Delete the session on the server (already gone is fine)."""
        with contextlib.suppress(NotFound, Unavailable):
            self.client.delete_session(self.session_id)

    def info(self) -> SessionInfo:
        return self.client.get_session(self.session_id)

    def push(self, t: float, detections: Iterable[w.DetectionLike],
             samples: int = 0) -> SessionUpdate:
        """One frame at t seconds: detections as (id, x, y), {"id", "x", "y"} or Detection."""
        return self._push(w.to_frame(t, detections, samples))

    def _push(self, frame: Frame) -> SessionUpdate:
        try:
            u: SessionUpdate = self.client._call("push", session_id=self.session_id, frame=frame)
        except NotFound:
            self._heal()
            u = self.client._call("push", session_id=self.session_id, frame=frame)
        self._history.add(frame)
        return u

    def _heal(self) -> None:
        self.session_id = self.client.create_session()
        self.healed += 1
        for f in self._history.replay():
            with contextlib.suppress(SattnError):  # a frame it cannot take changes nothing
                self.client._call("push", session_id=self.session_id, frame=f)

    def stream(self, frames: Iterable[Frame | tuple[float, Iterable[w.DetectionLike]]],
               ) -> Iterator[SessionUpdate]:
        """One update per frame, in order: a gRPC bidirectional stream (REST: one push each).
        A frame the server rejects raises its error here; NOT_FOUND heals the session."""
        items = (f if isinstance(f, Frame) else w.to_frame(f[0], f[1]) for f in frames)
        if not self.client.target.is_grpc:
            for f in items:
                yield self._push(f)
            return
        yield from self._grpc_stream(items)

    def _grpc_stream(self, items: Iterator[Frame]) -> Iterator[SessionUpdate]:
        sent: deque[Frame] = deque()  # frames whose update has not come back yet
        lock = threading.Lock()  # (grpc reads the requests on its own thread)

        def requests() -> Iterator[Any]:
            for f in items:
                with lock:
                    sent.append(f)
                yield frame_to_pb(f, self.session_id)

        stub = self.client._stub
        for attempt in range(self.client.retries + 1):
            call = stub.StreamFrames(requests(), metadata=((w.SESSION_HEADER, self.session_id),))
            try:
                for m in call:
                    with lock:
                        f = sent.popleft()
                    err = w.update_error(m)
                    if err is None:
                        self._history.add(f)
                        yield update_from_pb(m)
                    elif isinstance(err, NotFound | Unavailable):  # heal, or retry
                        yield self._push(f)  # later frames go to the (new) session
                    else:
                        raise err
                return
            except grpc.RpcError as rpc:
                e = w.grpc_error(rpc)
                if not isinstance(e, Unavailable) or attempt == self.client.retries:
                    raise e from rpc
                time.sleep(w.backoff_s(attempt, self.client.backoff_s))
                with lock:  # frames sent into the broken stream: push them one by one
                    lost, sent_now = list(sent), sent
                    sent_now.clear()
                for f in lost:
                    yield self._push(f)
        raise Unavailable("the stream kept failing")
