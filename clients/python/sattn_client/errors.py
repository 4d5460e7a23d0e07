"""The errors of the service, as the server raises them and the SDK re-raises them."""

from __future__ import annotations

from typing import ClassVar

__all__ = [
    "DeadlineExceeded", "FailedPrecondition", "InvalidArgument", "NotFound",
    "ResourceExhausted", "SattnError", "Unauthenticated", "Unavailable", "error_for_code",
    "is_known_code",
]


class SattnError(Exception):
    """Base class: `code` is the gRPC status name, `http_status` the REST status."""

    code: ClassVar[str] = "INTERNAL"
    http_status: ClassVar[int] = 500

    def __init__(self, message: str, field: str | None = None,
                 retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field  # the request field at fault, dotted (e.g. "agents[2].positions")
        self.retry_after_s = retry_after_s  # seconds after which a retry may succeed


class InvalidArgument(SattnError):
    """The request is malformed: a value, a shape or a field is wrong."""

    code, http_status = "INVALID_ARGUMENT", 422


class NotFound(SattnError):
    """The session does not exist (never did, was deleted, or expired)."""

    code, http_status = "NOT_FOUND", 404


class FailedPrecondition(SattnError):
    """The request does not fit the session's state (e.g. time going backwards)."""

    code, http_status = "FAILED_PRECONDITION", 409


class ResourceExhausted(SattnError):
    """A limit is reached: too many sessions, too many tracks, a body too large."""

    code, http_status = "RESOURCE_EXHAUSTED", 429


class Unavailable(SattnError):
    """The server is overloaded or draining; retry later."""

    code, http_status = "UNAVAILABLE", 503


class DeadlineExceeded(SattnError):
    """The request's deadline passed before its answer came. A server that answered so changed
    nothing; but a deadline that passed while the answer was on its way may hide a frame that
    was taken. Sending the same frame again is safe: the session answers its latest frame
    again."""

    code, http_status = "DEADLINE_EXCEEDED", 504


class Unauthenticated(SattnError):
    """The server wants an API key, and the call brought none that it knows."""

    code, http_status = "UNAUTHENTICATED", 401


_BY_CODE: dict[str, type[SattnError]] = {
    c.code: c for c in (InvalidArgument, NotFound, FailedPrecondition, ResourceExhausted,
                        Unavailable, DeadlineExceeded, Unauthenticated)
}


def is_known_code(code: object) -> bool:
    """True for a status name the SDK has an error class of (INTERNAL: SattnError's own)."""
    return isinstance(code, str) and (code in _BY_CODE or code == SattnError.code)


def error_for_code(code: str, message: str, field: str | None = None,
                   retry_after_s: float | None = None) -> SattnError:
    """The typed error of a status name (SattnError itself for any other, the name then at the
    head of its message, since its `code` says INTERNAL)."""
    cls = _BY_CODE.get(code)
    if cls is None:
        if code != SattnError.code and not message.startswith(code):
            message = f"{code}: {message}"
        return SattnError(message, field, retry_after_s)
    return cls(message, field, retry_after_s)
