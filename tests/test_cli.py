"""The thin CLI: user errors become one line on stderr and exit status 2."""

from __future__ import annotations

import pytest

from bench import cli


def test_mesh_file_error_is_a_user_error(monkeypatch, capsys):
    from refiner.mesh import MeshFileError

    def boom(args):
        raise MeshFileError("/nowhere/textured.obj", "cannot read mesh", field="faces")

    parser = cli.build_parser(["eval"])
    args = parser.parse_args(["eval", "--init", "gt", "--out", "/tmp/x"])
    monkeypatch.setattr(cli, "build_parser", lambda argv: type("P", (), {"parse_args": lambda self, a: args})())
    args._main = boom
    assert cli.main(["eval"]) == 2
    err = capsys.readouterr().err
    assert "/nowhere/textured.obj: field 'faces': cannot read mesh" in err and "Traceback" not in err


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [["eval", "--init", "simple:/does/not/exist", "--out", "/tmp/arc6d_cli_x", "--data-root", "/does/not/exist"]],
)
def test_missing_data_root_is_one_line(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/does/not/exist" in err[0]


def _console(tmp_path, body: str):
    """Run ``bench.cli.console_main`` in a fresh interpreter with ``main`` replaced by ``body`` (a function
    ``fake(argv=None)``); ``sys.argv[1]`` is a file path the body may write."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # block-buffered stdout, as in a pipe
    code = f"import atexit, sys\nfrom bench import cli\n{body}\ncli.main = fake\nsys.exit(cli.console_main())\n"
    return subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "flag")], capture_output=True, text=True, timeout=120, env=env
    )


def test_console_main_exits_fast_with_the_status_after_the_other_exit_handlers(tmp_path):
    done = _console(
        tmp_path,
        "def fake(argv=None):\n"
        "    atexit.register(lambda: open(sys.argv[1], 'w').write('ran'))\n"
        "    sys.stdout.write('line\\n' * 20000)\n"
        "    sys.stderr.write('last words')\n"
        "    return 3\n",
    )
    assert done.returncode == 3
    assert done.stdout.count("line\n") == 20000 and done.stderr == "last words"  # buffers flushed
    assert (tmp_path / "flag").read_text() == "ran"  # exit handlers registered by the command ran first


def test_console_main_keeps_the_usual_exit_of_an_unexpected_error(tmp_path):
    done = _console(tmp_path, "def fake(argv=None):\n    raise RuntimeError('boom')\n")
    assert done.returncode == 1 and "Traceback" in done.stderr and "RuntimeError: boom" in done.stderr
