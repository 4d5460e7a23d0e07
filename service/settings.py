"""The service's settings: environment variables SATTN_*, or the same as `sattn serve` flags."""

from __future__ import annotations

import argparse
import importlib.resources
import re
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from sattn import defaults as d

__all__ = ["DEFAULT_MODEL", "Settings", "add_settings_flags", "settings_from_flags",
           "unknown_variables"]

DEFAULT_MODEL = Path(str(importlib.resources.files("sattn.model") / "checkpoints" / "all.pt"))


class Settings(BaseSettings):
    """Built in the entry point (never at import time), so tests can make their own."""

    model_config = SettingsConfigDict(env_prefix="SATTN_", extra="forbid")

    host: str = Field("0.0.0.0", description="address both servers listen on")
    http_port: int = Field(d.HTTP_PORT, ge=0, le=65535, description="REST port (0: any free one)")
    grpc_port: int = Field(d.GRPC_PORT, ge=0, le=65535, description="gRPC port (0: any free one)")
    model: Path = Field(DEFAULT_MODEL, description="checkpoint to serve (default: the shipped "
                        "model trained on all five scenes)")
    device: Literal["auto", "cpu", "cuda"] = Field("auto", description="where the model runs")
    threads: int = Field(0, ge=0, description="torch CPU threads (0: torch's default)")
    precision: Literal["fp32", "bf16"] = Field("fp32", description="the model's matmuls: fp32, "
                                               "or bf16 (autocast; pays on a GPU, and on a CPU "
                                               "with AMX / AVX512-BF16 at 128+ pedestrians)")
    session_ttl_s: float = Field(
        d.SESSION_TTL_S, gt=0, description="idle seconds before a session is released")
    max_sessions: int = Field(d.MAX_SESSIONS, ge=1, description="open sessions at most")
    max_agents: int = Field(
        d.MAX_AGENTS, ge=1, le=d.MAX_AGENTS_CAP,
        description="pedestrians per window or session at most")
    batch_wait_ms: float = Field(
        d.BATCH_WAIT_MS, ge=0, description="how long a job waits for company")
    max_batch_agents: int = Field(
        d.MAX_BATCH_AGENTS, ge=1, description="agents per model batch at most")
    window_chunk_agent_steps: int = Field(
        d.WINDOW_CHUNK_AGENT_STEPS, ge=1, description="a window batch bigger than this (agents "
        "x steps) is observed this much at a time, with session steps served between chunks")
    queue_max: int = Field(d.QUEUE_MAX, ge=1, description="jobs waiting for the model at most; "
                           "beyond that requests get 503 / UNAVAILABLE")
    track_coast_s: float = Field(d.TRACK_COAST_S, ge=0, le=30, description="seconds a missing "
                                 "track coasts on its prediction before it is dropped")
    calibration_step: float = Field(
        d.CALIBRATION_STEP, ge=0, le=1, description="each session adapts its levels' factors "
        "to the truths it sees: log factor += this x (miss - (1 - p)) per matured prediction "
        "(0: off, the checkpoint's factors throughout)")
    samples_max: int = Field(
        d.SAMPLES_MAX, ge=0, description="sampled futures per request at most")
    max_body_bytes: int = Field(d.MAX_BODY_BYTES, ge=1024, description="largest request body "
                                "(REST and gRPC messages)")
    max_connections: int = Field(d.MAX_CONNECTIONS, ge=1, description="connections open at "
                                 "once at most, on each port (REST: a new one beyond it gets 503 "
                                 "and is closed; gRPC: it is closed)")
    grace_s: float = Field(
        d.GRACE_S, ge=0, le=300, description="seconds to finish requests on shutdown")
    drain_delay_s: float = Field(d.DRAIN_DELAY_S, ge=0, le=60, description="seconds on shutdown "
                                 "between failing readiness (gRPC health NOT_SERVING) and "
                                 "refusing new work, for proxies to stop sending any")
    log_level: str = Field("info", description="log level")
    log_format: Literal["json", "text"] = Field("json", description="logs as JSON lines (one "
                                                "per request and per session event) or text")
    api_keys: str = Field("", description="API keys, comma-separated: when any is set (here or "
                          "in api_keys_file), every call needs one (REST Authorization: Bearer "
                          "KEY or X-API-Key: KEY, gRPC metadata authorization / x-api-key)")
    api_keys_file: Path | None = Field(None, description="a file of API keys, one per line "
                                       "(# comments)")
    auth_health: bool = Field(False, description="health, readiness and metrics need a key too "
                              "(default: they stay open, for probes and scrapers)")
    tls_cert: Path | None = Field(None, description="PEM certificate (chain): serve HTTPS and "
                                  "gRPC over TLS (with tls_key)")
    tls_key: Path | None = Field(None, description="PEM private key of tls_cert")
    viewer: bool = Field(False, description="serve the live session viewer at /view (it shows "
                         "every session to whoever reaches the port; with API keys it asks for "
                         "one)")
    replica: str = Field(default_factory=socket.gethostname, description="this server's name in "
                         "every answer (REST header X-Sattn-Replica, gRPC metadata "
                         "x-sattn-replica), by default the host name")


def add_settings_flags(p: argparse.ArgumentParser) -> None:
    """One --flag per setting (default: the environment's SATTN_* or the built-in default); a
    yes-or-no setting is a switch, --NAME or --no-NAME."""
    for name, f in Settings.model_fields.items():
        kind: dict[str, Any] = (
            {"action": argparse.BooleanOptionalAction} if f.annotation is bool
            else {"choices": get_args(f.annotation)} if get_origin(f.annotation) is Literal
            else {"type": f.annotation if f.annotation in (int, float, str) else str})
        default = f.get_default(call_default_factory=True)
        shown = ({None: "none", True: "on", False: "off"}[default]
                 if default is None or isinstance(default, bool) else default if default != ""
                 else '""')
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, default=None, **kind,
                       help=f"{f.description} (SATTN_{name.upper()}, default {shown})")


def settings_from_flags(a: argparse.Namespace) -> Settings:
    given = {k: getattr(a, k) for k in Settings.model_fields if getattr(a, k, None) is not None}
    return Settings(**given)


# SATTN_* variables that are not settings and are no mistake: the model's data root, and the
# ones Kubernetes gives every pod for each Service of its namespace (sattn, sattn-replicas:
# SATTN_SERVICE_HOST, SATTN_REPLICAS_PORT_8000_TCP_ADDR, ...)
_NOT_SETTINGS = re.compile(r"SATTN_(DATA|(\w+_)?SERVICE_(HOST|PORT\w*)|(\w+_)?PORT(_\d+_\w+)?)")


def unknown_variables(environ: Mapping[str, str]) -> list[str]:
    """The SATTN_* variables of environ that name no setting (a misspelt one is ignored, so
    `sattn serve` warns of it)."""
    known = {f"SATTN_{name.upper()}" for name in Settings.model_fields}
    return sorted(k for k in environ if k.upper().startswith("SATTN_")  # (read in any case)
                  and k.upper() not in known and not _NOT_SETTINGS.fullmatch(k.upper()))
