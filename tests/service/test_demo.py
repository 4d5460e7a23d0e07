"""`sattn demo --url` against a running server: the viewer's URL it prints answers, and a server
without the viewer is said to be one, with how to turn it on."""

from __future__ import annotations

import httpx

from sattn.cli import main


def test_demo_against_a_server_without_the_viewer_says_so_in_one_line(server, capsys):
    assert main(["demo", "--url", server.url, "--seconds", "1"]) == 2
    out, err = capsys.readouterr()
    assert "/view/" not in out  # (no URL that would 404)
    (line,) = err.strip().splitlines()
    assert "serves no viewer" in line and "SATTN_VIEWER=1" in line and "--viewer" in line, line


def test_demo_against_a_server_with_the_viewer_prints_its_page(make_server, capsys):
    s = make_server(viewer=True)
    assert main(["demo", "--url", s.url, "--seconds", "1"]) == 0
    (url,) = [x.split(" ", 1)[1] for x in capsys.readouterr().out.splitlines()
              if x.startswith("viewer: ")]
    assert httpx.get(url).status_code == 200
