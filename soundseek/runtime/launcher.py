"""``soundseek run --bus zenoh``: a whole run as separate OS processes on this machine.

It starts a Zenoh router on a free loopback port (plus any ``--listen`` endpoints, so outside
clients can join), then the ground station, every agent and the world as clients of it, waits for
the run to end and returns the ground station's summary. Ctrl-C or SIGTERM stops every process it
started (by pid), the ground station last so that the log is complete. Each process writes its
output to ``DIR/logs/<name>.log``.

With ``--secure`` the router listens on ``tls/127.0.0.1:<port>`` with mutual TLS and the access
control of :func:`soundseek.runtime.secure.access_control`, and every process connects with its own
certificate (``--certs DIR``: the ones given, else new ones made in ``DIR/secure/``); the
launcher's own progress follower uses the subscribe-only ``tool`` identity.
"""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from soundseek.runtime import zconfig


class Launch:
    def __init__(self, out: Path) -> None:
        self.out = out
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict = {}

    def start(self, name: str, argv: list) -> subprocess.Popen:
        fh = open(self.logs / f"{name}.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "soundseek", *argv], stdout=fh,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        fh.close()
        self.procs[name] = proc
        return proc

    def stop(self, names=None, grace: float = 5.0) -> None:
        """SIGTERM the named processes (all by default), then SIGKILL what is left."""
        names = list(self.procs) if names is None else names
        for n in names:
            p = self.procs.get(n)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            text = (self.logs / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


class _Follower:
    """Follows the world's snapshots for the progress line (terminal only)."""

    def __init__(self, endpoint: str, run: str, tls=None) -> None:
        from soundseek.core import wire
        from soundseek.runtime.zenoh_bus import ZenohBus
        self.run = run
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None, tls=tls))
        self.bus.subscribe(wire.key_world_state(run))
        self.bus.subscribe(wire.key_world_log(run))

    def pump(self):
        """(latest sim time or None, [("kill" | "restart", agent), ...]) since the last call."""
        from soundseek.core import wire
        t, actions = None, []
        d = self.bus.recv(0)
        while d is not None:
            try:
                msg = wire.decode_on_key(self.run, d.key, d.payload)
            except wire.WireError:
                msg = None
            if msg is not None and msg.kind == "world_state":
                t = msg.t
            elif msg is not None and msg.kind == "log" and msg.sender == "world":
                words = msg.text.split()
                if len(words) == 3 and words[0] in ("kill", "restart") and words[2].isdigit():
                    actions.append((words[0], int(words[2])))
            d = self.bus.recv(0)
        return t, actions

    def close(self) -> None:
        self.bus.close()


def wait_port(endpoint: str, timeout: float = 10.0, proc=None) -> None:
    """Wait until something accepts TCP connections on ``tcp/HOST:PORT`` (or ``tls/…``, which
    runs over TCP); with ``proc``, give up as soon as that process has exited."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return
        except OSError:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(f"the router exited ({exit_status(proc.returncode)}) "
                                   f"before opening {endpoint}") from None
            if time.monotonic() > deadline:
                raise TimeoutError(f"the router did not open {endpoint} within {timeout} s")
            time.sleep(0.02)


def scenario_args(scenario_file: Path, run: str, endpoint: str) -> list:
    return ["--scenario-file", str(scenario_file), "--run", run, "--mode", "client",
            "--connect", endpoint]


def prepare_certs(args, out: Path, n_agents: int):
    """The certificates directory of a ``--secure`` run (made if needed); None if not secure.

    Raises :class:`soundseek.runtime.secure.SecureError` with what to do when they cannot be had.
    """
    if not (getattr(args, "secure", False) or getattr(args, "certs", None)):
        return None
    from soundseek.runtime import secure
    if getattr(args, "certs", None):
        certs = Path(args.certs)
        missing = secure.missing_certs(certs, n_agents)
        if missing:
            raise secure.SecureError(
                f"{certs} lacks the certificates of {', '.join(missing)}; make them with "
                f"`soundseek certs --out {certs} --agents {n_agents}` (it keeps the CA and the "
                "valid ones)")
    else:
        certs = out / "secure"
        secure.make_certs(certs, n_agents)
    for extra in getattr(args, "listen", None) or []:
        if not extra.startswith(zconfig.SECURE_PROTOCOLS):
            raise secure.SecureError(f"--listen {extra}: a secured run listens on tls/HOST:PORT "
                                     "only")
    return certs.resolve()


def agent_priority(args) -> str:
    """The agents' CPU priority in ``run --bus zenoh``: ``--agent-priority``, or by the clock.

    Lockstep: normal (the world waits for every agent, so the agents are the critical path).
    Realtime: low. The world is the clock there; agents that cannot keep up on a shared machine
    (at ``--speed 20`` four agents want more than two cores) would otherwise take its CPU time
    and slow the clock down, while with the world first they are merely late, which the
    realtime clock handles (commands held, then the failsafe).
    """
    chosen = getattr(args, "agent_priority", None)
    if chosen is not None:
        return chosen
    return "low" if getattr(args, "clock", "lockstep") == "realtime" else "normal"


def exit_status(returncode: int) -> str:
    """A child's exit as a person reads it: ``status 3``, or ``SIGKILL`` for a signal."""
    if returncode < 0:
        try:
            return signal.Signals(-returncode).name
        except ValueError:
            return f"signal {-returncode}"
    return f"status {returncode}"


def run_distributed(s, args, out: Path, progress=None, faults=None):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from soundseek.runtime.secure import SecureError
    try:
        certs = prepare_certs(args, out, s.n_agents)
    except SecureError as exc:
        print(f"soundseek run: {exc}", file=sys.stderr)
        return None
    scenario_file = out / "scenario.json"
    scenario_file.write_text(json.dumps(s.to_dict(), indent=1))
    summary_path = out / "summary.json"
    if summary_path.exists():
        summary_path.unlink()
    endpoint = zconfig.free_tcp_endpoint(protocol="tcp" if certs is None else "tls")
    launch = Launch(out)
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        router_argv = ["router", "--listen", endpoint]
        for extra in getattr(args, "listen", None) or []:
            router_argv += ["--listen", extra]
        if certs is not None:
            router_argv += ["--certs", str(certs), "--run", args.run,
                            "--agents", str(s.n_agents)]
        router = launch.start("router", router_argv)
        try:
            wait_port(endpoint, proc=router)
        except (RuntimeError, TimeoutError) as exc:
            print(f"soundseek run: {exc}:\n{launch.tail('router')}", file=sys.stderr)
            return None
        common = scenario_args(scenario_file, args.run, endpoint)
        if certs is not None:
            common += ["--certs", str(certs)]   # each process picks its own identity
        if faults is not None:
            faults_file = out / "faults.toml"
            faults_file.write_text(faults.source)
            common += ["--faults", str(faults_file)]
        launch.start("ground_station", ["ground-station", *common, "--out", str(out),
                                        "--priority", getattr(args, "gs_priority", "low")])
        agent_common = [*common, "--priority", agent_priority(args)]
        for a in range(s.n_agents):
            launch.start(f"agent{a}", ["agent", *agent_common, "--id", str(a)])
        world_argv = ["world", *common, "--clock", args.clock, "--speed", str(args.speed),
                      "--deadline", str(getattr(args, "deadline", 5.0))]
        world = launch.start("world", world_argv)
        gs = launch.procs["ground_station"]
        kills = faults is not None and bool(faults.kills)
        follower_tls = None
        if certs is not None:
            from soundseek.runtime.secure import TOOL, tls_files
            follower_tls = tls_files(certs, TOOL)
        follower = _Follower(endpoint, args.run, follower_tls) if kills or (
            progress is not None and sys.stderr.isatty()) else None
        while not interrupted:
            if follower is not None:
                t, actions = follower.pump()
                if t is not None and progress is not None:
                    progress(t)
                for action, a in actions:        # scripted kills: real processes, real signals
                    name = f"agent{a}"
                    if action == "kill":
                        p = launch.procs.get(name)
                        if p is not None and p.poll() is None:
                            p.kill()
                            p.wait()
                        launch.procs.pop(name, None)
                        launch.procs[f"{name}-killed"] = p
                    else:
                        launch.start(name, ["agent", *agent_common, "--id", str(a)])
            if gs.poll() is not None:
                if not summary_path.exists():    # the log is gone before the run's end
                    print(f"soundseek run: the ground station exited with "
                          f"{exit_status(gs.returncode)} before the run ended: stopping every "
                          f"process; {out / 'run.mcap'} keeps what it had logged",
                          file=sys.stderr)
                    interrupted.append("ground station lost")
                break
            if world.poll() not in (None, 0):
                print(f"soundseek run: the world process exited with "
                      f"{exit_status(world.returncode)}:\n{launch.tail('world')}",
                      file=sys.stderr)
                interrupted.append("world failed")   # the agents would wait for it forever
                break
            for name, p in launch.procs.items():
                if (name.startswith("agent") and not name.endswith("-killed")
                        and p.poll() not in (None, 0)):
                    print(f"soundseek run: {name} exited with {exit_status(p.returncode)}:\n"
                          f"{launch.tail(name)}", file=sys.stderr)
                    interrupted.append("agent failed")
                    break
            time.sleep(0.05)
        # orderly shutdown: the world and agents first, the ground station (the log) last
        others = [n for n in launch.procs if n not in ("ground_station", "router")]
        if interrupted:
            launch.stop(others)
            launch.stop(["ground_station"])
        else:
            for n in others:
                try:
                    launch.procs[n].wait(15.0)
                except subprocess.TimeoutExpired:
                    launch.stop([n])
        if follower is not None:
            follower.close()
        launch.stop(["router"])
    finally:
        launch.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if interrupted:
        print("soundseek run: interrupted; every process stopped", file=sys.stderr)
    if not summary_path.exists():
        print("soundseek run: no summary was written; see the logs in "
              f"{launch.logs}:\n{launch.tail('ground_station')}", file=sys.stderr)
        return None
    return json.loads(summary_path.read_text())



