"""``soundseek agent``: one agent process."""

from __future__ import annotations

from soundseek.app.commands.options import (
    add_node_args,
    add_world_timeout,
    node_process,
)


def add_parser(sub) -> None:
    p = sub.add_parser("agent", help="one agent process")
    add_node_args(p)
    p.add_argument("--id", type=int, required=True, help="agent id, 0-based")
    add_world_timeout(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from agent.node import agent_node
    from soundseek.runtime.engines.memory import agent_faults
    from soundseek.runtime.processes.loops import run_agent

    proc = node_process(args, "agent", args.id)

    def build(proc):
        faults = agent_faults(proc.faults, proc.scenario.seed, args.id)
        try:
            return agent_node(proc.scenario, proc.run, args.id, fault_model=faults)
        except ValueError as exc:
            raise SystemExit(f"soundseek agent: {exc}")

    return run_agent(proc, build, args.id)
