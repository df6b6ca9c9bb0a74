"""The collector's texts per problem code (codes.json) are the ones docs/collect.md shows,
name codes the server really uses, and cover every code the page itself raises."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from hdmap.bundle.validate import validate
from hdmap.collect import STATIC_FILES, problem_texts, static_text

ROOT = Path(__file__).resolve().parents[2]


def test_every_text_is_in_the_docs_table_word_for_word() -> None:
    docs = (ROOT / "docs" / "collect.md").read_text()
    texts = problem_texts()
    assert len(texts) >= 6
    for code, t in texts.items():
        assert set(t) == {"message", "fix"}, code
        assert f"| `{code}` | {t['message']} | {t['fix']} |" in docs, code


def test_every_code_is_one_the_server_gives() -> None:
    validation = (ROOT / "docs" / "bundle-format.md").read_text()
    deps = (ROOT / "src" / "hdmap" / "api" / "deps.py").read_text()
    for code in problem_texts():
        if code.startswith("auth."):
            assert f'"{code}"' in deps, code
        else:
            stream_code = re.sub(r"^[a-z]+\.", "<stream>.", code)
            assert f"`{code}`" in validation or f"`{stream_code}`" in validation, code


@pytest.mark.parametrize(("rows", "code"), [(0, "gnss.empty"), (1, "gnss.too_few_fixes")])
def test_the_validator_refuses_what_the_page_holds(tmp_path: Path, rows: int,
                                                   code: str) -> None:
    """The page's GNSS rule is the validator's: a bundle with no fix, or one, is refused
    with the code whose text the page shows."""
    bundle = tmp_path / "b"
    shutil.copytree(ROOT / "tests" / "data" / "example_bundle", bundle)
    lines = (bundle / "gnss.csv").read_text().splitlines(keepends=True)
    (bundle / "gnss.csv").write_text("".join(lines[:1 + rows]))
    report, _ = validate(bundle)
    assert code in {p.code for p in report.problems if p.severity == "error"}


def test_the_page_has_a_text_for_each_code_it_raises() -> None:
    js = static_text("collect.js")
    raised = set(re.findall(r'out\.push\("([a-z_.]+)"\)', js))
    raised |= set(re.findall(r'"(auth\.[a-z_]+)"', js))
    assert {"browser.orientation_not_absolute", "gnss.empty", "gnss.too_few_fixes",
            "auth.invalid_key", "auth.forbidden"} <= raised
    assert raised <= set(problem_texts())
    assert "codes.json" in STATIC_FILES


def test_the_page_knows_the_same_absolute_orientation_sources_as_the_validator() -> None:
    from hdmap.bundle.browser import ABSOLUTE_SOURCES

    js = static_text("collect.js")
    m = re.search(r"const ABSOLUTE_SOURCES = \[([^\]]*)\]", js)
    assert m is not None
    assert sorted(re.findall(r'"([^"]+)"', m.group(1))) == sorted(ABSOLUTE_SOURCES)
