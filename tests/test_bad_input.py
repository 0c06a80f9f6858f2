"""Bad input to ``soundseek run`` (issue 14.6): one line on stderr and a non-zero exit, never a
traceback; an option the chosen scenario or bus cannot use is refused with the reason, and one it
can use is applied (the same run as the scenario file that sets it)."""

import json

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.app import cli
from soundseek.app.commands import options


def test_no_targets_is_refused_before_the_run_with_the_reason(tmp_path):
    r = _cli("run", "--scenario", "multi", "--targets", "0", "--out", str(tmp_path / "o"))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "n_targets must be an integer in 1..1000" in lines[0]
    assert "undefined" in lines[0]
    assert not (tmp_path / "o" / "summary.json").exists()


def _scenario(argv):
    return options.build_scenario(cli.make_parser().parse_args(["run", "--out", "unused", *argv]))


@pytest.mark.parametrize(
    "option, field, value", [("--sigma-d2", "sigma_d2", 0.1), ("--k-theta", "k_theta", 3.0)]
)
def test_measurement_noise_options_apply_to_the_multi_scenario_as_a_file_does(
    tmp_path, option, field, value
):
    f = tmp_path / "s.toml"
    f.write_text(f'kind = "multi"\n[estimation]\n{field} = {value}\n')
    by_option = _scenario(["--scenario", "multi", option, str(value)])
    by_file = _scenario(["--scenario-file", str(f)])
    default = _scenario(["--scenario", "multi"])
    assert getattr(by_option.estimation, field) == value
    assert by_option.to_dict() == by_file.to_dict()
    assert by_option.to_dict() != default.to_dict()


@pytest.mark.slow
def test_sigma_d2_changes_a_multi_run_as_the_scenario_file_does(tmp_path):
    """The reported bug: the same digest for --sigma-d2 0.01 and 0.1 on the multi scenario."""
    f = tmp_path / "s.toml"
    f.write_text('kind = "multi"\n[estimation]\nsigma_d2 = 0.1\n')
    digests = {}
    for name, extra in {
        "default": [],
        "option": ["--sigma-d2", "0.1"],
        "file": ["--scenario-file", str(f)],
    }.items():
        out = tmp_path / name
        r = _cli("run", "--scenario", "multi", "--duration", "3", "--out", str(out), *extra)
        assert r.returncode == 0, r.stderr
        digests[name] = json.loads((out / "summary.json").read_text())["digest"]
    assert digests["option"] == digests["file"]
    assert digests["option"] != digests["default"]


@pytest.mark.parametrize(
    "argv, named",
    [
        (["--listen", "tcp/127.0.0.1:7999"], "--listen applies to --bus zenoh only"),
        (["--clock", "realtime"], "--clock applies to --bus zenoh only"),
        (["--speed", "4", "--deadline", "2"], "--speed, --deadline apply to --bus zenoh only"),
        (["--agent-priority", "low"], "--agent-priority applies to --bus zenoh only"),
        (["--max-restarts", "1"], "--max-restarts applies to --bus zenoh only"),
    ],
)
def test_zenoh_only_options_are_refused_on_the_memory_bus(tmp_path, capsys, argv, named):
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--duration", "1", "--out", str(tmp_path / "o"), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"soundseek run: {named} (with --bus memory")
    assert not (tmp_path / "o").exists()


def test_the_defaults_of_zenoh_only_options_pass_on_the_memory_bus():
    from soundseek.app.commands.run import not_for_memory_bus

    args = cli.make_parser().parse_args(["run", "--out", "x", "--clock", "lockstep"])
    assert not_for_memory_bus(args) is None
    args.bus = "zenoh"
    args.speed = 3.0
    assert not_for_memory_bus(args) is None


@pytest.mark.parametrize(
    "name, text, argv, message",
    [
        (
            "s.toml",
            "[multi]\nkv = 1.5\n",
            ["run", "--scenario-file", "{file}"],
            "soundseek: bad scenario: {file}: multi.kv must be a number in (0, 1), got 1.5",
        ),
        (
            "s.json",
            '{"estimation": {"sigma": 1}}',
            ["run", "--scenario-file", "{file}"],
            "soundseek: bad scenario: {file}: estimation: unknown key 'sigma' (known: doa_noise,",
        ),
        (
            "f.toml",
            "[[link]]\nloss = 2.0\n",
            ["run", "--faults", "{file}"],
            "soundseek: bad faults file: {file}: link[0].loss must be a number in [0, 1], got 2.0",
        ),
        (
            "p.toml",
            'router = "tcp/127.0.0.1:7447"\nscenario = {}\n[hosts.a]\nrestart = "often"\n',
            ["up", "{file}"],
            "soundseek up: {file}: hosts.a.restart must be one of 'never', 'on-failure', got",
        ),
    ],
)
def test_every_bad_input_file_is_one_line_and_status_2(tmp_path, capsys, name, text, argv, message):
    """Scenario, faults and plan files alike: the file, the key path, the value and what is
    allowed, in one line, and the status of every bad input (EXIT_USAGE)."""
    from soundseek.runtime.processes.exits import EXIT_USAGE

    path = tmp_path / name
    path.write_text(text)
    argv = [a.format(file=path) for a in argv]
    if argv[0] == "run":
        argv += ["--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == EXIT_USAGE == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(message.format(file=path)), line
    assert not (tmp_path / "o" / "summary.json").exists()


def test_more_agent_processes_than_the_memory_carries_is_said_before_anything_starts(tmp_path):
    from soundseek.runtime.orchestration.launcher import NODE_MB, _available_mb, too_many_processes

    # the bound: (agents + others) processes of NODE_MB each against the memory available
    assert too_many_processes(9, 3, available_mb=12 * NODE_MB) is None
    said = too_many_processes(10, 3, available_mb=12 * NODE_MB)
    assert said.startswith("10 agent processes need about") and "at most 9 agents" in said
    # the user's path: 1024 agents (the wire's largest team) want 82 GB; nothing starts
    if (_available_mb() or 0) >= 1027 * NODE_MB:
        pytest.skip("this machine carries 1024 agent processes")
    out = tmp_path / "o"
    r = _cli("run", "--bus", "zenoh", "--agents", "1024", "--duration", "5", "--out", str(out))
    assert r.returncode == 2, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert (
        line.startswith("soundseek run: 1024 agent processes need about") and "--bus memory" in line
    )
    assert not (out / "logs").exists()  # (no process was started: none has a log)
