"""What the sync and async clients share: inputs to domain types, requests per call and
transport, answers and errors back to domain types, the replay history of a session."""

from __future__ import annotations

import contextlib
import contextvars
import json
import math
import numbers
import operator
import random
import secrets
import ssl
import time
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import grpc
import httpcore
import httpx
from google.protobuf.message import DecodeError
from google.rpc import error_details_pb2, status_pb2

from . import convert_json as js
from . import convert_pb as cv
from .errors import (
    DeadlineExceeded,
    InvalidArgument,
    ResourceExhausted,
    SattnError,
    Unavailable,
    error_for_code,
    is_known_code,
)
from .proto import predictor_pb2 as pb
from .types import (
    DT,
    HEALS_KEY,
    OBS_LEN,
    SESSION_HEADER,
    TIMEOUT_HEADER,
    AgentWindow,
    Detection,
    Frame,
    Window,
)

__all__ = ["KEEPALIVE_S", "Budget", "DetectionLike", "History", "Target", "WindowLike",
           "backoff_s", "to_frame", "to_window"]

WindowLike = Window | Mapping[str, Sequence[Sequence[float] | None]]
DetectionLike = Detection | Mapping[str, Any] | tuple[str, float, float]


def new_session_id() -> str:
    """A random session id for the client to propose (128 bits, hex)."""
    return secrets.token_hex(16)


# How much sooner than the client the server is told to give up (REST), at most a quarter of
# the timeout: so that its 504 arrives while the client still listens, and the work is dropped
# as past its deadline rather than found abandoned by a client gone a moment earlier.
HEADER_MARGIN_S = 0.1


def http_headers(timeout: float | None, api_key: str | None = None) -> dict[str, str]:
    """Headers of every REST request: the client's timeout less HEADER_MARGIN_S, so the server
    drops work that nobody will read (none without a timeout); and the API key, if any."""
    out = {} if timeout is None else {
        TIMEOUT_HEADER: f"{timeout - min(HEADER_MARGIN_S, timeout / 4):g}"}
    if api_key is not None:
        out["Authorization"] = f"Bearer {api_key}"
    return out


def http_transport_error(err: Exception) -> SattnError:
    """An httpx transport failure: waiting past the timeout for an answer is DeadlineExceeded
    (the server dropped the work, or will); a body that cannot be decoded (a bad gzip) is not
    sattn's answer; anything else (refused, reset, no connection in time) is Unavailable,
    which is retried."""
    text = f"{type(err).__name__}: {err}"
    if isinstance(err, httpx.DecodingError):
        return SattnError(f"not an answer of sattn's: {text}")
    if isinstance(err, httpx.TimeoutException) and not isinstance(err, httpx.ConnectTimeout):
        return DeadlineExceeded(text)
    return Unavailable(text)


class Target:
    """'http(s)://host:port' or 'grpc(s)://host:port' (s: over TLS)."""

    def __init__(self, url: str) -> None:
        u = urlsplit(url)
        if u.scheme not in ("http", "https", "grpc", "grpcs") or not u.netloc:
            raise ValueError(f"url must be http(s)://host:port or grpc(s)://host:port, not "
                             f"{url!r}")
        self.scheme, self.netloc, self.url = u.scheme, u.netloc, url.rstrip("/")

    @property
    def is_grpc(self) -> bool:
        return self.scheme in ("grpc", "grpcs")

    @property
    def tls(self) -> bool:
        return self.scheme in ("https", "grpcs")


def grpc_credentials(ca: str | None) -> grpc.ChannelCredentials:
    """TLS credentials trusting the CA certificate file `ca` (None: the system's roots)."""
    return grpc.ssl_channel_credentials(None if ca is None else Path(ca).read_bytes())


def grpc_channel(target: Target, ca: str | None, aio: bool = False,
                 keepalive_s: float = 0.0) -> Any:
    """The channel to a grpc:// (plain) or grpcs:// (TLS, trusting `ca`) target, sync or
    asyncio; pinging every keepalive_s seconds during calls (channel_options)."""
    mod = grpc.aio if aio else grpc
    options = channel_options(keepalive_s)
    if target.tls:
        return mod.secure_channel(target.netloc, grpc_credentials(ca), options)
    return mod.insecure_channel(target.netloc, options)


def close_watched(channel: grpc.Channel, callback: Any) -> None:
    """Unsubscribe `callback` from the channel's connectivity, then close it once grpc's poller
    thread has seen that (within its 0.2 s watch): a channel closed under a poller about to
    watch again makes that thread raise "Cannot monitor channel state: Channel closed!"."""
    channel.unsubscribe(callback)
    poller = getattr(channel, "_connectivity_state", None)  # (grpc's own; absent: no wait)
    end = time.monotonic() + 1.0
    while getattr(poller, "polling", False) and time.monotonic() < end:
        time.sleep(0.005)
    channel.close()


# The deadline of the sync REST call under way on this thread (monotonic seconds; None: none).
# httpx's timeout bounds each read, so a server that trickles its answer a byte at a time held
# a call for ever: every read and write of the call's connection is bounded by what is left.
_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("_DEADLINE",
                                                                          default=None)


def _left(timeout: float | None) -> float | None:
    end = _DEADLINE.get()
    if end is None:
        return timeout
    left = end - time.monotonic()
    if left <= 0:
        raise httpcore.ReadTimeout("the call's deadline passed")
    return left if timeout is None else min(timeout, left)


class _DeadlineStream(httpcore.NetworkStream):
    def __init__(self, stream: httpcore.NetworkStream) -> None:
        self._stream = stream

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._stream.read(max_bytes, _left(timeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._stream.write(buffer, _left(timeout))

    def close(self) -> None:
        self._stream.close()

    def start_tls(self, ssl_context: ssl.SSLContext, server_hostname: str | None = None,
                  timeout: float | None = None) -> httpcore.NetworkStream:
        return _DeadlineStream(self._stream.start_tls(ssl_context, server_hostname,
                                                      _left(timeout)))

    def get_extra_info(self, info: str) -> Any:
        return self._stream.get_extra_info(info)


class _DeadlineBackend(httpcore.SyncBackend):
    def connect_tcp(self, host: str, port: int, timeout: float | None = None,
                    local_address: str | None = None,
                    socket_options: Iterable[Any] | None = None) -> httpcore.NetworkStream:
        return _DeadlineStream(super().connect_tcp(host, port, _left(timeout), local_address,
                                                   socket_options))


def http_transport(ca: str | None) -> httpx.HTTPTransport:
    """The sync client's transport, whose connections honour the call's whole deadline
    (call_deadline), not only httpx's per-read timeout."""
    verify = http_verify(ca)
    transport = httpx.HTTPTransport(verify=verify)
    transport._pool = httpcore.ConnectionPool(  # (httpx's own pool and limits, our backend)
        ssl_context=httpx.create_ssl_context(verify=verify), max_connections=100,
        max_keepalive_connections=20, keepalive_expiry=5.0, network_backend=_DeadlineBackend())
    return transport


@contextlib.contextmanager
def call_deadline(timeout: float | None) -> Iterator[None]:
    """Within: the sync REST call under way ends by `timeout` seconds from now, whatever the
    server trickles (a read past it is a ReadTimeout: DeadlineExceeded)."""
    token = _DEADLINE.set(None if timeout is None else time.monotonic() + timeout)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def http_verify(ca: str | None) -> ssl.SSLContext | bool:
    """httpx's verify: a context trusting the CA certificate file `ca`, or the system's roots."""
    return True if ca is None else ssl.create_default_context(cafile=ca)


def auth_metadata(api_key: str | None) -> tuple[tuple[str, str], ...]:
    """gRPC metadata carrying the API key (none without one)."""
    return () if api_key is None else (("authorization", f"Bearer {api_key}"),)


def _number(v: Any, field: str) -> float:
    """A coordinate or a time as a float: any real number (numpy's too), not a bool or a
    string, which the server refuses over REST (and protobuf would take as 1.0 or fail on)."""
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise InvalidArgument(f"{field}: must be a number, not {type(v).__name__} {v!r}", field)
    return float(v)


def _count(v: Any, field: str) -> int:
    """samples or modes: a whole number (numpy's too), not a bool, a float or a string."""
    if isinstance(v, bool):
        raise InvalidArgument(f"{field}: must be a whole number, not {v!r}", field)
    try:
        return operator.index(v)
    except TypeError:
        raise InvalidArgument(f"{field}: must be a whole number, not {type(v).__name__} "
                              f"{v!r}", field) from None


def _id(v: Any, field: str) -> str:
    """A track id: a string, or a tracker's whole number."""
    if isinstance(v, str):
        return v
    if isinstance(v, numbers.Integral) and not isinstance(v, bool):
        return str(int(v))
    raise InvalidArgument(f"{field}: must be a string (or a whole number), not "
                          f"{type(v).__name__} {v!r}", field)


def _point(p: Any, field: str) -> tuple[float, float]:
    try:
        x, y = p
    except (TypeError, ValueError):
        raise InvalidArgument(f"{field}: must be [x, y] or None, not {p!r}", field) from None
    return _number(x, f"{field}.x"), _number(y, f"{field}.y")


def to_window(window: WindowLike, samples: int = 0, modes: int = 0) -> Window:
    """{"p1": [[x, y], None, ...], ...} (or a Window) as a Window; a malformed one is
    InvalidArgument here, naming the field as the server would."""
    if isinstance(window, Window):
        return window
    if not isinstance(window, Mapping):
        raise InvalidArgument("window: must be {id: [[x, y] or None, ...]}, not "
                              f"{type(window).__name__}", "agents")
    agents = []
    for k, (i, ps) in enumerate(window.items()):
        field = f"agents[{k}]"
        if isinstance(ps, str | bytes) or not isinstance(ps, Iterable):
            raise InvalidArgument(f"{field}.positions: must be a list of [x, y] or None",
                                  f"{field}.positions")
        agents.append(AgentWindow(_id(i, f"{field}.id"), tuple(
            None if p is None else _point(p, f"{field}.positions[{j}]")
            for j, p in enumerate(ps))))
    return Window(tuple(agents), _count(samples, "samples"), _count(modes, "modes"))


def _detection(d: Any, field: str) -> Detection:
    if isinstance(d, Detection):
        if type(d.id) is str and type(d.x) is float and type(d.y) is float:
            return d
        return Detection(_id(d.id, f"{field}.id"), _number(d.x, f"{field}.x"),
                         _number(d.y, f"{field}.y"))
    if isinstance(d, Mapping):
        missing = [k for k in ("id", "x", "y") if k not in d]
        if missing:
            raise InvalidArgument(f"{field}: no {', '.join(missing)}", f"{field}.{missing[0]}")
        return Detection(_id(d["id"], f"{field}.id"), _number(d["x"], f"{field}.x"),
                         _number(d["y"], f"{field}.y"))
    try:
        i, x, y = d
    except (TypeError, ValueError):
        raise InvalidArgument(f"{field}: must be (id, x, y), {{'id', 'x', 'y'}} or a "
                              f"Detection, not {d!r}", field) from None
    return Detection(_id(i, f"{field}.id"), _number(x, f"{field}.x"), _number(y, f"{field}.y"))


def to_frame(t: float, detections: Iterable[DetectionLike] | Mapping[Any, Any],
             samples: int = 0, modes: int = 0) -> Frame:
    """A frame at t seconds from Detection objects, {"id", "x", "y"} dicts, (id, x, y)
    tuples, or one {id: (x, y)} mapping; a malformed one is InvalidArgument here."""
    if isinstance(detections, Mapping):  # {id: (x, y)}: not its keys, read as detections
        items: list[Any] = [(i, *_point(p, f"detections[{k}]"))
                            for k, (i, p) in enumerate(detections.items())]
    elif isinstance(detections, str | bytes) or not isinstance(detections, Iterable):
        raise InvalidArgument("detections: must be a list of detections", "detections")
    else:
        items = list(detections)
    return Frame(_number(t, "t"), tuple(_detection(d, f"detections[{k}]")
                                        for k, d in enumerate(items)),
                 _count(samples, "samples"), _count(modes, "modes"))


# -- REST ------------------------------------------------------------------------------------

def http_request(op: str, **kw: Any) -> tuple[str, str, Any]:
    """(method, path, JSON body) of a call."""
    sid = kw.get("session_id", "")
    if op == "predict":
        return "POST", "/v1/predict", js.window_to_json(kw["window"])
    if op == "create":  # with an id the client proposes (what a proxy routes on)
        heals = kw.get("heals")
        return "PUT", f"/v1/sessions/{sid}" + (f"?heals={heals}" if heals else ""), None
    if op == "get":
        return "GET", f"/v1/sessions/{sid}", None
    if op == "delete":
        return "DELETE", f"/v1/sessions/{sid}", None
    if op == "push":
        return "POST", f"/v1/sessions/{sid}/frames", js.frame_to_json(kw["frame"])
    raise ValueError(op)


def http_body(body: Any) -> dict[str, Any]:
    """httpx arguments of a JSON body; NaN and infinities go out as such, for the server to
    reject with the field named (httpx's own encoder would refuse them)."""
    if body is None:
        return {}
    return {"content": json.dumps(body).encode(),
            "headers": {"content-type": "application/json"}}


# A proxy's own page: its gateway statuses mean what ours do (502, no replica: retried as 503).
PROXY_ERRORS: dict[int, type[SattnError]] = {
    502: Unavailable, Unavailable.http_status: Unavailable,
    DeadlineExceeded.http_status: DeadlineExceeded}


MAX_RETRY_AFTER_S = 3600.0


def sane_retry_after(seconds: Any) -> float | None:
    """A server's retry delay as seconds the caller may wait, or None: not a number, negative,
    not finite (an HTTP-date, a typo), or capped at MAX_RETRY_AFTER_S."""
    try:
        value = float(seconds)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(value) or value < 0:
        return None
    return min(value, MAX_RETRY_AFTER_S)


def http_error(status: int, content: bytes, retry_after: str | None = None) -> SattnError:
    """The typed error of a failed REST call: ours (problem+json with a known code), else by
    its status, as a proxy's page (its gateway statuses mean what ours do)."""
    retry = sane_retry_after(retry_after) if retry_after is not None else None
    try:
        body = json.loads(content)
    except ValueError:
        body = None
    if isinstance(body, dict) and is_known_code(body.get("code")):
        field = body.get("field")
        return error_for_code(body["code"], str(body.get("detail") or body["code"]),
                              field if isinstance(field, str) else None, retry)
    return PROXY_ERRORS.get(status, SattnError)(f"HTTP {status}: {content[:200]!r}", None,
                                                retry)


def http_decode(op: str, status: int, content: bytes, retry_after: str | None = None) -> Any:
    """The call's answer; the typed error of any status but 2xx (a redirect too: none is
    followed); an answer that is not sattn's (a captive portal's page, a truncated or
    foreign body) is a SattnError saying so, never a parser's own exception."""
    if not 200 <= status < 300:
        raise http_error(status, content, retry_after)
    if op == "delete":
        return None
    try:
        body = json.loads(content)
        if op == "create":
            if not isinstance(body, dict) or not isinstance(body.get("session_id"), str):
                raise ValueError("no session_id")
            return body["session_id"]
        return {"predict": js.prediction_from_json, "get": js.session_from_json,
                "push": js.update_from_json}[op](body)
    except (ValueError, KeyError, TypeError, AttributeError, IndexError) as err:
        raise SattnError(f"HTTP {status}: not an answer of sattn's ({type(err).__name__}: "
                         f"{err}): {content[:200]!r}") from None


# -- gRPC ------------------------------------------------------------------------------------

def grpc_request(op: str, **kw: Any) -> tuple[str, Any, tuple[tuple[str, str], ...]]:
    """(stub method, request message, metadata) of a call."""
    sid = kw.get("session_id", "")
    meta = ((SESSION_HEADER, sid),) if sid else ()
    if op == "predict":
        return "Predict", cv.window_to_pb(kw["window"]), meta
    if op == "create":  # (healing: the lost session's id, for the server's log)
        heals = ((HEALS_KEY, kw["heals"]),) if kw.get("heals") else ()
        return "CreateSession", pb.CreateSessionRequest(session_id=sid), meta + heals
    if op == "get":
        return "GetSession", pb.GetSessionRequest(session_id=sid), meta
    if op == "delete":
        return "DeleteSession", pb.DeleteSessionRequest(session_id=sid), meta
    if op == "push":
        return "PushFrame", cv.frame_to_pb(kw["frame"], sid), meta
    raise ValueError(op)


def grpc_decode(op: str, m: Any) -> Any:
    return {"predict": cv.prediction_from_pb, "create": lambda s: s.session_id,
            "get": cv.session_from_pb, "delete": lambda _: None,
            "push": cv.update_from_pb}[op](m)


def _rich_details(err: grpc.RpcError) -> tuple[str | None, float | None]:
    """(field, retry after s) from the google.rpc.Status details of a failed call, if sent."""
    meta = err.trailing_metadata() if hasattr(err, "trailing_metadata") else None
    blob = next((v for k, v in meta or () if k == "grpc-status-details-bin"), None)
    if not isinstance(blob, bytes):
        return None, None
    field, retry = None, None
    try:
        status = status_pb2.Status.FromString(blob)
        for d in status.details:
            if d.Is(error_details_pb2.BadRequest.DESCRIPTOR):
                bad = error_details_pb2.BadRequest()
                d.Unpack(bad)
                field = bad.field_violations[0].field if bad.field_violations else field
            elif d.Is(error_details_pb2.RetryInfo.DESCRIPTOR):
                info = error_details_pb2.RetryInfo()
                d.Unpack(info)
                retry = sane_retry_after(info.retry_delay.seconds
                                         + info.retry_delay.nanos / 1e9)
    except DecodeError:  # (a blob, or a detail in it, that does not parse: none of it used)
        return None, None
    return field, retry


def grpc_error(err: grpc.RpcError) -> SattnError:
    """The typed error of a failed call, with the field at fault and the retry delay when the
    server sent them (a connection failure is Unavailable; a deadline that passed is
    DeadlineExceeded, not retried, as a REST timeout)."""
    code = err.code() if hasattr(err, "code") else None
    details = err.details() if hasattr(err, "details") else str(err)
    name = code.name if code is not None else "UNKNOWN"
    field, retry = _rich_details(err)
    if name == "UNAVAILABLE":
        return Unavailable(f"{name}: {details}", field, retry)
    if name == "DEADLINE_EXCEEDED":
        return DeadlineExceeded(f"{name}: {details}", field, retry)
    return error_for_code(name, details or name, field, retry)


def stream_error(err: grpc.RpcError) -> SattnError:
    """The error that ended a StreamFrames call. Our server ends a stream with no error status
    of its own (a frame's error comes inside its update), so INTERNAL there is the transport's:
    a proxy resetting the stream when its replica went away. That is Unavailable, like a
    connection lost: the stream is reopened."""
    e = grpc_error(err)
    code = err.code() if hasattr(err, "code") else None
    if code == grpc.StatusCode.INTERNAL:
        return Unavailable(f"the stream was reset: {e.message}")
    return e


def update_error(m: pb.SessionUpdate) -> SattnError | None:
    """The error inside a stream update, if any."""
    if not m.error.code:
        return None
    return error_for_code(m.error.code, m.error.message, m.error.field or None,
                          m.error.retry_after_s or None)


# -- retries and healing ---------------------------------------------------------------------

MAX_BACKOFF_S = 1.0
# A connection can go silent without closing (a NAT or a Wi-Fi access point that forgot it): a
# stream over it would wait for its next update for ever. While a call is open, the channel pings
# every KEEPALIVE_S seconds, and a ping unanswered for as long closes the connection: the call
# fails UNAVAILABLE and is retried (a stream reopened) on a new one. The server accepts pings
# that often (service/server.py; grpc's default would count pings more often than every 5 min,
# without data, as abuse).
KEEPALIVE_S = 20.0


MAX_ANSWER_BYTES = 64 * 2**20  # an answer, decoded, on either transport


class CappedBody:
    """A REST answer's body, refused past MAX_ANSWER_BYTES (as gRPC refuses one) rather than
    read whole into memory, however large a server or proxy sends it (or its gzip inflates):
    add each chunk as it is read (sync or async), then take `content`."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0

    def add(self, chunk: bytes) -> None:
        self.size += len(chunk)
        if self.size > MAX_ANSWER_BYTES:
            raise ResourceExhausted(
                f"the answer is over {MAX_ANSWER_BYTES // 2**20} MiB: not read")
        self.parts.append(chunk)

    @property
    def content(self) -> bytes:
        return b"".join(self.parts)


def channel_options(keepalive_s: float) -> tuple[tuple[str, int], ...]:
    """gRPC's own reconnect backoff starts at 1 s and grows to 120 s: a restarted server would
    be found late, so it reconnects within a second; and keepalive pings during calls every
    keepalive_s seconds (0: none)."""
    options = [("grpc.initial_reconnect_backoff_ms", 100),
               ("grpc.min_reconnect_backoff_ms", 100),
               ("grpc.max_reconnect_backoff_ms", int(MAX_BACKOFF_S * 1000)),
               # grpc's own 4 MiB would refuse, after the server's work, the answer of a server
               # whose MAX_AGENTS is raised (an answer grows with pedestrians, samples, modes)
               ("grpc.max_receive_message_length", MAX_ANSWER_BYTES)]
    if keepalive_s > 0:
        ms = max(int(keepalive_s * 1000), 1)
        options += [("grpc.keepalive_time_ms", ms), ("grpc.keepalive_timeout_ms", ms),
                    ("grpc.http2.max_pings_without_data", 0),
                    ("grpc.http2.ping_timeout_ms", ms)]  # (any ping: grpc's own wait 60 s)
    return tuple(options)


def backoff_s(attempt: int, base_s: float) -> float:
    """Exponential backoff with jitter, seconds, before retry `attempt` (0-based), at most
    MAX_BACKOFF_S."""
    return min(base_s * (2 ** attempt), MAX_BACKOFF_S) * (0.5 + random.random() / 2)


class Budget:
    """The time left for retries: `reconnect_s` from the first failure of a call."""

    def __init__(self, reconnect_s: float, base_s: float) -> None:
        self.reconnect_s, self.base_s = reconnect_s, base_s
        self.started: float | None = None
        self.attempt = 0

    def next_delay(self) -> float | None:
        """Seconds to wait before the next attempt; None when the budget is spent."""
        now = time.monotonic()
        if self.started is None:
            self.started = now
        left = self.reconnect_s - (now - self.started)
        if left <= 0:
            return None
        delay = min(backoff_s(self.attempt, self.base_s), left)
        self.attempt += 1
        return delay

    def reset(self) -> None:
        self.started, self.attempt = None, 0


class History:
    """The frames a session was sent lately, enough to rebuild it: 8 grid steps (3.2 s)."""

    def __init__(self) -> None:
        self._frames: deque[Frame] = deque()

    def add(self, f: Frame) -> None:
        self._frames.append(f)
        while self._frames and self._frames[0].t < f.t - OBS_LEN * DT - DT:
            self._frames.popleft()

    def replay(self) -> list[Frame]:
        """One frame per 0.4 s, oldest first, at most 9: what a new session needs to catch up."""
        out: list[Frame] = []
        for f in reversed(self._frames):  # newest first, one per grid step backwards
            if not out or out[-1].t - f.t >= DT - 1e-6:
                out.append(f)
        return [Frame(f.t, f.detections, 0) for f in reversed(out[:OBS_LEN + 1])]
