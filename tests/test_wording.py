"""User-facing words speak of the tool, not of its issue tracker: no "#14", "issue 15" or "(#15)" in
any command's --help, in the package's docstrings and comments, or in the study file. Such a
number means nothing to a reader; the text says what a thing is and why instead."""
from __future__ import annotations

import argparse
import io
import re
import tokenize
from pathlib import Path

import pytest

from usv_nmpc.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
# "#14", "#14.6", "(#15)", "issue 16", "issue #14.2"; not a CSS colour ("#222") nor a verb ("issues the command")
REFERENCE = re.compile(r"(?<![\w&:])#\d+(\.\d+)?\b(?![0-9a-fA-F])|\bissues?\s+#?\d+", re.IGNORECASE)


def _parsers(parser: argparse.ArgumentParser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if sub.prog.split()[-1] == name:  # an alias repeats its parser
                    yield from _parsers(sub, (*path, name))


def test_no_help_text_cites_an_issue():
    seen = []
    for path, parser in _parsers(build_parser()):
        text = parser.format_help()
        seen.append(" ".join(path))
        hits = [m.group(0) for m in REFERENCE.finditer(text)]
        assert not hits, f"`usv-nmpc {' '.join(path)} --help` cites {hits}"
    assert {"", "control velocity", "reproduce", "study robustness", "dataset check"} <= set(seen)


def test_the_top_level_help_says_what_the_tool_does():
    text = " ".join(build_parser().format_help().split())
    assert "argument parsing" not in text
    assert "steer it with nonlinear MPC" in text and "exit codes" in text


def test_control_flies_any_plant_not_only_the_built_in_heron():
    text = build_parser().format_help()
    line = next(s for s in text.splitlines() if s.strip().startswith("control "))
    assert "built-in Heron" not in line


def _docs_and_comments(path: Path):
    """(line, text) of every comment and every string that stands as a statement (docstrings)."""
    src = path.read_text()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string
    import ast

    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            yield node.lineno, node.value.value


@pytest.mark.parametrize("path", sorted([*(ROOT / "src" / "usv_nmpc").rglob("*.py"), *(ROOT / "benchmarks").rglob("*.py"),
                                         *(ROOT / "examples").rglob("*.py")]),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_docstring_or_comment_cites_an_issue(path):
    hits = [f"{path.name}:{line}: {m.group(0)}" for line, text in _docs_and_comments(path)
            for m in REFERENCE.finditer(text)]
    assert not hits


def test_the_study_file_speaks_plainly():
    text = (ROOT / "studies" / "thesis.toml").read_text()
    assert not [m.group(0) for m in REFERENCE.finditer(text)]
