"""tests/conftest.py's realism requirements, run in a scratch test tree: probed at setup, never
at collection; an unmet one skips with its reason and is listed in the terminal summary, and
fails the test when SOUNDSEEK_REQUIRE_NETNS=1.

The scratch tree holds a copy of this conftest, a stand-in ``netns`` module whose probe records
each call in a file and reports the requirement unmet, and one test that needs it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

STUB = textwrap.dedent("""
    from pathlib import Path

    def netns_unavailable_reason():
        with open(Path(__file__).with_name("probed"), "a") as f:
            f.write("netns\\n")
        return "stub: namespaces unavailable here"
""")

TEST = textwrap.dedent("""
    import pytest

    @pytest.mark.needs("netns")
    def test_across_hosts():
        assert True

    def test_plain():
        assert True
""")


@pytest.fixture
def tree(tmp_path):
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    shutil.copy(HERE / "support.py", tmp_path / "support.py")
    (tmp_path / "netns.py").write_text(STUB)
    (tmp_path / "test_scratch.py").write_text(TEST)
    return tmp_path


def _pytest(tree: Path, *args, require: bool | str = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "SOUNDSEEK_REQUIRE_NETNS"}
    if require:
        env["SOUNDSEEK_REQUIRE_NETNS"] = "1" if require is True else require
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *args],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_collecting_probes_nothing(tree):
    r = _pytest(tree, "--collect-only")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "test_across_hosts" in r.stdout
    assert not (tree / "probed").exists()


def test_an_unmet_requirement_skips_with_its_reason_and_is_summarised(tree):
    r = _pytest(tree)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed, 1 skipped" in r.stdout
    assert "realism items skipped: 1" in r.stdout
    want = "test_scratch.py::test_across_hosts: stub: namespaces unavailable here (needs root"
    assert f"SKIPPED {want}" in r.stdout
    # probed once for the whole run
    assert (tree / "probed").read_text() == "netns\n"


def test_with_the_switch_an_unmet_requirement_fails(tree):
    r = _pytest(tree, require=True)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 passed, 1 error" in r.stdout
    assert "SOUNDSEEK_REQUIRE_NETNS is set but stub: namespaces unavailable here" in r.stdout
    assert "realism items skipped" not in r.stdout


def test_the_switch_can_name_the_requirements_that_fail(tree):
    (tree / "netns.py").write_text(
        STUB + "\ndef packet_loss_unavailable_reason():\n    return 'stub: no nft'\n"
    )
    (tree / "test_scratch.py").write_text(
        TEST + "\n@pytest.mark.needs('packet_loss')\ndef test_lossy():\n    assert True\n"
    )
    r = _pytest(tree, require="packet_loss")
    assert r.returncode == 1, r.stdout + r.stderr
    # netns is not named: it still skips; packet_loss is named: it fails
    assert "1 passed, 1 skipped, 1 error" in r.stdout
    assert "SOUNDSEEK_REQUIRE_NETNS is set but packet_loss unavailable: stub: no nft" in r.stdout
    assert "SKIPPED test_scratch.py::test_across_hosts: stub: namespaces" in r.stdout


def test_a_misspelt_switch_stops_the_run(tree):
    r = _pytest(tree, require="netns,packetloss")
    assert r.returncode == 4, r.stdout + r.stderr
    assert "unknown requirement(s) packetloss" in r.stdout + r.stderr


def test_the_realism_items_that_ran_are_listed(tree):
    (tree / "netns.py").write_text(
        STUB.replace('return "stub: namespaces unavailable here"', "return None")
    )
    r = _pytest(tree)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "realism items run: 1" in r.stdout
    assert "RAN test_scratch.py::test_across_hosts (needs netns)" in r.stdout
