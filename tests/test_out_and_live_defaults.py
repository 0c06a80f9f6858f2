"""``--out`` that cannot be written is one line before the run starts (memory and Zenoh bus), and
``--live`` alone serves where Foxglove's bridge does (127.0.0.1:8765)."""

from __future__ import annotations

import subprocess

import pytest
from support import run_soundseek

from soundseek.app.cli import make_parser


@pytest.fixture
def read_only_dir(tmp_path):
    """A directory on a read-only file system (a tmpfs mounted ``ro``: root can write through
    permission bits, not through that)."""
    d = tmp_path / "ro"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "none", str(d)], check=False)
    if r.returncode != 0:
        pytest.skip("cannot mount a read-only tmpfs here")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)


@pytest.mark.parametrize("bus", ["memory", "zenoh"])
def test_a_read_only_out_is_one_line_before_the_run(read_only_dir, bus):
    r = run_soundseek(
        "run", "--scenario", "single", "--bus", bus, "--out", read_only_dir, timeout=120
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert r.stderr.strip() == (
        f"soundseek run: cannot write in --out {read_only_dir}: Read-only file system"
    )


def test_live_alone_serves_on_foxglove_default_port():
    ap = make_parser()
    assert ap.parse_args(["run", "--out", "x", "--live"]).live == "127.0.0.1:8765"
    assert ap.parse_args(["run", "--live", "--out", "x"]).live == "127.0.0.1:8765"
    assert ap.parse_args(["run", "--out", "x", "--live", "9000"]).live == "9000"
    assert ap.parse_args(["run", "--out", "x"]).live is None
    assert ap.parse_args(["ground-station", "--out", "x", "--live"]).live == "127.0.0.1:8765"
