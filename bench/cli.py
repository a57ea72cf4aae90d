"""The ``bench`` command line: thin. Each sub-command lives in its own module, which provides
``add_arguments(parser)`` and ``main(args) -> int``; every command is also a plain Python function there.

The library logs and prints nothing; :func:`main` shows its records, results on stdout and notes and warnings
on stderr (:mod:`bench.logs`). User errors (:class:`bench.errors.InputError`, :class:`refiner.mesh.MeshFileError`)
print one clear line and exit with status 2, no traceback; a run without any usable result
(:class:`bench.errors.RunFailed`) exits 1.
The ``bench`` script (:func:`console_main`) ends without the interpreter's teardown once a command has returned.
"""

from __future__ import annotations

import argparse
import atexit
import errno
import importlib
import os
import sys

# sub-command name -> module implementing it (imported lazily, so `bench eval` never imports torch).
COMMANDS: dict[str, tuple[str, str]] = {
    "eval": ("bench.eval", "evaluate a pose set (no refinement) and write AUC tables"),
    "synth": ("bench.synth", "render the synthetic YCB-Video-layout benchmark"),
    "run": ("bench.runner", "refine an initialization on a dataset (sharded, resumable)"),
    "merge": ("bench.runner", "merge the shards of a run directory into tables"),
    "basin": ("bench.basin", "basin-of-attraction sweep (rotation angle or pixel-overlap bins)"),
    "report": ("bench.report", "paper-style tables (LaTeX/Markdown/CSV), BOP CSV and figures of a run"),
    "train-descriptors": ("bench.train", "train the dense-descriptor abstraction network"),
    "fuse": ("bench.fuse", "fuse learned descriptors onto the object meshes"),
    "cache": ("bench.cache", "show the cache folder's entries; remove the least recently used"),
}


def _load(name: str):
    return importlib.import_module(COMMANDS[name][0])


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    from bench import version

    parser = argparse.ArgumentParser(prog="bench", description="arc6d: YCB-Video pose-refinement benchmark harness")
    parser.add_argument("--version", action="version", version=f"arc6d {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = None
    if argv:
        wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (_, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        # Only the selected command's module is imported (keeps `bench eval` light).
        if wanted is None or wanted == name:
            mod = _load(name)
            adder = getattr(mod, f"add_{name.replace('-', '_')}_arguments", None) or mod.add_arguments
            adder(p)
            runner = getattr(mod, f"{name.replace('-', '_')}_main", None) or mod.main
            p.set_defaults(_main=runner)
    return parser


def main(argv: list[str] | None = None) -> int:
    from bench.errors import InputError, RunFailed
    from bench.logs import show_on_std_streams
    from refiner.mesh import MeshFileError  # the library's own file error (refiner never imports bench)

    show_on_std_streams()  # the library logs (bench.logs); the command line shows its records on stdout / stderr

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except InputError as err:  # raised by an argument's type= parser (e.g. --resolution)
        command = next((a for a in argv if not a.startswith("-")), "")
        print(f"bench {command}: error: {err}", file=sys.stderr)
        return 2
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._main(args) or 0)
    except (InputError, MeshFileError) as err:
        print(f"bench {args.command}: error: {err}", file=sys.stderr)
        return 2
    except RunFailed as err:
        print(f"bench {args.command}: failed: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"bench {args.command}: interrupted; finished shards are kept", file=sys.stderr)
        return 130
    except OSError as err:
        if err.errno not in STORAGE_ERRORS and not any(os.strerror(e) in str(err) for e in STORAGE_ERRORS):
            raise  # (pyarrow's OSError carries the reason in its text only)
        where = f"{err.filename}: " if err.filename else ""
        print(
            f"bench {args.command}: error: {where}cannot write ({err.strerror or err}); free space or pick a "
            "writable folder, then rerun (finished shards are kept)",
            file=sys.stderr,
        )
        return 2


STORAGE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}
"""``OSError`` numbers of a full disk or a folder that cannot be written: the command stops with one line (exit 2),
wherever in it the write happened."""

_STATUS: list[int] = []  # the status of a command that returned (console_main), for _exit_now


def _exit_now() -> None:
    """Last exit handler of the ``bench`` script: after a command returned (and every other exit handler ran:
    they were registered later, so they run first), flush stdout / stderr and leave with its status, skipping
    the interpreter's teardown of torch, the GL context and every module (about 0.5 s of every command; it writes
    nothing: files are closed by then, temporary folders removed by their own exit handlers). An exception or
    ``SystemExit`` from argparse leaves ``_STATUS`` empty: the usual teardown and status."""
    if _STATUS:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(_STATUS[0])


def console_main() -> int:
    """The ``bench`` script: :func:`main`, then a fast exit (:func:`_exit_now`)."""
    atexit.register(_exit_now)
    status = main()
    _STATUS[:] = [status]
    return status


if __name__ == "__main__":
    sys.exit(console_main())
