"""The benchmarks' figures in bench/results/*.json, and the docs' tables generated from them (bench/results.py)."""

from __future__ import annotations

import json

import pytest

from bench import results


def test_every_docs_table_is_its_results_file() -> None:
    """A figure in the docs is the benchmark's file's: `python -m bench.results` regenerates them."""
    assert results.stale() == []
    for name, (doc, _) in results.TABLES.items():
        if (results.RESULTS / f"{name}.json").exists():
            assert results.render(name) in (results.ROOT / doc).read_text()


def test_a_result_written_renders_into_its_block(tmp_path) -> None:
    case = {"label": "N=1 lockstep speed", "median_without": 1.5, "median_with": 1.45, "ratio": 1.45 / 1.5,
            "pairs": [0.9, 1.0], "pairs_median": 0.95, "view_cpu": 0.08, "viewer_cpu_with": 0.04, "met": True,
            "viewer": True}
    path = results.write("view_overhead", {"cases": [case], "pairs": 2, "window_s": 20.0, "goal": 0.95}, tmp_path)
    rec = json.loads(path.read_text())
    assert rec["bench"] == "view_overhead" and rec["cpus"] >= 1 and len(rec["commit"]) > 0
    table = results.render("view_overhead", tmp_path)
    assert "| N=1 lockstep speed | 1.500 | 1.450 | 0.967 | 0.900, 1.000 (0.950) | 8.0% |" in table
    doc = "before\n<!-- bench:view_overhead -->\nold\n<!-- /bench:view_overhead -->\nafter\n"
    new = results.update_doc(doc, "view_overhead", table)
    assert new.startswith("before\n<!-- bench:view_overhead -->\n")
    assert new.endswith("<!-- /bench:view_overhead -->\nafter\n")
    assert "old" not in new and table in new
    assert results.update_doc(new, "view_overhead", table) == new  # idempotent
    with pytest.raises(ValueError, match="no <!-- bench:view_overhead -->"):
        results.update_doc("no markers", "view_overhead", table)
