"""sattn bench soak, briefly: sessions churn against a real server with no error, and the
report says how memory moved."""

from __future__ import annotations

from sattn.service.soak import run_soak


def test_a_short_soak_churns_sessions_without_errors(tmp_path, capsys):
    out = run_soak(minutes=0.2, concurrency=8, agents=4, every_s=4.0,
                   json_path=tmp_path / "soak.json")
    rows = out["rows"]
    assert len(rows) >= 2 and (tmp_path / "soak.json").is_file()
    last = rows[-1]
    assert last["created"] > 8 and last["deleted"] > 0 and last["errors"] == 0
    assert last["frames"] > 100
    assert "Resident memory from the first report to the last" in capsys.readouterr().out
