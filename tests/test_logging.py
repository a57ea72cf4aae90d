"""The library logs, the command line prints: no ``print(`` in a library module but the CLI's, and the CLI's
handler shows a result on stdout and notes and warnings on stderr, each as its message alone."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LIBRARY_DIRS = ("bench", "refiner", "metrics", "data_manifests")
PRINTING_MODULES = {"bench/cli.py"}  # the command line itself


def test_library_modules_log_instead_of_printing():
    printing = []
    for d in LIBRARY_DIRS:
        for path in sorted((REPO / d).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                    if rel not in PRINTING_MODULES:
                        printing.append(f"{rel}:{node.lineno}")
    assert not printing, f"print in library modules (log to logging.getLogger(__name__)): {printing}"


def test_cli_shows_results_on_stdout_and_notes_and_warnings_on_stderr(capsys):
    from bench.logs import NOTE, show_on_std_streams

    show_on_std_streams()
    show_on_std_streams()  # idempotent: one handler, each line once
    log = logging.getLogger("bench.some.module")
    log.info("result line 100%")
    log.log(NOTE, "validation at step 3")
    log.warning("bench: a warning")
    log.debug("not shown")
    out, err = capsys.readouterr()
    assert out == "result line 100%\n"
    assert err == "validation at step 3\nbench: a warning\n"
