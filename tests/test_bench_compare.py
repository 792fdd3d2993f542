"""`benchmarks.compare`: ratios of two `benchmarks.bench` tables and the run-to-run spread."""

from __future__ import annotations

import pytest

from benchmarks.compare import main, read_table, report

HEAD = ("| backend | impl | mode | pass | size | quality | median ms | speed-up |\n"
        "|---|---|---|---|---|---|---|---|\n")


def _table(tmp_path, name, times):
    rows = "".join(f"| jax | native | soft | forward | 256x256 | {q} | {t} |  |\n"
                   for q, t in times.items())
    path = tmp_path / name
    path.write_text(f"# Benchmarks\n\nsome text\n\n{HEAD}{rows}\nMachine: x\n")
    return str(path)


def test_reads_the_case_table_only(tmp_path):
    path = _table(tmp_path, "a.md", {1: 2.0, 4: 8.5})
    assert read_table(path) == {("jax", "native", "soft", "forward", "256x256", "1"): 2.0,
                                ("jax", "native", "soft", "forward", "256x256", "4"): 8.5}


def test_ratios_take_each_sides_best_run_and_report_the_spread(tmp_path):
    a = [_table(tmp_path, "a1.md", {1: 2.0, 4: 10.0}), _table(tmp_path, "a2.md", {1: 3.0, 4: 8.0})]
    b = [_table(tmp_path, "b.md", {1: 2.2, 4: 8.0})]
    text = report(a, b, 0.05)
    assert "Run-to-run spread within A (largest max/min of a case): 1.50x" in text
    assert "within B" not in text  # one run: no spread to report
    assert "| 1 | 2 | 2.2 | 1.100 (outside) |" in text
    assert "| 4 | 8 | 8 | 1.000 |" in text
    assert "outside 1 +- 0.05: 1" in text


def test_a_file_without_a_case_table_is_an_error(tmp_path):
    bad = tmp_path / "x.md"
    bad.write_text("| a | b |\n|---|---|\n| 1 | 2 |\n")
    with pytest.raises(SystemExit, match="no benchmarks.bench case table"):
        main(["--a", str(bad), "--b", str(bad)])


def test_writes_its_report_to_out(tmp_path):
    a = _table(tmp_path, "a.md", {1: 2.0})
    main(["--a", a, "--b", a, "--out", str(tmp_path / "r.md")])
    assert "B/A median 1.000" in (tmp_path / "r.md").read_text()
