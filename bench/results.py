"""The benchmarks' figures as files, and the docs' tables made from them (issue 27: no figure edited by hand).

A benchmark that keeps its figures calls :func:`write` at its end: ``bench/results/NAME.json``, its
summary with when, where (CPUs, load) and on which commit it ran. The docs' tables of those figures
are generated from the files (:data:`TABLES`: each result's table, and the doc it goes in between the
markers ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->``), as the topic table is from the code:

    python -m bench.results          # rewrite every doc's tables from bench/results/*.json
    python -m bench.results --check  # exit 1 if a doc's table is not its file's (tests/test_bench_results.py)
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def write(name: str, summary: dict[str, Any], directory: Path = RESULTS) -> Path:
    """bench/results/NAME.json: the summary, and when, where and on which commit it was measured."""
    la = os.getloadavg()
    rec = {"bench": name, "date": datetime.date.today().isoformat(), "commit": _commit(), "cpus": os.cpu_count(),
           "load_at_end": [round(x, 2) for x in la], **summary}
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.json"
    path.write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
    return path


def _f(x: float, d: int = 3) -> str:
    return f"{x:.{d}f}"


def view_overhead_table(r: dict[str, Any]) -> str:
    """docs/view.md's table of bench/view_overhead.py."""
    rows = ["| case | without the view | with it and a viewer | ratio of the medians | pairs (median) | view CPU |",
            "|---|---|---|---|---|---|"]
    for c in r["cases"]:
        pairs = ", ".join(_f(p) for p in c["pairs"])
        rows.append(f"| {c['label']} | {_f(c['median_without'])} | {_f(c['median_with'])} | {_f(c['ratio'])} "
                    f"| {pairs} ({_f(c['pairs_median'])}) | {c['view_cpu']:.1%} |")
    rows.append("")
    rows.append(f"{r['pairs']} interleaved pairs of {r['window_s']:g} s windows, {r['date']}, commit {r['commit']}, "
                f"{r['cpus']} CPUs, load average {r['load_at_end'][0]:.2f} at the end (bench/results/"
                f"view_overhead.json). Goal: ratio >= {r['goal']}.")
    return "\n".join(rows)


# result name -> (the doc its table goes in, the table of its file)
TABLES: dict[str, tuple[str, Callable[[dict[str, Any]], str]]] = {
    "view_overhead": ("docs/view.md", view_overhead_table),
}


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"


def render(name: str, directory: Path = RESULTS) -> str | None:
    """The table of result NAME from its file, None if it has none."""
    path = directory / f"{name}.json"
    if not path.exists():
        return None
    return TABLES[name][1](json.loads(path.read_text()))


def update_doc(text: str, name: str, table: str) -> str:
    """``text`` with the block between NAME's markers replaced by ``table`` (ValueError without them)."""
    begin, end = _markers(name)
    i, j = text.find(begin), text.find(end)
    if i < 0 or j < i:
        raise ValueError(f"no {begin} ... {end} block")
    return text[:i + len(begin)] + "\n" + table + "\n" + text[j:]


def stale(directory: Path = RESULTS, root: Path = ROOT) -> list[str]:
    """The results whose doc's table is not what their file makes."""
    out = []
    for name, (doc, _) in TABLES.items():
        table = render(name, directory)
        if table is None:
            continue
        text = (root / doc).read_text()
        try:
            if update_doc(text, name, table) != text:
                out.append(f"{doc}: {name}")
        except ValueError as exc:
            out.append(f"{doc}: {exc}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.results", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check; exit 1 if a table is stale")
    a = ap.parse_args(argv)
    if a.check:
        bad = stale()
        for b in bad:
            print(f"stale: {b} (python -m bench.results)", file=sys.stderr)
        return 1 if bad else 0
    for name, (doc, _) in TABLES.items():
        table = render(name)
        if table is not None:
            p = ROOT / doc
            p.write_text(update_doc(p.read_text(), name, table))
            print(f"{doc}: {name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
