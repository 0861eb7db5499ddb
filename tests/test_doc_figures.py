"""The figures docs/*.md print agree with what the code computes now
(benchmarks/doc_figures.py; `python benchmarks/doc_figures.py --write` rewrites the stale ones).

The quick figures (learning runs, validate, params export: a few seconds together) run in
every suite. The slow ones (the searches of docs/tuning.md, about 3000 learning runs of both
missions, the transfer study, the real-flight predictions: 80-90 s on two cores, half of the
suite's time before issue 16) are not tests of the product but of its docs: CI checks them
beside the suite (`python benchmarks/doc_figures.py --check --slow` in .ci/run)."""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import doc_figures  # noqa: E402

QUICK = [f.name for f in doc_figures.FIGURES if not f.slow]
SLOW = [f.name for f in doc_figures.FIGURES if f.slow]


def by_name(name: str) -> doc_figures.Figure:
    return next(f for f in doc_figures.FIGURES if f.name == name)


def assert_agrees(outcome: doc_figures.Outcome) -> None:
    if outcome.status == "skipped":
        pytest.skip(outcome.message)
    assert outcome.status == "ok", "\n".join(doc_figures.describe(outcome))


@pytest.mark.parametrize("name", QUICK)
def test_quick_figure_agrees_with_the_code(name):
    assert_agrees(doc_figures.evaluate(by_name(name)))


def test_ci_checks_the_slow_figures_beside_the_suite():
    assert SLOW  # they exist, and .ci/run checks them
    assert "benchmarks/doc_figures.py --check --slow" in (ROOT / ".ci" / "run").read_text()


@pytest.mark.parametrize("figure", doc_figures.FIGURES, ids=lambda f: f.name)
def test_every_figure_is_printed_exactly_once_in_its_doc(figure):
    doc_figures.locate(figure, (ROOT / figure.doc).read_text())


def test_a_stale_doc_value_fails_and_write_restores_it(tmp_path):
    """An edited value (0.013 -> 0.014 s) drifts, is named with both values, and --write's
    rewrite puts the recomputed one back, leaving the rest of the doc as it was."""
    fig = by_name("learning.literal-divergence")
    (tmp_path / "docs").mkdir()
    original = (ROOT / fig.doc).read_text()
    stale = original.replace("**t = 0.013 s**", "**t = 0.014 s**")
    assert stale != original
    shutil.copy(ROOT / fig.doc, tmp_path / fig.doc)
    (tmp_path / fig.doc).write_text(stale)
    outcome = doc_figures.evaluate(fig, root=tmp_path)
    assert outcome.status == "drifted"
    assert any("'0.014'" in line and "'0.013'" in line for line in doc_figures.describe(outcome))
    assert doc_figures.rewrite([outcome], root=tmp_path) == [fig.doc]
    assert (tmp_path / fig.doc).read_text() == original
    assert doc_figures.evaluate(fig, root=tmp_path).status == "ok"


@pytest.mark.parametrize("doc, computed, agrees", [
    ("2.25", "2.246123", True),        # within half a unit of the printed digit
    ("2.25", "2.2561", False),
    ("4.68", "4.675000", True),        # the rounding edge itself
    ("0.6490", "0.649", True),         # trailing zeros are digits, not a different number
    ("1.7e-4", "1.71e-4", True),
    ("1.7e-4", "1.76e-4", False),
    ("12", "11.6", True),
    ("x 0.15 mm", "x 0.148 mm", True),
    ("x 0.15 mm", "y 0.148 mm", False),  # the text around the numbers must match
    ("nine", "eight", False),
])
def test_a_field_agrees_at_the_doc_s_printed_digits(doc, computed, agrees):
    assert doc_figures.agrees(doc, computed) is agrees


def test_write_mode_prints_at_the_figure_s_digits_and_check_mode_with_more():
    assert doc_figures.fixed(4.675, 2) in ("4.67", "4.68")
    with doc_figures.extra_digits(4):
        assert doc_figures.fixed(4.675, 2) == "4.675000"
        assert doc_figures.sci(1.7e-4, 2) == "1.70000e-4"
    assert doc_figures.sig(1.7e-8, 2) == "1.7e-8"


REPO_PATH = re.compile(r"\b(?:rcac_companion|sim|tests|benchmarks|missions|docs)/[\w./*-]*[\w*]")


@pytest.mark.parametrize("doc", sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"],
                         ids=lambda p: p.name)
def test_every_repository_path_a_doc_names_exists(doc):
    """A path such as `rcac_companion/learning/rcac.py` or `tests/test_pinned_*.py` names a
    file or folder of this checkout (the layout moves; the docs must follow)."""
    missing = sorted({p for p in REPO_PATH.findall(doc.read_text())
                      if not any(ROOT.glob(p)) and not (ROOT / p).exists()})
    assert not missing, f"{doc.name} names paths that do not exist: {', '.join(missing)}"
