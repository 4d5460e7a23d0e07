"""sattn bench model: the crowd table RESULTS.md is written from, and the printed output and
progress of a whole run, small enough to run."""

from __future__ import annotations

from sattn.model.bench import (
    crowd_flops,
    crowd_rows,
    crowd_targets,
    format_crowd_table,
    format_head,
    format_table,
    run_bench,
)
from sattn.model.network import ModelConfig


def test_crowd_rows_time_dense_and_neighbourhoods_side_by_side() -> None:
    rows = crowd_rows([5, 12], repeats=1, neighbours=4, radius_m=0.0, dense_max=5)
    by = {(r["dtype"], r["agents"], r["dense"]) for r in rows}
    assert by == {(d, n, dense) for d in ("fp32", "bf16") for n, dense in
                  ((5, True), (5, False), (12, False))}  # dense only up to dense_max
    for r in rows:
        assert r["stream_ms"] > 0 and r["window_ms"] > 0 and r["matmul_gflops"] > 0
        edges = r["agents"] ** 2 if r["dense"] else r["agents"] * 4  # 4 nearest, no radius
        assert r["edges"] == edges
        assert r["window_gflop"] * 1e9 == crowd_flops(ModelConfig(), r["agents"], edges)
    five = [r for r in rows if r["agents"] == 5 and r["dtype"] == "fp32"]
    assert "speedup" in five[1] and "speedup" not in five[0]
    assert crowd_targets({"crowd": rows}) == []  # no row at a target's N


def test_the_bench_shows_its_progress_on_stderr_and_prints_the_same_tables(capsys) -> None:
    bench = run_bench(agents=[5], batches=[1], repeats=1, crowd=[5, 12], neighbours=4,
                      radius_m=0.0, dense_max=5)
    out, err = capsys.readouterr()
    assert out == "\n".join([format_head(bench), "", format_crowd_table(bench), "",
                             *format_table(bench).splitlines()[1:]]) + "\n"
    # 2 dtypes x (5 dense, 5 and 12 neighbourhoods) + 2 dtypes x 1 batch x 1 N
    assert "bench model" in err and "8/8" in err, err
