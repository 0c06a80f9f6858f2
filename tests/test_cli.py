"""The command line's contract: ``--version``, and bad input as a one-line error, never a
traceback (argparse's own errors and the handlers' checks exit with status 2)."""

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

import soundseek
from soundseek.app import cli


def test_version_prints_the_package_version():
    r = _cli("--version", timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"soundseek {soundseek.__version__}\n"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "--out", "{file}"], "argument --out: {file} is a file, not a directory"),
        (["ground-station", "--out", "{file}"], "is a file, not a directory"),
        (["certs", "--out", "{file}"], "is a file, not a directory"),
        (["plot", "{dir}", "--out", "{file}"], "is a file, not a directory"),
        (["run", "--out", "{file}/sub"], "soundseek run: cannot make --out {file}/sub: "),
        (
            ["run", "--out", "{dir}", "--bus", "zenoh", "--clock", "realtime", "--speed", "-3"],
            "argument --speed: expected a positive number, not '-3'",
        ),
        (
            ["world", "--clock", "realtime", "--speed", "0"],
            "argument --speed: expected a positive number, not '0'",
        ),
        (
            ["table1", "--out", "{dir}", "--time-limit", "-1"],
            "argument --time-limit: expected a positive number",
        ),
        (
            ["table2", "--out", "{dir}", "--seed", "-1"],
            "argument --seed: expected a whole number >= 0",
        ),
        (
            ["robustness", "--out", "{dir}", "--seed", "x"],
            "argument --seed: expected a whole number",
        ),
        (["plot", "{file}", "--out", "{dir}"], "soundseek plot: {file} is not a readable MCAP log"),
    ],
)
def test_bad_input_is_a_one_line_error_with_status_2(tmp_path, capsys, argv, message):
    names = {"file": tmp_path / "afile", "dir": tmp_path / "d"}
    names["file"].write_bytes(b"neither a directory nor an MCAP log")
    with pytest.raises(SystemExit) as exc:
        cli.main([a.format(**names) for a in argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message.format(**names) in err.splitlines()[-1]
    assert "Traceback" not in err


def test_an_unreadable_scenario_file_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--scenario-file", str(path), "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"soundseek: bad scenario: cannot parse {path}: ")
