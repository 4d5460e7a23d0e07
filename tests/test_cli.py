"""The `sattn` command as a new user meets it: its --help, the serve flags, and a port that is
taken."""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator

import httpx
import pytest
from sattn.service.settings import Settings, settings_from_flags

from sattn.cli import build_parser

COMMANDS = ("serve", "demo", "replay", "train", "evaluate", "data", "bench")


def parsers(p: argparse.ArgumentParser, path: tuple[str, ...] = ()
            ) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """p and every subcommand's parser under it, with the words that reach each."""
    yield path, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from parsers(sub, (*path, name))


def flags(path: tuple[str, ...]) -> list[argparse.Action]:
    return [a for a in dict(parsers(build_parser()))[path]._actions if a.option_strings]


def test_the_help_names_every_command():
    p = build_parser()
    assert {path[0] for path, _ in parsers(p) if path} == set(COMMANDS)
    assert p.description is not None
    for name in COMMANDS:
        assert name in p.description, name


def test_every_flag_with_a_default_shows_it():
    for path, p in parsers(build_parser()):
        for a in p._actions:
            if not a.option_strings or any(a.default is x for x in
                                           (None, False, argparse.SUPPRESS)):
                continue  # (a switch, or no default)
            shown = " ".join(map(str, a.default)) if isinstance(a.default, list) else a.default
            assert a.help is not None and f"default {shown}" in a.help, (path, a.option_strings)


def test_every_serve_flag_shows_its_variable_and_its_default():
    serve = [a for a in flags(("serve",)) if a.dest != "help"]
    assert {a.dest for a in serve} == set(Settings.model_fields)
    for a in serve:
        assert a.help is not None and f"(SATTN_{a.dest.upper()}, default " in a.help, a.dest
        assert "PydanticUndefined" not in a.help and not a.help.endswith("default )"), a.help
    replica = next(a for a in flags(("serve",)) if a.dest == "replica")
    assert replica.help is not None and f"default {socket.gethostname()})" in replica.help


def test_the_viewer_and_auth_health_are_switches_and_their_variables_still_work(monkeypatch):
    monkeypatch.delenv("SATTN_VIEWER", raising=False)
    p = build_parser()
    assert settings_from_flags(p.parse_args(["serve"])).viewer is False
    assert settings_from_flags(p.parse_args(["serve", "--viewer"])).viewer is True
    assert settings_from_flags(p.parse_args(["serve", "--auth-health"])).auth_health is True
    monkeypatch.setenv("SATTN_VIEWER", "1")
    assert settings_from_flags(p.parse_args(["serve"])).viewer is True
    assert settings_from_flags(p.parse_args(["serve", "--no-viewer"])).viewer is False


def test_a_setting_of_a_few_values_lists_them():
    choices = {a.dest: a.choices for a in flags(("serve",))}
    assert choices["device"] == ("auto", "cpu", "cuda")
    assert choices["precision"] == ("fp32", "bf16")


@pytest.mark.parametrize(("busy", "variable"), [("http_port", "SATTN_HTTP_PORT"),
                                                ("grpc_port", "SATTN_GRPC_PORT")])
def test_a_taken_port_is_one_line_that_says_which_and_how_to_choose_another(busy, variable):
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    port = taken.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SATTN_")}
    ports = {"http_port": "0", "grpc_port": "0", busy: str(port)}
    try:
        r = subprocess.run(
            [sys.executable, "-m", "sattn.cli", "serve", "--host", "127.0.0.1", "--threads", "1",
             "--device", "cpu", "--http-port", ports["http_port"], "--grpc-port",
             ports["grpc_port"]], env=env, capture_output=True, text=True, timeout=120)
    finally:
        taken.close()
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    (line,) = [x for x in r.stderr.splitlines() if str(port) in x]
    flag = "--" + busy.replace("_", "-")
    assert line.startswith("sattn: error: ") and variable in line and flag in line, line
    assert "in use" in line, line


def test_serve_prints_where_its_api_page_and_viewer_are():
    env = {k: v for k, v in os.environ.items() if not k.startswith("SATTN_")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sattn.cli", "serve", "--host", "127.0.0.1", "--http-port", "0",
         "--grpc-port", "0", "--threads", "1", "--device", "cpu", "--viewer", "--drain-delay-s",
         "0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 120)
        line = proc.stdout.readline() if ready else ""  # (the logs go to stderr)
        urls = dict(re.findall(r"(API page|viewer|gRPC) (\S+?)(?:,|$)", line.strip()))
        assert line.startswith("sattn: REST http://127.0.0.1:") and set(urls) == {
            "API page", "viewer", "gRPC"}, line
        assert urls["API page"].endswith("/docs") and urls["viewer"].endswith("/view"), line
        for page in (urls["API page"], urls["viewer"]):
            assert httpx.get(page, timeout=10).status_code == 200, page
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
