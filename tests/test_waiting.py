"""A process that waits for others says whom it waits for, every few seconds (issue 14.5): the
world names the agents and the ground station it still waits for, an agent says it waits for
the world; real processes on a real router."""

import json
import time

import pytest

from soundseek.core.params import Scenario
from soundseek.runtime.orchestration.group import ProcessGroup
from soundseek.runtime.orchestration.launcher import scenario_args, wait_port
from soundseek.runtime.transport import zconfig


def _wait_for_line(launch, name, text, timeout=120.0):
    deadline = time.monotonic() + timeout
    while text not in launch.tail(name, 50):
        assert time.monotonic() < deadline, launch.tail(name, 50)
        time.sleep(0.2)
    return launch.tail(name, 50)


@pytest.mark.slow
def test_a_world_and_an_agent_say_whom_they_wait_for(tmp_path, monkeypatch):
    monkeypatch.setenv("SOUNDSEEK_SAY_EVERY", "0.5")  # (the reminder, every 5 s by default)
    s = Scenario().replace(multi__n_agents=2, multi__duration=5.0)
    (tmp_path / "scenario.json").write_text(json.dumps(s.to_dict()))
    endpoint = zconfig.free_tcp_endpoint()
    launch = ProcessGroup(tmp_path / "logs")
    try:
        launch.start("router", ["router", "--listen", endpoint])
        wait_port(endpoint)
        common = scenario_args(tmp_path / "scenario.json", "waits", endpoint)
        launch.start("agent1", ["agent", *common, "--id", "1"])
        world = launch.start("world", ["world", *common, "--join-timeout", "6"])
        # (a reminder before agent 1 joined names it too; the next ones do not)
        text = _wait_for_line(launch, "world", "waiting for agent 0, the ground station (")
        assert "soundseek world: waiting for agent 0, the ground station (" in text
        assert " s of 6)" in text
        text = _wait_for_line(launch, "agent1", "waiting for")
        assert "soundseek agent 1: waiting for the world" in text
        assert world.wait(120) == 4  # (EXIT_ABANDONED)
        assert "gave up after 6 s waiting for agent 0, the ground station" in launch.tail("world")
    finally:
        launch.stop()
