"""The rules a request must satisfy, each written once: the core checks them for both wires,
and the REST schema states them (schemas.stating). Each raises a SattnError naming the field at
fault; no fastapi, grpc or torch here."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from sattn_client.errors import FailedPrecondition, InvalidArgument
from sattn_client.types import (
    MAX_COORD_M,
    MAX_ID_CHARS,
    MAX_LEVELS,
    MAX_TIME_S,
    OBS_LEN,
    SESSION_HEADER,
    SESSION_ID_PATTERN,
    TIMEOUT_HEADER,
    AgentWindow,
    Detection,
    Point,
)

from sattn import defaults

__all__ = ["SESSION_ID", "TOO_MANY_POSITIONS", "Limits", "brief", "check_after", "check_agents",
           "check_count", "check_detections", "check_frame_head", "check_named", "check_routed",
           "check_session_id", "check_session_ref", "check_timeout", "check_window_head"]


@dataclass(frozen=True)
class Limits:
    """This server's limits on a request (its settings, and the served model's K modes)."""

    max_agents: int = defaults.MAX_AGENTS
    samples_max: int = defaults.SAMPLES_MAX
    coast_s: float = defaults.TRACK_COAST_S
    modes_max: int = 0  # the served model's K (0: no modes head)
    levels: bool = False  # whether the served checkpoint has conformal factors
    calibration_step: float = defaults.CALIBRATION_STEP  # online calibration's (0: off)


# A wire converts at most this many positions of an agent: one past OBS_LEN is refused as any
# more would be, with the same error.
TOO_MANY_POSITIONS = OBS_LEN + 1


def check_count(what: str, n: int, max_agents: int) -> None:
    """At most max_agents `what` ("agents" of a window, "detections" of a frame)."""
    if n > max_agents:
        raise InvalidArgument(f"{what}: {n} {what}, more than MAX_AGENTS = {max_agents}", what)


def _check_samples(samples: int, samples_max: int) -> None:
    if not 0 <= samples <= samples_max:
        raise InvalidArgument(
            f"samples: must be between 0 and {samples_max}, not {samples}", "samples")


def _check_modes(modes: int, modes_max: int) -> None:
    """0 to the model's K modes (none for a model without the modes head)."""
    if not 0 <= modes <= modes_max:
        why = (f"must be between 0 and the model's {modes_max} modes" if modes_max
               else "must be 0: the model served has no modes head")
        raise InvalidArgument(f"modes: {why}, not {modes}", "modes")


def _check_levels(levels: Sequence[float], calibrated: bool) -> None:
    """Confidence levels: at most MAX_LEVELS numbers, each in (0, 1), none twice (none for a
    model without conformal factors)."""
    if not levels:
        return
    if not calibrated:
        raise InvalidArgument("levels: must be empty: the model served has no conformal "
                              "factors (make levels writes them into its checkpoint)", "levels")
    if len(levels) > MAX_LEVELS:
        raise InvalidArgument(f"levels: {len(levels)} levels, more than {MAX_LEVELS}", "levels")
    for k, p in enumerate(levels):
        where = f"levels[{k}]"
        if isinstance(p, bool) or not isinstance(p, float | int) or not 0 < p < 1:
            raise InvalidArgument(f"{where}: must be a number between 0 and 1 (both "
                                  f"excluded), not {p!r}", where)
        if p in levels[:k]:
            raise InvalidArgument(f"{where}: duplicate level {p!r}", where)


def check_window_head(n: int, samples: int, modes: int, levels: Sequence[float],
                      limits: Limits) -> None:
    """What a window is refused for before any agent is read: its agent count, samples, modes,
    levels."""
    check_count("agents", n, limits.max_agents)
    _check_samples(samples, limits.samples_max)
    _check_modes(modes, limits.modes_max)
    _check_levels(levels, limits.levels)


def check_frame_head(t: float, samples: int, modes: int, levels: Sequence[float], n: int,
                     limits: Limits) -> None:
    """What a frame is refused for before any detection is read: t, samples, modes, levels,
    count."""
    if not (math.isfinite(t) and abs(t) <= MAX_TIME_S):
        raise InvalidArgument(f"t: must be finite seconds within {MAX_TIME_S:g} of 0, not {t}", "t")
    _check_samples(samples, limits.samples_max)
    _check_modes(modes, limits.modes_max)
    _check_levels(levels, limits.levels)
    check_count("detections", n, limits.max_agents)


def _coord_ok(v: float) -> bool:
    """A position coordinate: finite metres, at most MAX_COORD_M from the origin."""
    return math.isfinite(v) and abs(v) <= MAX_COORD_M


def _check_coord(v: float, where: str) -> None:
    if not _coord_ok(v):
        raise InvalidArgument(f"{where}: must be finite metres within {MAX_COORD_M:g} of the "
                              f"origin, not {v}", where)


def _check_id(agent_id: str, ids: set[str], where: str) -> None:
    """A 1 to MAX_ID_CHARS character id of valid Unicode, not among `ids` (which gains it)."""
    if not agent_id:
        raise InvalidArgument(f"{where}.id: must not be empty", f"{where}.id")
    if len(agent_id) > MAX_ID_CHARS:
        raise InvalidArgument(f"{where}.id: {len(agent_id)} characters, more than "
                              f"MAX_ID_CHARS = {MAX_ID_CHARS}", f"{where}.id")
    try:
        agent_id.encode("utf-8")
    except UnicodeEncodeError:
        raise InvalidArgument(f"{where}.id: must be valid Unicode text (it holds a lone "
                              "surrogate)", f"{where}.id") from None
    if agent_id in ids:
        raise InvalidArgument(f"{where}.id: duplicate id {agent_id!r}", f"{where}.id")
    ids.add(agent_id)


def _check_positions(positions: Sequence[Point | None], where: str) -> None:
    t = len(positions)
    if not 1 <= t <= OBS_LEN:  # (a wire may convert only TOO_MANY_POSITIONS of them)
        many = t if t < 1 else f"more than {OBS_LEN}"
        raise InvalidArgument(f"{where}.positions: {many} positions, must be 1 to {OBS_LEN} "
                              "(0.4 s apart, the last at the present)", f"{where}.positions")
    if positions[-1] is None:
        raise InvalidArgument(f"{where}.positions: the last position (the present) must not "
                              "be null", f"{where}.positions")
    for k, p in enumerate(positions):
        if p is not None and (len(p) != 2 or not all(
                isinstance(v, float | int) and not isinstance(v, bool) and _coord_ok(v)
                for v in p)):
            raise InvalidArgument(
                f"{where}.positions[{k}]: must be [x, y], finite metres within "
                f"{MAX_COORD_M:g} of the origin, not {list(p)}", f"{where}.positions[{k}]")


def check_agents(agents: Sequence[AgentWindow]) -> None:
    """A window's agents: unique ids, 1 to OBS_LEN positions each, the last not null."""
    ids: set[str] = set()
    for i, a in enumerate(agents):
        _check_id(a.id, ids, f"agents[{i}]")
        _check_positions(a.positions, f"agents[{i}]")


def check_detections(detections: Sequence[Detection]) -> None:
    """A frame's detections: unique ids, finite coordinates."""
    ids: set[str] = set()
    for i, d in enumerate(detections):
        where = f"detections[{i}]"
        _check_id(d.id, ids, where)
        _check_coord(d.x, f"{where}.x")
        _check_coord(d.y, f"{where}.y")


def check_after(t: float, last: float | None) -> None:
    """A session's frames go forward in time."""
    if last is not None and t <= last:
        raise FailedPrecondition(f"t: {t} s is not after the session's latest frame at {last} s",
                                 "t")


SESSION_ID = re.compile(SESSION_ID_PATTERN)


def check_session_id(session_id: str) -> None:
    """A caller's new session id: 1 to 64 of A-Z a-z 0-9 _ - (safe in a URL, a header, a
    hash)."""
    if not SESSION_ID.fullmatch(session_id):
        raise InvalidArgument(f"session_id: {session_id[:80]!r} is not 1 to 64 characters of "
                              "A-Z a-z 0-9 _ -", "session_id")


def check_named(session_id: str) -> None:
    """A request about a session names one."""
    if not session_id:
        raise InvalidArgument("session_id: must not be empty", "session_id")


def check_session_ref(session_id: str) -> None:
    """The id of a session a request names is at most MAX_ID_CHARS (and no message repeats a
    huge id)."""
    if len(session_id) > MAX_ID_CHARS:
        raise InvalidArgument(f"session_id: {len(session_id)} characters, more than "
                              f"MAX_ID_CHARS = {MAX_ID_CHARS}", "session_id")


def brief(session_id: str) -> str:
    """A session id as messages and logs quote it: cut to MAX_ID_CHARS (a longer one is refused
    anyway), so that a megabyte of id is not echoed into an error or a log line."""
    return session_id if len(session_id) <= MAX_ID_CHARS else session_id[:MAX_ID_CHARS] + "..."


def check_routed(session_id: str, routed: str | None, route: str | None,
                 opens: bool = False) -> None:
    """A call routed by its session metadata `routed` (the proxy hashes it) must be about that
    session: one that names another may have reached the wrong replica. Through the proxy
    (`route`: the key it routed by), a call about a session without that metadata reached a
    replica at random: refused, every time, rather than NOT_FOUND on most replicas and taken on
    one; so is one whose key differs from its metadata (given twice: nginx from 1.23 hashes the
    values joined, the replica reads the first)."""
    if (session_id or opens) and routed and route and route != routed:
        raise InvalidArgument(f"{SESSION_HEADER}: the proxy routed this call by "
                              f"{brief(route)!r}, not by the session this metadata names "
                              f"({brief(routed)!r}): give it once", SESSION_HEADER)
    if not session_id:
        return
    if routed and routed != session_id:
        raise InvalidArgument(f"session_id: {brief(session_id)!r} is not the session the "
                              f"metadata {SESSION_HEADER} names ({brief(routed)!r}), which "
                              "routes the call", "session_id")
    if not routed and route and route != session_id:
        raise InvalidArgument(
            f"{SESSION_HEADER}: this call about session {brief(session_id)!r} came through "
            f"a proxy that sends each session's calls to its replica by the gRPC metadata "
            f"{SESSION_HEADER}, and it has none, so it would reach a replica at random: send "
            f"{SESSION_HEADER}: <the session id> with every session call and stream",
            SESSION_HEADER)


_DECIMAL = re.compile(r"[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?|[0-9]+\.")  # (float() takes 1_0)


def check_timeout(raw: str | None) -> float | None:
    """A request's own deadline (REST's X-Request-Timeout as sent), seconds from now: more than
    0, at most MAX_TIMEOUT_S; None for none."""
    if raw is None:
        return None
    value = float(raw) if _DECIMAL.fullmatch(raw) else math.nan
    if not (math.isfinite(value) and 0 < value <= defaults.MAX_TIMEOUT_S):
        raise InvalidArgument(f"{TIMEOUT_HEADER}: must be seconds, more than 0 and at most "
                              f"{defaults.MAX_TIMEOUT_S:g}, not {raw[:40]!r}", TIMEOUT_HEADER)
    return value
