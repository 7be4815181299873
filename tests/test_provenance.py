"""What made a result: the source digest behind reproduce's cells and the leaderboard's rows."""

from __future__ import annotations

import pytest

import haco_bench
from haco_bench.eval import runner
from haco_bench.provenance import source_digest, sources_sha256

SOURCE = '''"""A module."""
import math  # a comment


def f(x):
    """Twice x."""
    return 2 * x
'''


@pytest.mark.parametrize(
    ("edited", "same"),
    [
        (SOURCE.replace("# a comment", "# another comment"), True),
        (SOURCE.replace('"""Twice x."""', '"""x, doubled:\n    two lines."""'), True),
        (SOURCE.replace('"""A module."""\n', ""), True),
        (SOURCE.replace("2 * x", "(2 * x)").replace("\n\n\ndef", "\n\ndef"), True),
        (SOURCE.replace("2 * x", "3 * x"), False),
        (SOURCE.replace("def f(x)", "def g(x)"), False),
        (SOURCE.replace("    return 2 * x", '    return "2 * x"'), False),
    ],
)
def test_the_source_digest_ignores_comments_docstrings_and_layout_only(tmp_path, edited, same):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text(SOURCE)
    b.write_text(edited)
    assert (source_digest(a) == source_digest(b)) is same


def test_the_source_digest_reads_task_specs_by_content(tmp_path):
    a, b, c = (tmp_path / f"{n}.toml" for n in "abc")
    a.write_text("[wall]\nradius_mm = [30, 36]\n")
    b.write_text("# a note\n[wall]\nradius_mm = [ 30, 36 ]  # range\n")
    c.write_text("[wall]\nradius_mm = [30, 37]\n")
    assert source_digest(a) == source_digest(b) != source_digest(c)


def test_sources_sha256_names_each_file(tmp_path):
    a = tmp_path / "a.py"
    a.write_text(SOURCE)
    assert sources_sha256([("x/a.py", a)]) != sources_sha256([("x/b.py", a)])
    assert sources_sha256([("x/a.py", a)]).startswith("sha256:")


def test_a_docstring_edit_keeps_a_rows_task_code_current(tmp_path, monkeypatch):
    """The leaderboard's `code_sha256` reads the task code as `source_digest` does."""
    pkg = tmp_path / "haco_bench"
    (pkg / "sim").mkdir(parents=True)
    module = pkg / "sim" / "m.py"
    monkeypatch.setattr(haco_bench, "__file__", str(pkg / "__init__.py"))
    monkeypatch.setattr(runner, "code_files", lambda task: [module])
    hashes = []
    for text in (SOURCE, SOURCE.replace("Twice x.", "x, doubled."), SOURCE.replace("2 *", "3 *")):
        module.write_text(text)
        hashes.append(runner.code_sha256("open_book"))
    assert hashes[0] == hashes[1] != hashes[2]
