"""Write result tables as CSV (:data:`CSV_DECIMALS` decimals), Markdown and LaTeX (booktabs), each file atomically.

A table is a DataFrame whose first column holds row labels (``object`` for AUC tables, ``bin`` for basin
tables) and whose other columns are numbers: floats are printed with one decimal in Markdown/LaTeX,
integer columns as integers, NaN as ``--``. pandas is imported by the functions that use it (``bench eval`` reaches
:func:`ensure_out_dir` before it needs pandas). A rule separates the class rows from the ``ALL``/``MEAN`` rows.
A caption (how the numbers were made; it says SYNTHETIC for synthetic data) heads the Markdown, is the LaTeX
caption, and, since CSV has no room for a note, is written to ``<stem>.provenance.txt`` beside the CSV.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: loading pandas costs start-up time
    import pandas as pd

SUMMARY_ROWS = ("ALL", "MEAN")
CSV_DECIMALS = 4
"""Decimals of every float in a CSV table (AUC percent: 1e-4 points; the per-instance errors in
``instances.parquet`` keep full precision). Integers stay integers, NaN an empty cell."""
CSV_FLOAT_FORMAT = f"%.{CSV_DECIMALS}f"
SYNTHETIC_LABEL = "SYNTHETIC data"
"""How every output made on the embedded/generated synthetic benchmark names its data."""
GAIN_COLOUR = "green!50!black"
LOSS_COLOUR = "red"
_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"$<$",
    ">": r"$>$",
}


def data_label(synthetic: bool) -> str:
    """``"SYNTHETIC data"`` or ``"real data"``: the words captions use for a dataset."""
    return SYNTHETIC_LABEL if synthetic else "real data"


COUNT_NOTE = (
    "n: instances per row. The toolbox AUC (right-endpoint step sum) exceeds the exact area by up to "
    "1/n, so on small subsets the pooled ALL row can sit below every class row."
)


def instance_counts(table: pd.DataFrame, instances: pd.DataFrame, class_names: list[str]) -> list[int]:
    """Instances per row of an AUC table (``object`` rows; ``ALL`` and ``MEAN`` count every instance)."""
    by_name = instances["class_id"].map(lambda c: class_names[int(c) - 1]).value_counts()
    return [len(instances) if name in SUMMARY_ROWS else int(by_name.get(name, 0)) for name in table.iloc[:, 0]]


def with_counts(table: pd.DataFrame, counts: list[int] | None) -> pd.DataFrame:
    """``table`` with an integer ``n`` column after the label column (unchanged when ``counts`` is None)."""
    import pandas as pd

    if counts is None:
        return table
    out = table.copy()
    out.insert(1, "n", pd.Series(counts, dtype="int64", index=out.index))
    return out


def caption_spec(spec: str) -> str:
    """An init spec as captions show it: an absolute path is cut to its last two parts (``simple:.../a/b``),
    so no caption names a local folder; options after the path are kept."""
    kind, sep, arg = spec.partition(":")
    if not sep or not arg.startswith("/"):
        return spec
    path, comma, options = arg.partition(",")
    parts = [p for p in path.split("/") if p]
    return f"{kind}:.../{'/'.join(parts[-2:])}{comma}{options}"


def write_table(
    table: pd.DataFrame,
    out_dir,
    stem: str = "table",
    caption: str | None = None,
    label: str | None = None,
    counts: list[int] | None = None,
    display: pd.DataFrame | None = None,
    note: str | None = None,
) -> dict[str, Path]:
    """Write ``<stem>.csv``, ``<stem>.md``, ``<stem>.tex`` (and ``<stem>.provenance.txt`` with the caption)
    under ``out_dir`` (created); returns paths by suffix (``"provenance"`` for the caption file).
    ``counts`` (instances per row) adds an ``n`` column to the Markdown and LaTeX (and :data:`COUNT_NOTE`
    under the Markdown); the CSV keeps the table's own columns. ``display`` (same shape, cells already text
    where they differ, e.g. ``n < 10``) is what the Markdown and LaTeX show instead of ``table``; ``note`` a
    line under the Markdown."""
    _check_table(table)
    shown = with_counts(table if display is None else display, counts)
    cells = [[_fmt_cell(shown[c].iloc[i], shown[c]) for c in shown.columns[1:]] for i in range(len(shown))]
    names = [str(v) for v in shown.iloc[:, 0]]
    md = _md_caption(caption) + _markdown([str(c) for c in shown.columns], names, cells)
    if counts is not None:
        md += "\n" + COUNT_NOTE + "\n"
    if note:
        md += "\n" + note.strip() + "\n"
    header = " & ".join(latex_escape(str(c)) for c in shown.columns) + r" \\"
    tex = _latex(names, cells, "l" + "r" * (len(shown.columns) - 1), [header], caption, label)
    return _write_all(table, Path(out_dir), stem, md, tex, caption)


def ensure_out_dir(path, field: str = "--out") -> Path:
    """Create the output folder ``path`` (and parents) and check it can be written, before any work;
    :class:`bench.errors.InputError` naming it and ``field`` when it is a file or cannot be created/written."""
    from bench.errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(path, "exists and is not a directory", field)
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as exc:
        raise InputError(path, f"cannot create or write the output folder ({exc.strerror or exc})", field) from None
    return path


def atomic_write_text(path: Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically (:func:`bench.atomic.atomic_write`), 0666 less the umask."""
    from bench.atomic import atomic_write

    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def provenance_path(csv_path: str | Path) -> Path:
    """``<stem>.provenance.txt`` beside ``<stem>.csv``: the note a CSV has no room for."""
    csv_path = Path(csv_path)
    return csv_path.with_name(csv_path.stem + ".provenance.txt")


def write_provenance(csv_path: str | Path, caption: str) -> Path:
    """Write ``caption`` (one line) to :func:`provenance_path` of ``csv_path``; returns that path."""
    path = provenance_path(csv_path)
    atomic_write_text(path, caption.strip() + "\n")
    return path


def _md_caption(caption: str | None) -> str:
    return "" if caption is None else caption.strip() + "\n\n"


def _write_all(
    table: pd.DataFrame, out_dir: Path, stem: str, md: str, tex: str, caption: str | None = None
) -> dict[str, Path]:
    if not stem or "/" in stem or os.sep in stem:
        raise ValueError(f"stem must be a plain file name, got {stem!r}")
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {s: out_dir / f"{stem}.{s}" for s in ("csv", "md", "tex")}
    atomic_write_text(paths["csv"], table.to_csv(index=False, float_format=CSV_FLOAT_FORMAT, lineterminator="\n"))
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["tex"], tex)
    if caption is not None:
        paths["provenance"] = write_provenance(paths["csv"], caption)
    return paths


def _check_table(table: pd.DataFrame) -> None:
    import pandas as pd

    if not isinstance(table, pd.DataFrame) or table.shape[1] < 2:
        raise ValueError("table must be a DataFrame with a label column and at least one value column")


def _markdown(header: list[str], names: list[str], cells: list[list[str]]) -> str:
    def line(items):
        return "| " + " | ".join(items) + " |"

    out = [line(header), "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    out += [line([n.replace("|", r"\|"), *row]) for n, row in zip(names, cells)]
    return "\n".join(out) + "\n"


def _latex(names, cells, colspec, header_lines, caption, label) -> str:
    body = [r"\begin{tabular}{" + colspec + "}", r"\toprule", *header_lines, r"\midrule"]
    for i, (name, row) in enumerate(zip(names, cells)):
        if name in SUMMARY_ROWS and i > 0 and names[i - 1] not in SUMMARY_ROWS:
            body.append(r"\midrule")
        body.append(" & ".join(latex_escape(text) for text in (name, *row)) + r" \\")
    body += [r"\bottomrule", r"\end{tabular}"]
    if caption is None and label is None:
        return "% requires \\usepackage{booktabs}\n" + "\n".join(body) + "\n"
    wrapped = [r"\begin{table}", r"\centering"]
    if caption is not None:
        wrapped.append(r"\caption{" + latex_escape(caption) + "}")
    if label is not None:
        wrapped.append(r"\label{" + label + "}")
    return "% requires \\usepackage{booktabs}\n" + "\n".join(wrapped + body + [r"\end{table}"]) + "\n"


def latex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``_`` -> ``\\_``, ``<`` -> ``$<$``, ...)."""
    return "".join(_LATEX_SPECIALS.get(ch, ch) for ch in text)


def _fmt_cell(value, column: pd.Series) -> str:
    import pandas as pd

    if pd.api.types.is_integer_dtype(column):
        return str(int(value))
    if pd.api.types.is_numeric_dtype(column):
        return format_value(float(value))
    return str(value)


def format_value(v: float) -> str:
    """A table number with one decimal (``12.3``); ``--`` for NaN/inf; never ``-0.0``."""
    if not math.isfinite(v):
        return "--"
    text = f"{v:.1f}"
    return "0.0" if text == "-0.0" else text


def format_signed(v: float) -> str:
    """A difference with its sign and one decimal (``+1.2``, ``-0.4``); ``0.0`` when it rounds to zero,
    ``--`` for NaN/inf."""
    if not math.isfinite(v):
        return "--"
    text = f"{v:+.1f}"
    return "0.0" if text in ("+0.0", "-0.0") else text


def latex_delta(v: float) -> str:
    """:func:`format_signed` for LaTeX: a gain in :data:`GAIN_COLOUR`, a loss in :data:`LOSS_COLOUR`, a zero
    (as printed) or a missing value uncoloured (needs ``xcolor``)."""
    text = format_signed(v)
    if text in ("0.0", "--"):
        return text
    colour = GAIN_COLOUR if v > 0 else LOSS_COLOUR
    return r"\textcolor{" + colour + "}{" + text + "}"
