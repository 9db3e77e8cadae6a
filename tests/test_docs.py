"""The tables in docs/sitl.md are the code's: the topics, the parameters and the mode transitions."""

from __future__ import annotations

from pathlib import Path

from autopilot.modes import transitions_markdown
from autopilot.params import SPECS
from tricopter_common import topics

DOC = (Path(__file__).resolve().parents[1] / "docs" / "sitl.md").read_text()


def test_the_topic_table_is_the_code_s():
    assert topics.table_markdown() in DOC


def test_the_mode_transition_table_is_the_code_s():
    assert transitions_markdown() in DOC


def test_every_parameter_is_documented_with_its_default_and_range():
    for s in SPECS:
        row = next((ln for ln in DOC.splitlines() if ln.startswith(f"| `{s.name}` |")), None)
        assert row is not None, s.name
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert float(cells[1]) == s.default and cells[2] == f"{s.lo:g} .. {s.hi:g}", row
