"""The SDK's one core, I/O-free (the sans-I/O shape of h11): inputs to domain types, the
requests of each call and transport, answers and errors back to domain types, what a port that
never answered is, retries, and a session's push, healing and stream as programs: generators
that yield what to do next (a call, a stream's read) and are sent what came of it. The sync
and async clients are thin loops that carry them out (_transport holds their sockets)."""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import operator
import random
import secrets
import threading
import time
from collections import deque
from collections.abc import Generator, Iterable, Iterator, Mapping, Sequence
from typing import Any, NamedTuple, TypeVar
from urllib.parse import urlsplit

import grpc
import httpx
from google.protobuf.message import DecodeError
from google.rpc import error_details_pb2, status_pb2

from . import convert_json as js
from . import convert_pb as cv
from .errors import (
    DeadlineExceeded,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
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
    SessionUpdate,
    Window,
)

__all__ = ["KEEPALIVE_S", "Budget", "Call", "ClientCore", "DetectionLike", "Feed",
           "FrameLike", "History", "SessionCore", "Steps", "Target", "WindowLike", "as_frame",
           "first_contact", "to_frame", "to_window"]

WindowLike = Window | Mapping[str, Sequence[Sequence[float] | None]]
DetectionLike = Detection | Mapping[str, Any] | tuple[str, float, float]
FrameLike = Frame | tuple[float, Iterable[DetectionLike]]
T = TypeVar("T")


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
        self.is_grpc, self.tls = u.scheme.startswith("grpc"), u.scheme.endswith("s")
        self.host, self.port = u.hostname or "", u.port or (80 if u.scheme == "http" else 443)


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


def _levels(v: Any) -> tuple[float, ...]:
    """Confidence levels: numbers (the server checks that they are in (0, 1), at most 8,
    none twice)."""
    if isinstance(v, str | bytes) or not isinstance(v, Iterable):
        raise InvalidArgument(f"levels: must be a list of numbers, not {type(v).__name__}",
                              "levels")
    return tuple(_number(p, f"levels[{k}]") for k, p in enumerate(v))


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


def to_window(window: WindowLike, samples: int = 0, modes: int = 0,
              levels: Iterable[float] = ()) -> Window:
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
    return Window(tuple(agents), _count(samples, "samples"), _count(modes, "modes"),
                  _levels(levels))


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
             samples: int = 0, modes: int = 0, levels: Iterable[float] = ()) -> Frame:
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
                 _count(samples, "samples"), _count(modes, "modes"), _levels(levels))


def as_frame(item: FrameLike) -> Frame:
    """A frame of a stream: a Frame, or (t, detections) as push takes them."""
    return item if isinstance(item, Frame) else to_frame(item[0], item[1])


# -- REST ------------------------------------------------------------------------------------

def http_request(op: str, **kw: Any) -> tuple[str, str, dict[str, Any]]:
    """(method, path, httpx's arguments) of a call. A JSON body goes out with NaN and infinities
    as such, for the server to reject with the field named (httpx's encoder would refuse them)."""
    path, body = f"/v1/sessions/{kw.get('session_id', '')}", None
    if op == "predict":
        method, path, body = "POST", "/v1/predict", js.window_to_json(kw["window"])
    elif op == "push":
        method, path, body = "POST", path + "/frames", js.frame_to_json(kw["frame"])
    else:  # create (with an id the client proposes: what a proxy routes on), get, delete
        method = {"create": "PUT", "get": "GET", "delete": "DELETE"}[op]
        path += f"?heals={kw['heals']}" if op == "create" and kw.get("heals") else ""
    return method, path, {} if body is None else {
        "content": json.dumps(body).encode(), "headers": {"content-type": "application/json"}}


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
    meta: tuple[tuple[str, str], ...] = ((SESSION_HEADER, sid),) if sid else ()
    if op == "predict":
        return "Predict", cv.window_to_pb(kw["window"]), meta
    if op == "push":
        return "PushFrame", cv.frame_to_pb(kw["frame"], sid), meta
    if op == "create" and kw.get("heals"):  # (healing: the lost session's id, for the log)
        meta += ((HEALS_KEY, kw["heals"]),)
    name = {"create": "CreateSession", "get": "GetSession", "delete": "DeleteSession"}[op]
    return name, getattr(pb, name + "Request")(session_id=sid), meta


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


# -- a port that never answered --------------------------------------------------------------

# What a client sends first on a port that gave it no answer yet (_transport.probe): HTTP/2's
# preface and an empty SETTINGS frame, which a gRPC server answers with its own SETTINGS frame
# and an HTTP/1.1 server with an error status line.
H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def first_contact(target: Target, err: SattnError, probed: bytes | str) -> None:
    """`err` failed a call before any answer came from the target: raise what is wrong and what
    to do, in one line, when nothing takes a connection at its port (`probed`: why) or the port
    speaks the other wire (`probed`: its answer to H2_PREFACE); else the call is retried."""
    if isinstance(probed, str):
        raise Unavailable(f"nothing answers at {target.url} ({probed}): is `sattn serve` "
                          "running? REST is on :8000, gRPC on :50051 by default") from err
    if target.is_grpc and probed.startswith(b"HTTP/"):
        raise Unavailable(f"{target.url}: this port speaks REST (HTTP/1.1), not gRPC: use "
                          f"http://{target.netloc} (gRPC is on :50051 by default)") from err
    if not target.is_grpc and probed[3:4] == b"\x04":  # the frame type of SETTINGS
        raise Unavailable(f"{target.url}: this port speaks gRPC (HTTP/2), not REST: use "
                          f"grpc://{target.netloc} (REST is on :8000 by default)") from err


# -- retries and healing ---------------------------------------------------------------------

MAX_BACKOFF_S = 1.0  # (and gRPC's reconnect backoff, _transport.channel_options)
# A connection can go silent without closing (a NAT or a Wi-Fi access point that forgot it): a
# stream over it would wait for its next update for ever. While a call is open, the channel pings
# every KEEPALIVE_S seconds, and a ping unanswered for as long closes the connection: the call
# fails UNAVAILABLE and is retried (a stream reopened) on a new one. The server accepts pings
# that often (service/server.py; grpc's default would count pings more often than every 5 min,
# without data, as abuse).
KEEPALIVE_S = 20.0
MAX_ANSWER_BYTES = 64 * 2**20  # an answer, decoded, on either transport


class CappedBody(bytearray):
    """A REST answer's body, refused past MAX_ANSWER_BYTES (as gRPC refuses one) rather than
    read whole into memory, however large a server or proxy sends it (or its gzip inflates):
    add each chunk as it is read (sync or async)."""

    def add(self, chunk: bytes) -> None:
        if len(self) + len(chunk) > MAX_ANSWER_BYTES:
            raise ResourceExhausted(
                f"the answer is over {MAX_ANSWER_BYTES // 2**20} MiB: not read")
        self.extend(chunk)


class Budget:
    """The time left for retries: `reconnect_s` from the first failure of a call."""

    started: float | None  # (monotonic s)
    attempt: int

    def __init__(self, reconnect_s: float, base_s: float) -> None:
        self.reconnect_s, self.base_s = reconnect_s, base_s
        self.reset()

    def next_delay(self) -> float | None:
        """Seconds to wait before the next attempt, None when the budget is spent: exponential
        backoff from base_s, with jitter, at most MAX_BACKOFF_S."""
        now = time.monotonic()
        self.started = now if self.started is None else self.started
        left = self.reconnect_s - (now - self.started)
        self.attempt += 1
        backoff = min(self.base_s * 2 ** (self.attempt - 1), MAX_BACKOFF_S)
        return None if left <= 0 else min(backoff * (0.5 + random.random() / 2), left)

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


class ClientCore:
    """What the sync and async clients hold: the target, the settings of their calls (see
    Client), whether a server of the target's kind answered; each connects in `_connect`."""

    def __init__(self, url: str, timeout: float | None = 10.0, reconnect_s: float = 30.0,
                 backoff_s: float = 0.1, api_key: str | None = None,
                 ca: str | None = None, keepalive_s: float = KEEPALIVE_S) -> None:
        self.target = Target(url)
        self.timeout, self.reconnect_s, self.backoff_s = timeout, reconnect_s, backoff_s
        self._auth = () if api_key is None else (("authorization", f"Bearer {api_key}"),)
        self._reached = False  # whether a server of the target's kind has answered
        self._connect(http_headers(timeout, api_key), ca, keepalive_s)

    def _connect(self, headers: dict[str, str], ca: str | None, keepalive_s: float) -> None:
        raise NotImplementedError


# -- sessions: programs that the clients carry out -------------------------------------------

# A program is a generator that yields what to do and is sent what came of it (or thrown its
# error): a Call of the client's public API; in a stream also Open, READ, SHUT and Wait; and
# the SessionUpdates to give the caller.
Program = Generator[Any, Any, T]
READ = "read"  # the open call's next message: a pb.SessionUpdate, None at its end, or its error
SHUT = "shut"  # end the open call: answered with its frames sent and not answered, oldest first


class Call(NamedTuple):
    method: str  # the client's public method, called with args
    args: tuple[Any, ...]


class Open(NamedTuple):
    session_id: str  # open a StreamFrames call for this session, its requests the Feed's


class Wait(NamedTuple):
    budget: Budget  # back off before the stream is reopened; error, when the budget is spent
    error: SattnError


class Steps(Iterator[Any]):
    """A program as a client carries it out: iterate over what it yields, setting `answer` (or
    `error`) to what came of each before the next; what it returns is then `result`."""

    def __init__(self, program: Program[Any]) -> None:
        self.program = program
        self.answer: Any = None
        self.error: BaseException | None = None
        self.result: Any = None

    def __next__(self) -> Any:
        answer, error, self.answer, self.error = self.answer, self.error, None, None
        try:
            return self.program.send(answer) if error is None else self.program.throw(error)
        except StopIteration as stop:
            self.result = stop.value
            raise StopIteration from None


class Feed:
    """The frames of one stream, fed to one gRPC call at a time (`call`, the client's), which
    pulls them with `take` and `sending` (a sync client's on grpc's thread). A frame pulled for a
    call already shut is kept for the next, so that no frame reaches a session before older ones.
    An exception of the caller's frames ends the requests and is kept in `error`, for the stream
    to raise (grpc would report it as its own "Exception iterating requests!")."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # guards the fields below
        self.epoch = 0  # the current call
        self._sent: deque[tuple[Frame, float]] = deque()  # sent in this call, unanswered, when
        self._kept: deque[Frame] = deque()  # pulled for a call shut since, not sent
        self.finished = False  # every frame pulled
        self.error: Exception | None = None
        self.call: Any = None
        self.cancelled = -1  # the last call that `watching` cancelled

    def take(self) -> Frame | None:
        """A frame pulled for an older call, to send first; None: pull the next."""
        with self._lock:
            return self._kept.popleft() if self._kept else None

    def sending(self, epoch: int, f: Frame | Exception | None) -> Frame | None:
        """f, if call `epoch` sends it now (it then waits for its answer); else None: once that
        call is shut (f is kept for the next), or the caller's frames ended (None) or raised."""
        if not isinstance(f, Frame):
            self.error, self.finished = self.error or f, True
            return None
        with self._lock:
            if epoch != self.epoch:
                self._kept.appendleft(f)
                return None
            self._sent.append((f, time.monotonic()))
            return f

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

    def watching(self, epoch: int, timeout: float) -> bool:
        """Whether call `epoch` is open and no frame has waited `timeout` seconds for its update;
        else that call is cancelled (a server that takes frames and never answers held a stream
        for ever, its pings still answered)."""
        since = self.waiting_since()
        if epoch != self.epoch or since is None or time.monotonic() - since <= timeout:
            return epoch == self.epoch
        self.cancelled = epoch
        self.call.cancel()
        return False

    def shut(self) -> list[Frame]:
        """End the open call, its requests first; its frames not answered, oldest first."""
        with self._lock:
            self.epoch += 1
            lost = [f for f, _ in self._sent]
            self._sent.clear()
        if self.call is not None:
            self.call.cancel()  # (sync in grpc and grpc.aio alike)
        return lost


class SessionCore:
    """A session as both clients hold it: its id, how many times it was rebuilt, the frames it
    was sent lately, and the programs of its push, close and stream, which its client carries
    out (calling only its public methods)."""

    def __init__(self, client: Any, session_id: str) -> None:
        self.client = client
        self.session_id = session_id
        self.healed = 0  # how many times the session was rebuilt
        self.history = History()

    def _push(self, f: Frame) -> Call:
        return Call("push", (self.session_id, f.t, f.detections, f.samples, f.modes, f.levels))

    def closing(self) -> Program[None]:
        """Delete the session on the server: one try, whatever comes of it (already gone, or
        the server away: it expires by itself after its idle time), so that leaving a `with`
        block neither waits out a retry budget nor hides the error that ended the block."""
        with contextlib.suppress(SattnError):
            yield Call("delete_session", (self.session_id, False))  # (retry=False)

    def pushing(self, frame: Frame) -> Program[SessionUpdate]:
        """One frame; on NOT_FOUND into a new session, rebuilt from the history first."""
        try:
            u = yield self._push(frame)
        except NotFound:
            self.session_id = yield Call("create_session", (new_session_id(), self.session_id))
            self.healed += 1
            for f in self.history.replay():
                with contextlib.suppress(SattnError):  # a frame it cannot take changes nothing
                    yield self._push(f)
            try:
                u = yield self._push(frame)
            except NotFound:  # unknown as soon as made: the calls do not reach where it was
                yield from self.closing()  # made (a proxy routing them elsewhere); not one per
                raise  # frame
        self.history.add(frame)
        return u

    def resending(self, frame: Frame) -> Program[SessionUpdate]:
        """Push a frame that went out on a broken stream: the server may have taken it."""
        try:
            return (yield from self.pushing(frame))
        except FailedPrecondition:  # it did: the session is already past it
            info = yield Call("get_session", (self.session_id,))
            if info.prediction is None:
                raise
            self.history.add(frame)
            return SessionUpdate(info.session_id, frame.t, info.steps, info.prediction)

    def streaming(self, feed: Feed) -> Program[None]:
        """One update per frame of `feed`, in order, over a gRPC stream: a frame the server
        rejects raises its error; NOT_FOUND heals the session, and a broken stream is reopened
        for up to the client's reconnect_s; a frame unanswered past its timeout raises
        DeadlineExceeded."""
        budget = Budget(self.client.reconnect_s, self.client.backoff_s)
        while True:
            yield Open(self.session_id)
            refused: list[Frame] = []  # refused, retryably: not taken
            while (m := (yield READ)) is not None and not isinstance(m, BaseException):
                f = feed.answered()
                err = update_error(m)
                if err is None:
                    budget.reset()
                    self.history.add(f)
                    yield cv.update_from_pb(m)
                elif isinstance(err, NotFound | Unavailable):  # heal, or retry
                    refused = [f]
                    break
                else:
                    raise err
            else:  # the call ended, or failed
                if m is not None and feed.cancelled == feed.epoch:
                    raise DeadlineExceeded(f"no update for a frame within "
                                           f"{self.client.timeout:g} s") from m
                if feed.error is not None:
                    raise feed.error from None
                if m is None and feed.finished and feed.waiting_since() is None:
                    return  # every frame sent and answered
                e: SattnError = Unavailable("the stream ended early")  # (frames unanswered)
                if m is not None and not isinstance(e := stream_error(m), Unavailable):
                    raise e from m
                yield Wait(budget, e)  # then reopened
            lost = yield SHUT  # this call sends nothing more; a new one takes over
            for f in refused:  # in order, before any newer frame (healing first if need be)
                yield (yield from self.pushing(f))
            for f in lost:
                yield (yield from self.resending(f))
            if refused or lost:
                budget.reset()  # (they went through: the stream is making progress)
