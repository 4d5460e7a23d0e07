"""The gRPC API (grpc.aio): a thin servicer over the core, plus health and reflection."""

from __future__ import annotations

from collections.abc import AsyncIterator, Awaitable, Callable
from typing import TypeVar

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection
from sattn_client._convert import (
    frame_from_pb,
    prediction_to_pb,
    session_to_pb,
    update_to_pb,
    window_from_pb,
)
from sattn_client._proto import predictor_pb2 as pb
from sattn_client._proto import predictor_pb2_grpc as pb_grpc
from sattn_client.errors import SattnError

from .core import Predictor

__all__ = ["SERVICE", "add_services", "set_serving"]

SERVICE = pb.DESCRIPTOR.services_by_name["Predictor"].full_name  # "sattn.v1.Predictor"


T = TypeVar("T")


async def _answer(context: grpc.aio.ServicerContext, call: Awaitable[T]) -> T:
    """The call's answer; a SattnError aborts the RPC with its status and message."""
    try:
        return await call
    except SattnError as err:
        await context.abort(grpc.StatusCode[err.code], err.message)
        raise


async def _now(fn: Callable[[], T]) -> T:
    return fn()


class PredictorServicer(pb_grpc.PredictorServicer):
    def __init__(self, core: Predictor) -> None:
        self.core = core

    async def Predict(self, request: pb.PredictRequest, context: grpc.aio.ServicerContext,
                      ) -> pb.Prediction:
        p = await _answer(context, self.core.predict(window_from_pb(request), "grpc"))
        return prediction_to_pb(p)

    async def CreateSession(self, request: pb.CreateSessionRequest,
                            context: grpc.aio.ServicerContext) -> pb.Session:
        return session_to_pb(await _answer(context, _now(self.core.create_session)))

    async def GetSession(self, request: pb.GetSessionRequest,
                         context: grpc.aio.ServicerContext) -> pb.Session:
        info = await _answer(context, _now(lambda: self.core.get_session(request.session_id)))
        return session_to_pb(info)

    async def DeleteSession(self, request: pb.DeleteSessionRequest,
                            context: grpc.aio.ServicerContext) -> pb.DeleteSessionResponse:
        await _answer(context, _now(lambda: self.core.delete_session(request.session_id)))
        return pb.DeleteSessionResponse()

    async def PushFrame(self, request: pb.Frame, context: grpc.aio.ServicerContext,
                        ) -> pb.SessionUpdate:
        u = await _answer(context, self.core.push(request.session_id, frame_from_pb(request),
                                                  "grpc"))
        return update_to_pb(u)

    async def StreamFrames(self, request_iterator: AsyncIterator[pb.Frame],
                           context: grpc.aio.ServicerContext) -> AsyncIterator[pb.SessionUpdate]:
        """One update per frame; a rejected frame's update carries the error instead."""
        current = ""
        async for frame in request_iterator:
            sid = frame.session_id or current
            try:
                if not sid:  # the stream's first frame opens a session
                    sid = current = self.core.create_session().session_id
                update = await self.core.push(sid, frame_from_pb(frame), "grpc")
                current = sid
                yield update_to_pb(update)
            except SattnError as err:
                yield pb.SessionUpdate(session_id=sid, t=frame.t,
                                       error=pb.Error(code=err.code, message=err.message))
            except Exception as err:  # a failure of the model: this frame only
                self.core.metrics.errors.labels(kind="INTERNAL").inc()
                yield pb.SessionUpdate(session_id=sid, t=frame.t, error=pb.Error(
                    code="INTERNAL", message=f"internal error: {type(err).__name__}"))


def add_services(server: grpc.aio.Server, core: Predictor) -> health.aio.HealthServicer:
    """The predictor, grpc.health.v1 and reflection on one server; the health servicer."""
    pb_grpc.add_PredictorServicer_to_server(PredictorServicer(core), server)
    checks = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(checks, server)
    names = (SERVICE, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
             reflection.SERVICE_NAME)
    reflection.enable_server_reflection(names, server)
    return checks


async def set_serving(checks: health.aio.HealthServicer, serving: bool) -> None:
    status = (health_pb2.HealthCheckResponse.SERVING if serving
              else health_pb2.HealthCheckResponse.NOT_SERVING)
    for name in ("", SERVICE):
        await checks.set(name, status)
