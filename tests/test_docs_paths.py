"""Every repository path the README and docs/ name exists (issue 27: the docs drift as files move).

A path is a token starting with one of the repository's top-level directories (``sitl/port_check.py``,
``docker/compose.yaml``, ``tests/``); ``module.name`` tokens (``sitl/closed_loop.run_periods``) name a
module file and a name defined at its top level. Tokens with placeholders (``vehicle-N``, ``*``,
``<id>``, upper-case words such as ``DATE``) are patterns, not paths, and are skipped."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docker" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TOPS = r"\.ci|\.github|plant|autopilot|gcs_bridge|tricopter_common|sitl|tests|bench|docs|docker"
TOKEN = re.compile(rf"(?<![\w./-])((?:{TOPS})/[\w./-]*\w)")
PLACEHOLDER = re.compile(r"[*<>]|[A-Z]{2,}|-N\b|_N\b")


def _missing(token: str) -> str:
    """Why ``token`` names nothing in the repository ('' if it does)."""
    if (ROOT / token).exists():
        return ""
    head, _, tail = token.rpartition("/")
    mod, _, attr = tail.partition(".")
    src = ROOT / head / f"{mod}.py"
    if attr and src.exists():
        name = attr.split(".")[0]
        if re.search(rf"^(?:def|class|async def) {re.escape(name)}\b|^{re.escape(name)}\s*[:=]", src.read_text(),
                     re.MULTILINE):
            return ""
        return f"{src.relative_to(ROOT)} defines no {name}"
    return "no such file"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_path_a_document_names_exists(doc: Path) -> None:
    bad = {}
    for m in TOKEN.finditer(doc.read_text()):
        token = m.group(1).rstrip(".")
        if not PLACEHOLDER.search(token):
            why = _missing(token)
            if why:
                bad[token] = why
    assert not bad, f"{doc.relative_to(ROOT)} names what the repository does not have: {bad}"


def test_a_missing_file_or_name_is_caught_and_a_placeholder_is_not_a_path() -> None:
    assert _missing("sitl/no_such_module.py") == "no such file"
    assert _missing("sitl/closed_loop.no_such_name") == "sitl/closed_loop.py defines no no_such_name"
    assert _missing("sitl/closed_loop.run_periods") == "" and _missing("docker/compose.yaml") == ""
    assert [m.group(1) for m in TOKEN.finditer("see sitl/port_check.py, or docs/view.md.")] == \
        ["sitl/port_check.py", "docs/view.md"]
    assert PLACEHOLDER.search("docs/vehicle-N/log") and PLACEHOLDER.search("bench/results/*.json")
