"""House rules for what ships: the code, its docstrings and the docs say what the project does and why, not how
it got there. No commit hashes, issue numbers, dates or machine-load figures in them; those belong in the commit
log, CHANGELOG.md and the records in results/ (which may name the commit that made them)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

SHIPPED_DIRS = ("bench", "refiner", "metrics", "data_manifests", "scripts", "benchmarks", "docs", ".ci")
SHIPPED_FILES = ("README.md", "install.sh", "pyproject.toml", ".pre-commit-config.yaml")
TEXT_SUFFIXES = {".py", ".md", ".sh", ".toml", ".txt", ".cfg", ".yaml", ".yml", ".ini", ""}

_COMMIT_WORDS = r"commit|commits|revision|rev|git|since|at|vs|versus|against|before|after|baseline|export|merge|branch"
_HEX = r"(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}"
RULES: dict[str, re.Pattern] = {
    # a 7-40 digit hex word in a commit-like context: after a word such as "commit", "since", "vs" (within a few
    # words), in backticks on its own, or assigned to a *_COMMIT / *_REV name
    "commit hash": re.compile(
        rf"\b(?:{_COMMIT_WORDS})\b[^\n.;:]{{0,24}}?(?<![0-9A-Za-z_]){_HEX}(?![0-9A-Za-z_])"
        rf"|`{_HEX}`"
        rf"|_(?:COMMIT|REV|REVISION)\w*\s*=\s*['\"]{_HEX}['\"]",
        re.I,
    ),
    "issue number": re.compile(r"\bissues?[- ]?#?\d+\b|\bspeed-[AB]\b", re.I),
    "date": re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b"),
    "load figure": re.compile(
        r"\bload(?: average| avg)?(?: of| at| was)?\s*~?\d+(?:\.\d+)?\b|\bat load\b|\bload avg\b", re.I
    ),
}


def shipped_files(root: Path = REPO) -> list[Path]:
    files = [root / name for name in SHIPPED_FILES if (root / name).is_file()]
    for d in SHIPPED_DIRS:
        if (root / d).is_dir():
            files += [
                p
                for p in sorted((root / d).rglob("*"))
                if p.is_file()
                and p.suffix in TEXT_SUFFIXES
                and "__pycache__" not in p.parts
                and not p.name.startswith(".")
            ]
    return files


def findings(text: str) -> list[tuple[int, str, str]]:
    """(line number, rule, matched text) for every rule broken in ``text``."""
    out = []
    for number, line in enumerate(text.splitlines(), 1):
        for rule, pattern in RULES.items():
            out += [(number, rule, m.group(0)) for m in pattern.finditer(line)]
    return out


@pytest.mark.parametrize(
    "text, rule",
    [
        ('BASELINE_COMMIT = "ae421ea"', "commit hash"),
        ("the same window's d510dbc 2-worker run", None),  # no commit word: a bare hex word is not judged
        ("since `f71687e` the 1-worker run renders", "commit hash"),
        ("an export of d510dbc took 78.4 s", "commit hash"),
        ("compared with commit 4e1a86c9f0 here", "commit hash"),
        ("(issue 12, goal 4)", "issue number"),
        ("the issue-10 goal's ADD", "issue number"),
        ("branch speed-A's evaluation", "issue number"),
        ("idle machine, 2026-12-18: 33.0 ms", "date"),
        ("at load 5.4-6.2: 9.46 s", "load figure"),
        ("| 4.3 | load avg |", "load figure"),
        ("load 18 on the 2 cores", "load figure"),
        ("run 6999d2d858dcebaf; checkpoint descriptor_net.pt 35f561e2", None),
        ("np.load(path) reads 2048 faces", None),
        ("sha256 of the keyframe list; issues are filed elsewhere", None),
    ],
)
def test_rules_catch_process_words(text, rule):
    found = {r for _, r, _ in findings(text)}
    assert found == ({rule} if rule else set()), (text, found)


def test_shipped_files_are_scanned():
    names = {p.relative_to(REPO).as_posix() for p in shipped_files()}
    assert {"README.md", "bench/cli.py", "refiner/refine.py", "benchmarks/bm_refine.py", "docs/interfaces.md"} <= names
    assert not any(n.startswith(("results/", "tests/")) or n == "CHANGELOG.md" for n in names)


def test_no_process_words_in_shipped_code_and_docs():
    bad = []
    for path in shipped_files():
        for number, rule, match in findings(path.read_text(errors="replace")):
            bad.append(f"{path.relative_to(REPO)}:{number}: {rule}: {match!r}")
    assert not bad, (
        "commit hashes, issue numbers, dates and load figures belong in the commit log, "
        "CHANGELOG.md or results/:\n" + "\n".join(bad)
    )
