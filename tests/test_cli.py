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


@pytest.mark.parametrize("argv", [["eval", "--init", "simple:/does/not/exist", "--out", "/tmp/arc6d_cli_x",
                                   "--data-root", "/does/not/exist"]])
def test_missing_data_root_is_one_line(argv, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/does/not/exist" in err[0]
