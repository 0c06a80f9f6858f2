"""The run log: every wire message into ``run.mcap`` on its own channel, sim time as log time.

Messages keep their msgpack encoding (channel per key, relative to the run prefix); the run's
scenario, seed and version go into MCAP metadata and the scenario as an attachment.
"""
from __future__ import annotations

import json
from pathlib import Path

from ground_station.mcap_log import McapLog
from soundseek import wire


class Recorder:
    def __init__(self, path, scenario, run: str, version: str = "0.1.0") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.run = run
        self.log = McapLog(self.path, flush_interval_s=0.5)
        self.log.metadata("soundseek", {"scenario": scenario.kind, "seed": str(scenario.seed),
                                        "version": version, "run": run,
                                        "parameters": scenario.to_json()})
        self.log.attachment("scenario.json", "application/json", scenario.to_json().encode())
        self._prefix = wire.prefix(run) + "/"
        self.rejected_count = 0

    def _topic(self, key: str) -> str:
        return "/" + (key[len(self._prefix):] if key.startswith(self._prefix) else key)

    def record(self, key: str, payload: bytes, msg: dict) -> None:
        topic = self._topic(key)
        if topic not in self.log.topics():
            self.log.channel(topic, message_encoding="msgpack")
        self.log.write(topic, int(round(msg["t"] * 1e9)), bytes(payload))

    def rejected(self, key: str, reason: str) -> None:
        self.rejected_count += 1

    def finish(self, summary: dict) -> None:
        if "/summary" not in self.log.topics():
            self.log.channel("/summary", message_encoding="json")
        self.log.write("/summary", int(round(summary["sim_time"] * 1e9)),
                       json.dumps(summary).encode())
        self.log.close()

    def close(self) -> None:
        self.log.close()
