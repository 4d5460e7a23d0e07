"""Optional API keys, for both APIs: REST `Authorization: Bearer KEY` or `X-API-Key: KEY`, gRPC
metadata `authorization: Bearer KEY` or `x-api-key: KEY`. A call without a known key gets 401 /
UNAUTHENTICATED, with one message whatever was wrong (missing, malformed or unknown). Keys are
compared in constant time, every key every time. Health, readiness and metrics stay open unless
`auth_health` is set (probes and scrapers carry no key)."""

from __future__ import annotations

import hmac
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from pathlib import Path
from typing import Any
from urllib.parse import parse_qsl

import grpc
from sattn.service.settings import Settings
from sattn_client.errors import Unauthenticated

__all__ = ["DENIED", "GrpcKeys", "RestKeys", "Keys", "load_keys"]

DENIED = ("a valid API key is required: Authorization: Bearer KEY, or X-API-Key: KEY (gRPC: the "
          "same as metadata)")
OPEN_PATHS = frozenset({"/livez", "/readyz", "/metrics"})
OPEN_GRPC = "/grpc.health.v1.Health/"
VIEWER = "/view"  # its pages and event streams may carry the key as ?key= (browsers' way)


def _query_key(query: bytes) -> bytes | None:
    for k, v in parse_qsl(query.decode("latin-1"), keep_blank_values=True):
        if k == "key":
            return v.encode("latin-1")
    return None


def load_keys(s: Settings) -> frozenset[bytes]:
    """The keys of api_keys and api_keys_file (empty: no auth)."""
    keys = [k.strip() for k in s.api_keys.split(",")]
    if s.api_keys_file is not None:
        for line in Path(s.api_keys_file).read_text().splitlines():
            keys.append(line.split("#", 1)[0].strip())
    return frozenset(k.encode() for k in keys if k)


class Keys:
    """The server's keys, and whether a call's credentials name one of them."""

    def __init__(self, keys: Iterable[bytes], auth_health: bool) -> None:
        self.keys = tuple(keys)
        self.auth_health = auth_health

    def __bool__(self) -> bool:
        return bool(self.keys)

    def known(self, given: bytes | None) -> bool:
        """Constant time in the key: every key compared, whatever matched."""
        if given is None:
            return False
        ok = False
        for k in self.keys:
            ok |= hmac.compare_digest(given, k)
        return ok

    def from_headers(self, authorization: bytes | None, api_key: bytes | None) -> bool:
        if api_key is not None:
            return self.known(api_key.strip())
        if authorization is not None:
            scheme, _, value = authorization.strip().partition(b" ")
            return scheme.lower() == b"bearer" and self.known(value.strip())
        return False


class RestKeys:
    """ASGI middleware: 401 problem+json for a request without a known key."""

    def __init__(self, app: Any, keys: Keys,
                 problem: Callable[..., Any]) -> None:
        self.app, self.keys, self.problem = app, keys, problem

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http" or not self.keys or (
                scope["path"] in OPEN_PATHS and not self.keys.auth_health):
            return await self.app(scope, receive, send)
        headers: dict[bytes, bytes] = {}
        for name, value in scope["headers"]:  # (the first of a repeated header, as Starlette)
            headers.setdefault(name, value)
        given = headers.get(b"x-api-key")
        if given is None and scope["path"].startswith(VIEWER):  # (an EventSource: ?key=)
            given = _query_key(scope.get("query_string", b""))
        if self.keys.from_headers(headers.get(b"authorization"), given):
            return await self.app(scope, receive, send)
        r = self.problem(401, DENIED, Unauthenticated.code, None,
                         {"WWW-Authenticate": 'Bearer realm="sattn"'})
        await r(scope, receive, send)


class GrpcKeys(grpc.aio.ServerInterceptor):
    """UNAUTHENTICATED for a call without a known key (health open unless auth_health)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys

    async def intercept_service(
        self, continuation: Callable[[grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler]],
        details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler:
        handler = await continuation(details)
        method = details.method or ""
        if not self.keys or handler is None or (
                method.startswith(OPEN_GRPC) and not self.keys.auth_health):
            return handler
        meta: dict[str, Any] = {}
        for key, value in details.invocation_metadata or ():
            meta.setdefault(key, value)
        as_bytes = lambda v: v if isinstance(v, bytes) else str(v).encode()  # noqa: E731
        auth, api_key = meta.get("authorization"), meta.get("x-api-key")
        if self.keys.from_headers(None if auth is None else as_bytes(auth),
                                  None if api_key is None else as_bytes(api_key)):
            return handler
        return _denying(handler)


def _denying(handler: grpc.RpcMethodHandler) -> grpc.RpcMethodHandler:
    """A handler of the same kind as `handler` that answers UNAUTHENTICATED."""
    async def deny(_request: Any, context: grpc.aio.ServicerContext) -> None:
        await context.abort(grpc.StatusCode.UNAUTHENTICATED, DENIED)

    kinds = {(False, False): grpc.unary_unary_rpc_method_handler,
             (False, True): grpc.unary_stream_rpc_method_handler,
             (True, False): grpc.stream_unary_rpc_method_handler,
             (True, True): grpc.stream_stream_rpc_method_handler}
    make = kinds[(handler.request_streaming, handler.response_streaming)]
    return make(deny, request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)
