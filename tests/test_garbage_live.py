"""An outside Zenoh client attacks a running ``soundseek run --bus zenoh --listen …``: the run
completes with the digest of the same run without it, and the ground station counts the garbage.

The attacker connects to the router's extra endpoint, follows the run (it subscribes to every key)
and, while the run goes on, publishes on every key of the run: random bytes, truncated msgpack,
maps with missing, extra, repeated or wrongly typed fields, NaN and infinities, agent ids outside
the team, messages on another agent's key or of another kind, sense messages of another
scenario, seq 0 and huge seqs, times that are not their tick's, stale and future copies of real
messages, exact replays of real messages, oversized payloads; puts on keys that are not data
keys (liveliness, queryables, made-up ones) and liveliness tokens of its own. None of it may
change the run (same digest as the in-memory run of the scenario, same per-key counts of valid
messages), and the ground station must count rejections on every attacked key.
``test_flood`` adds 20,000 garbage messages on one agent's sense key.
"""

import collections
import json
import math
import random
import subprocess
import sys
import time

import msgpack
import pytest
from support import UNPACK_ERRORS

from soundseek.core import wire
from soundseek.core.bus import PUT
from soundseek.runtime.orchestration.launcher import wait_port
from soundseek.runtime.transport import zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus

RUN = "local"
P = wire.prefix(RUN)


def _run(kind, duration, out, *extra):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "soundseek",
            "run",
            "--scenario",
            kind,
            "--duration",
            str(duration),
            "--seed",
            "4",
            "--out",
            str(out),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _pack(doc) -> bytes:
    return msgpack.packb(doc, use_bin_type=True)


class Attacker:
    """An outside Zenoh client that follows a run and publishes garbage on its keys."""

    def __init__(self, endpoint: str, n_agents: int, period: float) -> None:
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
        self.bus.subscribe(P + "/**")
        self.n = n_agents
        self.dt = period
        self.latest: dict = {}  # key -> (payload, doc) of the newest real message
        self.older: dict = collections.defaultdict(list)  # key -> a few older real payloads
        self.sent = collections.Counter()  # relative key -> messages sent
        self.ended = False
        self.tick = 0
        self.rng = random.Random(7)
        self.tokens: list = []
        self.mine: set = set()  # what it sent (it hears itself too)
        self.rounds = 0

    def pump(self) -> None:
        d = self.bus.recv(0)
        while d is not None:
            if d.kind == PUT and wire.kind_of_key(RUN, d.key) is not None:
                try:
                    doc = msgpack.unpackb(d.payload, raw=False)
                except UNPACK_ERRORS:
                    doc = None
                # (only real messages: the attacker hears its own garbage too)
                if isinstance(doc, dict) and self._is_real(d.key, d.payload, doc):
                    if d.key in self.latest and self.rng.random() < 0.2:
                        olds = self.older[d.key]
                        olds.append(self.latest[d.key][0])
                        del olds[:-5]
                    self.latest[d.key] = (d.payload, doc)
                    if doc.get("kind") == "world_end":
                        self.ended = True
                    if doc.get("kind") == "sense":
                        self.tick = max(self.tick, doc.get("tick", 0))
            d = self.bus.recv(0)

    def _is_real(self, key, payload, doc) -> bool:
        if payload in self.mine:
            return False
        try:
            wire.decode_on_key(RUN, key, payload)
        except wire.WireError:
            return False
        return True

    def send(self, key: str, payload: bytes) -> None:
        if len(self.mine) < 200000:
            self.mine.add(payload)
        self.bus.publish(key, payload)
        rel = key[len(P) + 1 :] if key.startswith(P + "/") else key
        self.sent[rel] += 1

    # ---------------------------------------------------------------- the attacks
    def variants(self, key: str, payload: bytes, doc: dict) -> list:
        r = self.rng
        kind = doc["kind"]
        tick = doc.get("tick", int(round(doc["t"] / self.dt)))
        out = [payload]  # an exact replay
        for old in self.older.get(key, [])[-2:]:
            out.append(old)  # replays of older ones

        def moved(dtick, dseq, **changes):
            d = dict(doc, **changes)
            nt = max(0, tick + dtick)
            if "tick" in d:
                d["tick"] = nt
            d["t"] = nt * self.dt
            d["seq"] = max(1, doc["seq"] + dseq)
            return _pack(d)

        out.append(moved(-1 - r.randrange(50), 1))  # stale, fresh seq
        # future (by 0.5 to 5 s of sim time from where the run is), with the seq already used
        out.append(moved(self.tick - tick + 50 + r.randrange(450), 0))
        out.append(moved(10**7, 1))  # far after the run's end
        out.append(moved(1, 2**40))  # a huge seq
        out.append(_pack(dict(doc, seq=0)))  # seq 0 (a reply's number)
        out.append(_pack(dict(doc, t=doc["t"] + 0.5e-3)))  # t is not its tick's time
        out.append(_pack(dict(doc, t=math.nan)))
        out.append(_pack(dict(doc, v=1.0)))
        out.append(_pack(dict(doc, tick="5")))
        out.append(_pack({k: v for k, v in doc.items() if k != sorted(doc)[r.randrange(len(doc))]}))
        out.append(_pack(dict(doc, extra=[1, 2, 3])))
        out.append(_pack(dict(doc, kind="status" if kind != "status" else "cmd")))
        raw = _pack(doc)  # a field repeated
        if 0x80 <= raw[0] < 0x8F:
            out.append(bytes([raw[0] + 1]) + raw[1:] + _pack({"seq": doc["seq"] + 1})[1:])
        for name, value in doc.items():  # NaN / inf / bool in arrays
            if isinstance(value, list) and value:
                bad = r.choice([math.nan, math.inf, -math.inf, True, "1.0"])
                row = value[0]
                if isinstance(row, list) and row:
                    out.append(_pack(dict(doc, **{name: [[bad] + row[1:]] + value[1:]})))
                else:
                    out.append(_pack(dict(doc, **{name: [bad] + value[1:]})))
                if r.random() < 0.05:
                    out.append(_pack(dict(doc, **{name: value * 150})))  # an oversized array
        if kind == "sense":
            out.append(_pack(dict(doc, live=doc["live"] + [99])))
            out.append(_pack(dict(doc, fp="0" * 16)))
            out.append(_pack(dict(doc, p=[1e9, 0.0])))
        if kind in ("cmd", "status"):
            out.append(_pack(dict(doc, mode=0.5)))
        if kind == "status":
            out.append(_pack(dict(doc, role="leader" if doc["role"] != "leader" else "follower")))
        if kind == "world_state":
            out.append(_pack(dict(doc, pos=doc["pos"][:-1], fp="f" * 16)))
        out.append(payload[: r.randrange(1, len(payload))])  # truncated
        out.append(bytes(r.randrange(256) for _ in range(r.randrange(1, 300))))  # random
        sent = [(key, x) for x in out]
        info = wire.kind_of_key(RUN, key)
        if info[1] is not None:  # on another agent's key
            other = (info[1] + 1 + r.randrange(self.n - 1)) % self.n
            sent.append((key.replace(f"/{info[1]}", f"/{other}", 1), payload))
            sent.append((key.replace(f"/{info[1]}", "/77", 1), payload))  # not in the team
            sent.append(
                (
                    key.replace(f"/{info[1]}", f"/{self.n}", 1),
                    _pack(dict(doc, sender=self.n) if kind != "sense" else doc),
                )
            )
        return sent

    def synthetic(self) -> list:
        """Messages for the keys that carry little or no real traffic while the run goes on."""
        t = self.tick
        dt = self.dt
        out = []
        end = {
            "v": 1,
            "kind": "world_end",
            "sender": "world",
            "seq": 1,
            "t": t * dt,
            "tick": t,
            "bodies": [[0.0, 0.0, 0.0, 0.0]] * self.n,
            "metrics": {},
            "reason": "duration",
            "sources": [[0.0, 0.0]],
        }
        out += [
            (P + "/world/end", _pack(end)),  # not at the run's end
            (P + "/world/end", _pack(dict(end, bodies=[[math.nan] * 4] * self.n))),
            (P + "/world/end", _pack(dict(end, reason="bored"))),
            (P + "/world/end", _pack(dict(end, sender=2))),
        ]
        log = {
            "v": 1,
            "kind": "log",
            "sender": "world",
            "seq": 1,
            "t": t * dt,
            "level": 3,
            "text": "kill agent 1",
        }
        out += [
            (P + "/world/log", _pack(dict(log, sender=1))),
            (P + "/world/log", _pack(dict(log, t=(t + 500) * dt, seq=2))),
            (P + "/world/log", _pack(dict(log, level=99))),
            (P + "/world/log", _pack(dict(log, text="x" * 10000))),
        ]
        for a in range(self.n):
            fin = {
                "v": 1,
                "kind": "final",
                "sender": a,
                "seq": 1,
                "t": t * dt,
                "tick": t,
                "state": [math.nan] * 25,
            }
            out += [
                (P + f"/agent/{a}/final", _pack(fin)),
                (P + f"/agent/{a}/final", _pack(dict(fin, state=[0.0] * 3))),
            ]
            mp = {
                "v": 1,
                "kind": "map",
                "sender": a,
                "seq": 1,
                "t": t * dt,
                "tick": t,
                "map_seq": 1,
                "full": False,
                "areas": [[a, 0, 1.0, 1.0, 99.0]],
                "growths": [],
            }
            out += [
                (P + f"/map/areas/{a}", _pack(mp)),  # bad r0
                (
                    P + f"/map/areas/{a}",
                    _pack(dict(mp, areas=[[(a + 1) % self.n, 0, 1.0, 1.0, 3.1]])),
                ),  # not its own
                (P + f"/map/areas/{a}", _pack(dict(mp, areas=[[a, 0, math.inf, 0.0, 3.1]]))),
                (P + f"/map/areas/{a}", _pack(dict(mp, areas=[[a, 0, 1.0, 1.0, 3.1]] * 2))),
            ]
            rd = {
                "v": 1,
                "kind": "reading",
                "sender": a,
                "seq": 1,
                "t": t * dt,
                "tick": t,
                "intens": [1.0] * 11,
                "track": [[0.0, 0.0]] * 10,
            }
            out += [
                (P + f"/formation/reading/{a}", _pack(rd)),  # lengths
                (P + f"/formation/reading/{a}", _pack(dict(rd, intens=[-1.0] * 10))),
            ]
        junk = _pack({"v": 1, "kind": "cmd"})
        out += [
            (P + "/alive/agent/0/4242", junk),
            (P + "/map/replica/0", junk),
            (P + "/formation/state/0", junk),
            (P + "/made/up/key", junk),
            (P + "/agent/0/cmd/more", junk),
            (P + "/world/sense/x", junk),
        ]
        if self.rounds % 10 == 1:
            out.append((P + "/world/sense/0", b"\x00" * (wire.MAX_PAYLOAD + 10)))  # oversized
        return out

    def round(self) -> None:
        self.rounds += 1
        self.pump()
        for key, (payload, doc) in list(self.latest.items()):
            if doc.get("kind") in ("world_end", "final"):
                continue
            for k, p in self.variants(key, payload, doc):
                self.send(k, p)
        for k, p in self.synthetic():
            self.send(k, p)

    def tokens_on(self) -> None:
        lv = self.bus.session.liveliness()
        for ident in ("99/1", "1/4242"):  # an agent outside the team, a second agent 1
            self.tokens.append(lv.declare_token(P + f"/alive/agent/{ident}"))

    def tokens_off(self) -> None:
        for tok in self.tokens:
            tok.undeclare()
        self.tokens = []

    def close(self) -> None:
        self.tokens_off()
        self.bus.close()


def _attack(kind, duration, tmp_path, flood=0):
    endpoint = zconfig.free_tcp_endpoint()
    out = tmp_path / "attacked"
    proc = _run(kind, duration, out, "--bus", "zenoh", "--listen", endpoint)
    attacker = None
    stats = {"rounds": 0}
    try:
        wait_port(endpoint, timeout=60)
        n = 4
        attacker = Attacker(endpoint, n, 0.01)
        deadline = time.monotonic() + 120
        while attacker.tick < 5:  # the run is under way
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "the run never started"
            attacker.pump()
            time.sleep(0.01)
        attacker.tokens_on()
        flooded = False
        while proc.poll() is None and not attacker.ended:
            attacker.round()
            stats["rounds"] += 1
            if stats["rounds"] == 3:
                attacker.tokens_off()
            if flood and not flooded and stats["rounds"] >= 2:
                t0 = time.monotonic()
                key = wire.key_sense(RUN, 0)
                for i in range(flood):
                    attacker.send(key, b"\xc1flood %d" % i)
                stats["flood_s"] = time.monotonic() - t0
                flooded = True
            time.sleep(0.05)
        stats["sent"] = dict(attacker.sent)
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr.decode()[-3000:]
    finally:
        if attacker is not None:
            attacker.close()
        if proc.poll() is None:
            proc.terminate()
            proc.wait(30)
    return json.loads((out / "summary.json").read_text()), stats, out


def _clean(kind, duration, tmp_path):
    m = _run(kind, duration, tmp_path / "clean", "--bus", "memory")
    _o, err = m.communicate(timeout=300)
    assert m.returncode == 0, err.decode()[-2000:]
    return json.loads((tmp_path / "clean" / "summary.json").read_text())


def _check(attacked, clean, stats, out):
    assert attacked["digest"] == clean["digest"]
    assert not attacked["incomplete"]
    msgs, ref = attacked["messages"], clean["messages"]
    assert stats["rounds"] >= 5, stats
    for rel, n in stats["sent"].items():
        if rel.startswith("alive/"):
            continue  # (liveliness keys are not recorded as data keys)
        name = rel if rel in msgs else "(other keys)"
        assert msgs[name]["rejected"] > 0, (rel, n)
    for rel, counts in msgs.items():  # the valid messages are exactly the clean run's
        want = ref.get(rel, {"received": 0, "missed": 0})
        assert (counts["received"], counts["missed"]) == (want["received"], want["missed"]), rel
    total = sum(c["rejected"] for c in msgs.values())
    assert total == attacked["messages_total"]["rejected"] and total > 1000
    logs = {p.name: p.read_text(errors="replace") for p in (out / "logs").glob("*.log")}
    assert "rejected a message" in logs["world.log"]
    assert any(
        "rejected a message" in text for name, text in logs.items() if name.startswith("agent")
    )
    return {k: v["rejected"] for k, v in msgs.items() if v["rejected"]}


@pytest.mark.slow
@pytest.mark.parametrize(
    "kind,duration", [("multi", 20.0), pytest.param("single", 10.0, marks=pytest.mark.slow)]
)
def test_garbage_and_forgeries_do_not_change_the_run(tmp_path, kind, duration):
    clean = _clean(kind, duration, tmp_path)
    attacked, stats, out = _attack(kind, duration, tmp_path)
    rejected = _check(attacked, clean, stats, out)
    print(
        f"{kind}: {stats['rounds']} rounds, {sum(stats['sent'].values())} messages sent; "
        f"rejected per key: {json.dumps(rejected, sort_keys=True)}"
    )


@pytest.mark.slow
def test_flood(tmp_path):
    """20,000 garbage messages at once on agent 0's sense key, with the other attacks."""
    clean = _clean("multi", 20.0, tmp_path)
    attacked, stats, out = _attack("multi", 20.0, tmp_path, flood=20000)
    rejected = _check(attacked, clean, stats, out)
    assert rejected["world/sense/0"] >= 20000
    print(
        f"flood: sent in {stats['flood_s']:.2f} s; run wall time {attacked['wall_time']} s; "
        f"rejected on world/sense/0: {rejected['world/sense/0']}"
    )
