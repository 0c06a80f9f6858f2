"""``SOUNDSEEK_NO_JIT=1`` (the debugging path: every kernel as plain Python) computes the same runs
as the compiled kernels."""

import json
import os
import subprocess
import sys

import pytest

from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import memory

PROBE = r"""
import json, sys
from soundseek.runtime.engines import memory
from soundseek.core import jit
from soundseek.core.params import Scenario
multi, single = (Scenario.from_dict(json.loads(a)) for a in sys.argv[1:3])
print(json.dumps(dict(jit=jit.JIT_ENABLED, multi=memory.run_memory(multi)["digest"],
                      single=memory.run_memory(single)["digest"])))
"""

# short runs: as plain Python a simulated second costs 2-4 wall seconds (single 4, multi 2.3)
MULTI = paper_multi(2, seed=5).replace(multi__duration=4.0)
SINGLE = paper_single(0.01, 100.0, seed=3, time_limit=3.0).replace(single__target=(1.5, 2.0))


@pytest.mark.slow
def test_plain_python_kernels_give_the_same_runs():
    env = dict(os.environ, SOUNDSEEK_NO_JIT="1")
    # -W error: a numpy warning on the plain path (say inf - inf on a numpy scalar) fails the run
    res = subprocess.run(
        [
            sys.executable,
            "-W",
            "error::RuntimeWarning",
            "-c",
            PROBE,
            json.dumps(MULTI.to_dict()),
            json.dumps(SINGLE.to_dict()),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["jit"] is False
    s = memory.run_memory(SINGLE)
    assert s["switches"] >= 1  # listening, then moving: both modes ran
    assert got["single"] == s["digest"]
    assert got["multi"] == memory.run_memory(MULTI)["digest"]


def test_a_bound_kernel_computes_what_its_kernel_does():
    """``jit.bound`` (the explorer's per-tick calls) gives the kernel's answer and state for the
    types it was bound to; without JIT it is the function itself."""
    import numpy as np

    from agent.node import agent_node
    from soundseek.core import jit
    from soundseek.model.exploration import explorer_tick

    s = paper_multi(2, seed=5).replace(physics__control_period_ms=10)
    a, b = agent_node(s, "local", 0), agent_node(s, "local", 0)
    for node in (a, b):
        node._mics[:] = np.linspace(1e3, 2e3, node._mics.shape[0])
        node._pv[:] = (1.0, 2.0, 0.1, -0.2)
        node.noise.refill(node.spp + 1)
        node.escape.refill(1)
    fast = jit.bound(
        explorer_tick, a.e, 0, a.spp, a.senses, a.noise_arrays, a.escape_arrays, a.maps, a.prm
    )
    assert (fast is explorer_tick) == (not jit.JIT_ENABLED)
    for _ in range(50):
        got = fast(a.e, 0, a.spp, a.senses, a.noise_arrays, a.escape_arrays, a.maps, a.prm)
        want = explorer_tick(
            b.e, 0, b.spp, b.senses, b.noise_arrays, b.escape_arrays, b.maps, b.prm
        )
        assert got == want
    assert a.e.tobytes() == b.e.tobytes() and np.array_equal(a.noise.pos, b.noise.pos)
