"""Size guardrails for the library: no function or method over 60 lines, none with more than 8 parameters.

Every module under bench/, refiner/, metrics/ and data_manifests/ is parsed with ``ast``; the CLI modules
(argparse set-up and handlers) are library code too and are measured the same way.

- Length: the span of the function's code, from its first statement after the docstring to the last line of its
  body, blank lines and comments inside included. The ``def`` line, decorators and the docstring are not counted:
  documentation is never the thing to cut to pass this rule. Nested functions count in their own right and in
  the span of the function around them.
- Parameters: positional-only, positional and keyword-only parameters, ``self``/``cls`` excluded; ``*args`` and
  ``**kwargs`` count as one each. Several values that travel together belong in a frozen dataclass.

``ALLOWED`` lists the offenders not yet split, each with its size today: the test fails if one of them grows, if
a new offender appears, or if a listed one is fixed but still listed. The goal is an empty list.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LIBRARY_DIRS = ("bench", "refiner", "metrics", "data_manifests")
MAX_LINES = 60
MAX_PARAMETERS = 8

# (kind, "path::qualified.name") -> size today; kind is "lines" or "parameters".
ALLOWED: dict[tuple[str, str], int] = {
    ("parameters", "bench/runner/run.py::run"): 11,
    ("parameters", "bench/synth/dataset.py::generate"): 13,
    ("parameters", "refiner/abstraction/correspondence.py::find_correspondences"): 12,
    ("parameters", "refiner/abstraction/fusion.py::fuse_object"): 12,
    ("parameters", "refiner/refine.py::refine_scene"): 10,
    ("parameters", "refiner/render.py::render_rgb"): 10,
}


def _code_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = node.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        body = body[1:]
    if not body:
        return 0
    end = body[-1].end_lineno
    assert end is not None
    return end - body[0].lineno + 1


def _parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    args = node.args
    names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
    if names and names[0] in ("self", "cls"):
        names = names[1:]
    return len(names) + (args.vararg is not None) + (args.kwarg is not None)


def measure(source: str, module: str) -> dict[tuple[str, str], int]:
    """Every function in ``source`` over a limit: (kind, "module::qualified.name") -> its size."""
    found: dict[tuple[str, str], int] = {}

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = f"{module}::{prefix}{child.name}"
                if (lines := _code_lines(child)) > MAX_LINES:
                    found[("lines", name)] = lines
                if (count := _parameters(child)) > MAX_PARAMETERS:
                    found[("parameters", name)] = count
                walk(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                walk(child, f"{prefix}{child.name}.")

    walk(ast.parse(source), "")
    return found


def library_offenders(root: Path = REPO) -> dict[tuple[str, str], int]:
    found: dict[tuple[str, str], int] = {}
    for d in LIBRARY_DIRS:
        for path in sorted((root / d).rglob("*.py")):
            found.update(measure(path.read_text(encoding="utf-8"), path.relative_to(root).as_posix()))
    return found


def test_measure_counts_code_lines_and_parameters():
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    source = (
        f'@decorator\ndef short(a, b):\n    """Docstring\n    on two lines."""\n{body}\n\n'
        f"def long(a, b):\n{body}\n    return x0\n\n"
        "class C:\n    def wide(self, a, b, c, d, e, f, g, *args, **kwargs):\n        pass\n"
        "    def narrow(self, a, b, c, d, e, f, g, h):\n        pass\n"
    )
    assert measure(source, "m.py") == {("lines", "m.py::long"): MAX_LINES + 1, ("parameters", "m.py::C.wide"): 9}


def test_library_functions_stay_small():
    found = library_offenders()
    print("\n".join(f"{kind:>10} {size:4d}  {name}" for (kind, name), size in sorted(found.items())))
    new = {key: size for key, size in found.items() if key not in ALLOWED}
    grown = {key: (ALLOWED[key], size) for key, size in found.items() if key in ALLOWED and size > ALLOWED[key]}
    fixed = sorted(key for key in ALLOWED if key not in found)
    assert not new, f"over {MAX_LINES} lines or {MAX_PARAMETERS} parameters: {new}"
    assert not grown, f"allow-listed functions grew (listed, now): {grown}"
    assert not fixed, f"fixed, remove from ALLOWED: {fixed}"
