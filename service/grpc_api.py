"""The gRPC API (grpc.aio): a thin servicer over the core, plus health and reflection.

Errors are sent in the rich error model (google.rpc.Status with ErrorInfo, BadRequest and
RetryInfo details, as grpcio-status sends them), so that a client in any language can read
the field at fault. A request that is not a valid message is INVALID_ARGUMENT, never UNKNOWN.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, TypeVar

import grpc
from google.protobuf import any_pb2, descriptor_pool, duration_pb2
from google.protobuf.message import DecodeError, Message
from google.rpc import code_pb2, error_details_pb2, status_pb2
from grpc_health.v1 import health, health_pb2
from grpc_reflection.v1alpha import reflection, reflection_pb2
from grpc_status import rpc_status
from sattn.service import logs, rules
from sattn.service.core import DRAINING, Predictor
from sattn.service.predictions import heavy, off_loop
from sattn_client.convert_pb import (
    frame_from_pb,
    prediction_to_pb,
    session_to_pb,
    window_from_pb,
)
from sattn_client.errors import InvalidArgument, ResourceExhausted, SattnError
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.types import HEALS_KEY, MAX_ID_CHARS, SESSION_HEADER, SessionUpdate

__all__ = ["SERVICE", "add_services", "rich_status", "set_serving"]

_SERVICE = pb.DESCRIPTOR.services_by_name["Predictor"]
SERVICE = _SERVICE.full_name  # "sattn.v1.Predictor"
DOMAIN = "sattn"
REFLECTION_V1 = "grpc.reflection.v1.ServerReflection"
HEALTH = health_pb2.DESCRIPTOR.services_by_name["Health"].full_name  # "grpc.health.v1.Health"
# gRPC metadata the proxy sets on every call (deploy/nginx.conf): the key it hashed the call by,
# x-sattn-session when the call has it, else a random one of its own
ROUTE_KEY = "x-sattn-route"

T = TypeVar("T")


def _pack(m: Message) -> any_pb2.Any:
    a = any_pb2.Any()
    a.Pack(m)
    return a


def rich_status(err: SattnError) -> grpc.Status:
    """The error as a google.rpc.Status: ErrorInfo (reason = the code, the field), BadRequest
    naming the field, RetryInfo when a retry may succeed later: the status of every refused call
    (and, in a stream, the fields of its frame's Error), once core.refused has counted it."""
    meta = {"field": err.field} if err.field else {}
    details = [_pack(error_details_pb2.ErrorInfo(reason=err.code, domain=DOMAIN, metadata=meta))]
    if err.field:
        details.append(_pack(error_details_pb2.BadRequest(field_violations=[
            error_details_pb2.BadRequest.FieldViolation(field=err.field,
                                                        description=err.message)])))
    if err.retry_after_s is not None:
        delay = duration_pb2.Duration(seconds=math.ceil(err.retry_after_s))
        details.append(_pack(error_details_pb2.RetryInfo(retry_delay=delay)))
    return rpc_status.to_status(status_pb2.Status(
        code=getattr(code_pb2, err.code), message=err.message, details=details))


class _Malformed:
    """A request that was not parsed (not a message, or over MAX_BODY_BYTES), in place of the
    message: its error."""

    def __init__(self, error: SattnError) -> None:
        self.error = error


# gRPC's own limit on a received message, as a multiple of MAX_BODY_BYTES: a message between the
# two is refused by _parser like any bad request (in a stream, in its update, the stream going on);
# only one past this ends the call (RESOURCE_EXHAUSTED from the transport).
TRANSPORT_LIMIT = 4


def _parser(cls: Any, max_bytes: int) -> Callable[[bytes], Any]:
    def parse(data: bytes) -> Any:  # (the method raises the error of one that is not parsed)
        if len(data) > max_bytes:
            return _Malformed(ResourceExhausted(
                f"request: {len(data)} bytes, over the limit of {max_bytes} bytes", "request"))
        try:
            return cls.FromString(data)
        except DecodeError as err:
            why = str(err).split(": ")[-1]
            return _Malformed(InvalidArgument(
                f"request: not a valid {cls.DESCRIPTOR.full_name} message ({why})", "request"))
    return parse


REPLICA_KEY = "x-sattn-replica"  # initial metadata of every Predictor call: the replica's name


def _metadata(context: grpc.aio.ServicerContext, key: str) -> str | None:
    for k, v in context.invocation_metadata() or ():
        if k == key:
            return v if isinstance(v, str) else v.decode("latin-1")
    return None


def _log_call(method: str, status: str, start: float, request_id: str | None,
              session_id: str | None, frames: int | None = None) -> None:
    ms = round(1000 * (time.perf_counter() - start), 2)
    logs.requests_log.info("%s %s", method, status, extra={
        "api": "grpc", "method": method, "status": status, "ms": ms,
        "session_id": None if session_id is None else rules.brief(session_id),
        "request_id": logs.request_id(request_id), **({"frames": frames} if frames else {})})


# A client ends its call at its own deadline, which the server's copy (sent as a duration,
# counted from when the call arrived) trails by the call's transit: measured 6 ms on loopback.
DEADLINE_SLACK_S = 0.05


def _ended(context: grpc.aio.ServicerContext, status: str, stream: bool = False) -> str:
    """How a call ended, for its log line: a call whose deadline passed, or that the client
    cancelled, may look to the handler like a task cancelled or (a stream) like frames that
    ended; a unary call answered after its deadline got DEADLINE_EXCEEDED. (A unary call
    answered just as its client cancelled it still reads OK: grpcio tells the handler nothing
    of its answer's delivery.)"""
    if status not in ("OK", "CANCELLED"):
        return status
    left = context.time_remaining()
    if status == "OK" and not stream:  # answered, but after the deadline the client has too
        return "DEADLINE_EXCEEDED" if left is not None and left <= 0 else status
    if left is not None and left <= DEADLINE_SLACK_S:
        return "DEADLINE_EXCEEDED"
    return "CANCELLED" if status == "CANCELLED" or context.cancelled() else "OK"


class PredictorServicer:
    def __init__(self, core: Predictor) -> None:
        self.core = core

    def _check_routed(self, context: grpc.aio.ServicerContext, session_id: str,
                      opens: bool = False) -> None:
        rules.check_routed(session_id, _metadata(context, SESSION_HEADER),
                           _metadata(context, ROUTE_KEY), opens)

    def _home_id(self, context: grpc.aio.ServicerContext) -> str | None:
        """The id for a session opened by a call that names none: the key the proxy routed the
        call by, so that the later calls naming it (in their metadata) reach this replica, as
        REST's POST /v1/sessions does; None (a server-made id) for a call that came straight,
        or when that key is taken or not a valid id."""
        home = _metadata(context, ROUTE_KEY)
        free = home and self.core.peek_session(home) is None and rules.SESSION_ID.fullmatch(home)
        return home if free else None

    async def _update(self, u: SessionUpdate) -> pb.SessionUpdate:
        m = pb.SessionUpdate(session_id=u.session_id, t=u.t, steps=u.steps)
        m.prediction.CopyFrom(await self.core.encoded(u.session_id, u.prediction, "grpc",
                                                      prediction_to_pb))
        return m

    async def _answer(self, method: str, context: grpc.aio.ServicerContext, request: Any,
                      call: Callable[[], Awaitable[T]]) -> T:
        """The call's answer; a SattnError (or a malformed request) aborts with its status.
        One log line per call."""
        await context.send_initial_metadata(((REPLICA_KEY, self.core.settings.replica),))
        start, status, answer = time.perf_counter(), "OK", None
        try:
            if isinstance(request, _Malformed):
                raise request.error
            self._check_routed(context, getattr(request, "session_id", ""),
                               opens=method == "CreateSession")
            answer = await call()
            return answer
        except asyncio.CancelledError:
            status = "CANCELLED"
            raise
        except grpc.aio.AbortError:
            raise
        except Exception as err:
            refused = self.core.refused(err)
            status = refused.code
            await context.abort_with_status(rich_status(refused))
            raise
        finally:
            _log_call(method, _ended(context, status), start, _metadata(context, "x-request-id"),
                      getattr(request, "session_id", None) or getattr(answer, "session_id", None)
                      or None)  # (a session opened without an id in the message: the new one)

    async def Predict(self, request: pb.PredictRequest, context: grpc.aio.ServicerContext,
                      ) -> pb.Prediction:
        async def call() -> pb.Prediction:
            p = await self.core.predict(  # (an agent's first TOO_MANY_POSITIONS positions only)
                request, "grpc", self.core.deadline(context.time_remaining()),
                lambda m: window_from_pb(m, rules.TOO_MANY_POSITIONS))
            return await off_loop(heavy(p), prediction_to_pb, p)
        return await self._answer("Predict", context, request, call)

    async def CreateSession(self, request: pb.CreateSessionRequest,
                            context: grpc.aio.ServicerContext) -> pb.Session:
        async def call() -> pb.Session:
            sid = request.session_id or _metadata(context, SESSION_HEADER) or self._home_id(
                context)
            return session_to_pb(self.core.create_session(sid, _metadata(context, HEALS_KEY)))
        return await self._answer("CreateSession", context, request, call)

    async def GetSession(self, request: pb.GetSessionRequest,
                         context: grpc.aio.ServicerContext) -> pb.Session:
        async def call() -> pb.Session:
            return session_to_pb(self.core.get_session(request.session_id))
        return await self._answer("GetSession", context, request, call)

    async def DeleteSession(self, request: pb.DeleteSessionRequest,
                            context: grpc.aio.ServicerContext) -> pb.DeleteSessionResponse:
        async def call() -> pb.DeleteSessionResponse:
            self.core.delete_session(request.session_id)
            return pb.DeleteSessionResponse()
        return await self._answer("DeleteSession", context, request, call)

    async def PushFrame(self, request: pb.Frame, context: grpc.aio.ServicerContext,
                        ) -> pb.SessionUpdate:
        async def call() -> pb.SessionUpdate:
            return await self._update(await self.core.push(
                request.session_id, request, "grpc", self.core.deadline(context.time_remaining()),
                frame_from_pb))
        return await self._answer("PushFrame", context, request, call)

    async def StreamFrames(self, request_iterator: AsyncIterator[Any],
                           context: grpc.aio.ServicerContext) -> AsyncIterator[pb.SessionUpdate]:
        """One update per frame; a rejected frame's update carries the error instead. Once the
        server drains, the stream ends with UNAVAILABLE (after the frame in hand), so that a
        client reconnects, to another replica, at once."""
        # the stream's session: the one its metadata routes it by, else the first a frame names
        current = _metadata(context, SESSION_HEADER) or ""
        await context.send_initial_metadata(((REPLICA_KEY, self.core.settings.replica),))
        begun, frames, status = time.perf_counter(), 0, "OK"
        draining = asyncio.ensure_future(self.core.drain_started.wait())
        read: asyncio.Future[Any] | None = None
        unsent = ""  # a session this stream opened, whose first update is being written
        opened_by_stream = ""
        try:
            frames_in = aiter(request_iterator)
            while True:
                read = asyncio.ensure_future(anext(frames_in, None))
                await asyncio.wait((read, draining), return_when=asyncio.FIRST_COMPLETED)
                if not read.done():  # draining, and no frame in hand (one read is answered)
                    read.cancel()
                    status = "UNAVAILABLE"
                    await context.abort(grpc.StatusCode.UNAVAILABLE, DRAINING)
                frame = read.result()
                if frame is None:
                    break
                frames += 1
                malformed = isinstance(frame, _Malformed)
                sid = current if malformed else frame.session_id or current
                # the first session a frame names is the stream's, even if that frame is
                # refused: a later frame with no id gets its NOT_FOUND, not a new session
                current = current or sid
                t = 0.0 if malformed else frame.t
                try:
                    if malformed:
                        raise frame.error
                    if sid != opened_by_stream:  # (the stream was routed to it: it opened it)
                        self._check_routed(context, sid)
                    opened = not sid  # the stream's first good frame opens a session ...
                    u = await self.core.push(sid or None, frame, "grpc",
                                             self.core.deadline(context.time_remaining()),
                                             frame_from_pb, self._home_id(context) if opened
                                             else None)
                    if opened:
                        sid = current = opened_by_stream = u.session_id
                    try:
                        update = await self._update(u)
                    except BaseException:  # ... which is gone again unless its update is sent
                        if opened:
                            self.core.abandon_session(sid)
                            sid = current = opened_by_stream = ""
                        raise
                    unsent = sid if opened else ""  # (until the write of its update is done)
                    yield update
                    unsent = ""
                except Exception as err:  # this frame only
                    e = self.core.refused(err)
                    yield await self._refused(sid, t, pb.Error(
                        code=e.code, message=e.message, field=e.field or "",
                        retry_after_s=e.retry_after_s or 0.0))
        except asyncio.CancelledError:
            status = "CANCELLED"
            raise
        finally:
            if unsent:  # the stream ended while the first update of the session it opened
                self.core.abandon_session(unsent)  # was written: nobody knows its id
            for pending in (draining, read):
                if pending is not None:
                    pending.cancel()
            _log_call("StreamFrames", _ended(context, status, stream=True), begun,
                      _metadata(context, "x-request-id"), current or None, frames)

    async def _refused(self, sid: str, t: float, error: pb.Error) -> pb.SessionUpdate:
        """The update of a refused frame: the error, and the unchanged session's steps and
        latest prediction (when it exists)."""
        m = pb.SessionUpdate(session_id=rules.brief(sid), t=t, error=error)
        info = self.core.peek_session(sid) if sid and len(sid) <= MAX_ID_CHARS else None
        if info is not None:
            m.steps = info.steps
            if info.prediction is not None:
                m.prediction.CopyFrom(await self.core.encoded(sid, info.prediction, "grpc",
                                                              prediction_to_pb))
        return m


def _one_message(method: Callable[[Any, grpc.aio.ServicerContext], Awaitable[T]],
                 ) -> Callable[[AsyncIterator[Any], grpc.aio.ServicerContext], Awaitable[T]]:
    """A unary method as a client-streaming one (the same on the wire) that reads its one
    message itself: grpcio's asyncio server never answers a unary call half-closed without a
    whole message (no status, no reset; each held about 18 KB until the client left). Here it
    is INVALID_ARGUMENT. The call is answered on its first message, as a unary one is, without
    waiting for the client to half-close (a second message is not read)."""
    async def handle(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext) -> T:
        request = await anext(aiter(requests), None)
        if request is None:
            request = _Malformed(InvalidArgument("request: no message (the call was "
                                                 "half-closed without one)", "request"))
        return await method(request, context)
    return handle


def _handler(servicer: PredictorServicer) -> grpc.GenericRpcHandler:
    """The Predictor's methods, with parsers that turn a malformed or oversized request into an
    error."""
    core = servicer.core
    methods = {}
    for m in _SERVICE.methods:
        parse = _parser(getattr(pb, m.input_type.name), core.settings.max_body_bytes)
        answer = getattr(pb, m.output_type.name).SerializeToString
        if m.client_streaming and m.server_streaming:
            methods[m.name] = grpc.stream_stream_rpc_method_handler(
                getattr(servicer, m.name), request_deserializer=parse,
                response_serializer=answer)
        elif not (m.client_streaming or m.server_streaming):
            methods[m.name] = grpc.stream_unary_rpc_method_handler(
                _one_message(getattr(servicer, m.name)), request_deserializer=parse,
                response_serializer=answer)
        else:
            raise NotImplementedError(f"{m.name}: a method of a kind the server does not serve")
    return grpc.method_handlers_generic_handler(SERVICE, methods)


def _checked(method: Callable[..., Any], client_streaming: bool, core: Predictor,
             ) -> Callable[..., Any]:
    """A health or reflection method whose request (in a stream of them, any request) that is
    not a message is INVALID_ARGUMENT (grpcio's own parse answered UNKNOWN, naming a Python
    exception, and logged a traceback at ERROR for every such call). A method of one request
    reads it as _one_message does."""
    if client_streaming:  # (reflection: a stream of requests, a stream of answers)
        async def stream(requests: AsyncIterator[Any], context: grpc.aio.ServicerContext,
                         ) -> AsyncIterator[Any]:
            async def good() -> AsyncIterator[Any]:
                async for r in requests:
                    await _refuse(r, context, core)
                    yield r
            async for answer in method(good(), context):
                yield answer
        return stream

    async def one(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await _refuse(request, context, core)
        return await method(request, context)  # (health Watch writes its answers itself)
    return _one_message(one)


async def _refuse(request: Any, context: grpc.aio.ServicerContext, core: Predictor) -> None:
    """Abort the call with the error of a request that was not parsed."""
    if isinstance(request, _Malformed):
        await context.abort_with_status(rich_status(core.refused(request.error)))


def _checked_handlers(name: str, methods: dict[str, tuple[Any, Any, Any, bool, bool]],
                      core: Predictor) -> grpc.GenericRpcHandler:
    """name's methods {method: (handler, request class, response class, client streaming,
    server streaming)}, every one reading its requests as a stream (see _checked)."""
    handlers = {}
    for method, (handle, request, response, streams_in, streams_out) in methods.items():
        make = (grpc.stream_stream_rpc_method_handler if streams_out
                else grpc.stream_unary_rpc_method_handler)
        handlers[method] = make(_checked(handle, streams_in, core),
                                request_deserializer=_parser(request, 64 << 10),
                                response_serializer=response.SerializeToString)
    return grpc.method_handlers_generic_handler(name, handlers)


class _MethodsPool:
    """The default descriptor pool, which also finds the file of a method's full name
    (`grpcurl describe sattn.v1.Predictor.Predict` asks for it; protobuf's pool finds
    services, messages and fields, not methods)."""

    def __init__(self) -> None:
        self._pool = descriptor_pool.Default()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pool, name)

    def FindFileContainingSymbol(self, symbol: str) -> Any:  # noqa: N802 (the pool's name)
        try:
            return self._pool.FindFileContainingSymbol(symbol)
        except KeyError:
            service, _, method = symbol.rpartition(".")
            try:
                found = self._pool.FindServiceByName(service)
            except KeyError:
                raise KeyError(symbol) from None
            if method not in found.methods_by_name:
                raise
            return found.file


class _Health(health.aio.HealthServicer):
    """grpc.health.v1 with List too (grpcio's asyncio servicer leaves it unimplemented): the
    public Check of every service ever set (grpcio keeps them in a private member)."""

    def __init__(self) -> None:
        super().__init__()
        self._names = {""}  # (grpcio's servicer starts with "" SERVING)

    async def set(self, service: str, status: Any) -> None:
        self._names.add(service)
        await super().set(service, status)

    async def List(self, request: health_pb2.HealthListRequest,  # noqa: N802 (the proto's name)
                   context: grpc.aio.ServicerContext) -> health_pb2.HealthListResponse:
        return health_pb2.HealthListResponse(statuses={
            name: await self.Check(health_pb2.HealthCheckRequest(service=name), context)
            for name in sorted(self._names)})


def add_services(server: grpc.aio.Server, core: Predictor) -> health.aio.HealthServicer:
    """The predictor, grpc.health.v1 and reflection on one server; the health servicer."""
    server.add_generic_rpc_handlers((_handler(PredictorServicer(core)),))
    checks = _Health()
    request, answer = health_pb2.HealthCheckRequest, health_pb2.HealthCheckResponse
    server.add_generic_rpc_handlers((_checked_handlers(HEALTH, {
        "Check": (checks.Check, request, answer, False, False),
        "Watch": (checks.Watch, request, answer, False, True),
        "List": (checks.List, health_pb2.HealthListRequest, health_pb2.HealthListResponse,
                 False, False)}, core),))
    # Reflection v1 (what current grpcurl and Postman ask for) has the messages of v1alpha
    # under another package name: one servicer answers both. It lists only the services it can
    # describe: grpcio-reflection has no v1 descriptor, and a listed name that does not resolve
    # makes `grpcurl describe` stop there.
    names = (SERVICE, HEALTH, reflection.SERVICE_NAME)
    reflecting = reflection.aio.ReflectionServicer(names, pool=_MethodsPool())
    for name in (reflection.SERVICE_NAME, REFLECTION_V1):
        server.add_generic_rpc_handlers((_checked_handlers(name, {"ServerReflectionInfo": (
            reflecting.ServerReflectionInfo, reflection_pb2.ServerReflectionRequest,
            reflection_pb2.ServerReflectionResponse, True, True)}, core),))
    return checks


async def set_serving(checks: health.aio.HealthServicer, serving: bool) -> None:
    status = (health_pb2.HealthCheckResponse.SERVING if serving
              else health_pb2.HealthCheckResponse.NOT_SERVING)
    for name in ("", SERVICE):
        await checks.set(name, status)
