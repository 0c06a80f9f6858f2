"""What the run looks like: the ground station's derived view of the messages, as Foxglove messages.

:class:`RunView` follows the run from the messages the ground station records (world snapshots,
agent status, map changes, final states) and builds the derived channels of the log:

* a ``foxglove.SceneUpdate`` of the whole scene in frame ``world`` (agents coloured by mode, their
  DoA arrows and labels, trails, the formation's edges, the true sources, explored areas and
  detection points) — every update is complete (it deletes what came before), so a player that
  seeks shows the right scene from the last update alone;
* a ``foxglove.FrameTransforms`` with ``world`` → ``agent<i>`` (position and heading);
* plot rows (plain JSON objects).

It is pure bookkeeping: it never touches the nodes, and the recorder calls it only with messages
the wire contract accepted.
"""
from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np

from agent.exploration import Replica
from ground_station import foxglove as fg
from soundseek.metrics import located_targets
from soundseek.params import SINGLE, Scenario
from world.setup import formation_edges

FRAME = "world"

LISTENING, MOVING, SILENT = "listening", "moving", "silent"

# colours (r, g, b, a)
MODE_COLOR = {LISTENING: fg.color(0.16, 0.47, 1.0, 1.0),    # blue: standing still, listening
              MOVING: fg.color(1.0, 0.55, 0.0, 1.0),        # orange: moving
              SILENT: fg.color(0.55, 0.55, 0.55, 0.8)}      # grey: silent, braked by the world
SOURCE_COLOR = fg.color(0.9, 0.1, 0.15, 1.0)
DETECTION_COLOR = fg.color(0.1, 0.75, 0.25, 1.0)
AREA_LINE = fg.color(0.1, 0.7, 0.7, 0.9)
AREA_FILL = fg.color(0.1, 0.7, 0.7, 0.12)
EDGE_COLOR = fg.color(0.85, 0.85, 0.85, 0.9)
DOA_COLOR = fg.color(1.0, 0.85, 0.1, 1.0)
LABEL_COLOR = fg.color(1.0, 1.0, 1.0, 1.0)
TRAIL_PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
                 (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
                 (0.74, 0.74, 0.13), (0.09, 0.75, 0.81)]

_ID_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _r(x: float) -> float:
    """Coordinates to the millimetre (short JSON, far below what a scene can show)."""
    return round(float(x), 3)


def _quat(yaw: float) -> dict:
    h = 0.5 * float(yaw)
    return {"x": 0.0, "y": 0.0, "z": round(math.sin(h), 6), "w": round(math.cos(h), 6)}


def _arrow(x: float, y: float, z: float, yaw: float, length: float, col: dict) -> dict:
    """A ``foxglove.ArrowPrimitive`` from (x, y, z) along ``yaw``: head 30 %, shaft 10 % wide."""
    return {"pose": {"position": {"x": x, "y": y, "z": z}, "orientation": _quat(yaw)},
            "shaft_length": _r(0.7 * length), "shaft_diameter": _r(0.1 * length),
            "head_length": _r(0.3 * length), "head_diameter": _r(0.2 * length), "color": col}


def mode_name(mode) -> str:
    if mode is None:
        return SILENT
    return LISTENING if mode < 0.5 else MOVING


def json_number(x) -> Optional[float]:
    """A float for JSON: None for ±inf/NaN (e.g. the step variance P = ∞ right after a reset)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class RunView:
    """The derived state of a run (see the module docstring)."""

    def __init__(self, scenario: Scenario, *, trail_seconds: float = 60.0,
                 trail_step: float = 1.0) -> None:
        self.s = scenario
        self.n = scenario.n_agents
        self.single = scenario.kind == SINGLE
        self.scale = 0.25 if self.single else 1.0
        self.t = 0.0
        self.pos: Optional[np.ndarray] = None
        self.vel: Optional[np.ndarray] = None
        self.modes: list = [0.0] * self.n
        self.silent: set = set()
        self.sources = np.zeros((0, 2))
        self.status: dict = {}                 # agent -> last status message
        self.yaw = [0.0] * self.n
        self.trail_step = trail_step
        self.trails = [collections.deque(maxlen=max(2, int(trail_seconds / trail_step)))
                       for _ in range(self.n)]
        self.last_trail_t = -math.inf
        self.replica = Replica(scenario.multi.max_areas) if not self.single else None
        self.edges = formation_edges(4) if self.single else []
        self.leaders = sorted(scenario.single.leaders) if self.single else []
        self.roles = {}

    # ------------------------------------------------------------------ input
    def world_state(self, msg: dict) -> tuple:
        """Apply a world snapshot; returns (newly silent, live again) agent ids."""
        self.t = msg["t"]
        pos = np.asarray(msg["pos"], dtype=float).reshape(-1, 2)
        vel = np.asarray(msg["vel"], dtype=float).reshape(-1, 2)
        self.pos, self.vel = pos, vel
        modes = list(msg["modes"])
        self.modes = modes + [None] * (self.n - len(modes))
        self.sources = np.asarray(msg["sources"], dtype=float).reshape(-1, 2)
        silent = set(msg["silent"])
        lost, back = sorted(silent - self.silent), sorted(self.silent - silent)
        self.silent = silent
        for a in range(min(self.n, pos.shape[0])):
            vx, vy = vel[a]
            if vx * vx + vy * vy > 1e-8:
                self.yaw[a] = math.atan2(vy, vx)
        if self.t - self.last_trail_t >= self.trail_step - 1e-9:
            self.last_trail_t = self.t
            for a in range(min(self.n, pos.shape[0])):
                self.trails[a].append({"x": _r(pos[a, 0]), "y": _r(pos[a, 1]), "z": 0.0})
        return lost, back

    def merge_map(self, areas, growths) -> tuple:
        """Merge map rows; returns (new area rows, new growth rows) as lists."""
        r = self.replica
        if r is None:
            return [], []
        na, ng = int(r.counts[0]), int(r.counts[1])
        r.merge_rows(np.asarray(areas, dtype=float).reshape(-1, 5).tolist(),
                     np.asarray(growths, dtype=float).reshape(-1, 6).tolist())
        return r.areas[na:r.counts[0], :].tolist(), r.growths[ng:r.counts[1], :].tolist()

    def area_radius(self, creator, seq) -> float:
        for a in self.replica.area_rows().tolist():
            if a[0] == creator and a[1] == seq:
                return a[4] * self.s.multi.kr ** int(a[5])
        return float("nan")

    def agent_mode(self, a: int) -> str:
        """The mode an agent is shown in: its own, the formation's for formation members.

        Silent agents (braked by the world) are SILENT; before its first command an agent is
        listening (every agent starts listening).
        """
        if a in self.silent:
            return SILENT
        if self.single:
            for lead in self.leaders:
                if lead not in self.silent and lead < len(self.modes):
                    m = self.modes[lead]
                    return LISTENING if m is None else mode_name(m)
            return LISTENING
        m = self.modes[a] if a < len(self.modes) else None
        return LISTENING if m is None else mode_name(m)

    def speed(self, a: int) -> Optional[float]:
        if self.vel is None or a >= self.vel.shape[0]:
            return None
        return math.hypot(self.vel[a, 0], self.vel[a, 1])

    def centroid_distance(self) -> Optional[float]:
        if self.pos is None or not len(self.sources) or not len(self.pos):
            return None
        c = self.pos.mean(axis=0)
        return math.hypot(c[0] - self.sources[0, 0], c[1] - self.sources[0, 1])

    def team(self) -> dict:
        """Multi-source progress: detections, areas and sources located so far."""
        r = self.replica
        dets = r.detections() if r is not None else []
        located = located_targets(self.sources, dets, self.s.multi.r_tt) if dets and len(self.sources) else 0
        return {"detections": len(dets), "areas": int(r.counts[0]) if r is not None else 0,
                "located": int(located), "sources": int(len(self.sources))}

    # ------------------------------------------------------------------ output
    def scene(self, t: float) -> dict:
        """A complete ``foxglove.SceneUpdate`` at sim time ``t``."""
        ts = fg.timestamp(t)
        ents = []
        sc = self.scale
        pos = self.pos if self.pos is not None else np.zeros((0, 2))

        def entity(eid, **prims):
            e = {"timestamp": ts, "frame_id": FRAME, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
                 "frame_locked": False, "metadata": prims.pop("metadata", []),
                 "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
                 "triangles": [], "texts": [], "models": []}
            e.update(prims)
            return e

        for a in range(min(self.n, pos.shape[0])):
            x, y = _r(pos[a, 0]), _r(pos[a, 1])
            mode = self.agent_mode(a)
            col = MODE_COLOR[mode]
            st = self.status.get(a)
            role = (st or {}).get("role") or ("explorer" if not self.single else
                                              ("leader" if a in self.leaders else "follower"))
            body = {"pose": {"position": {"x": x, "y": y, "z": 0.5 * sc},
                             "orientation": _quat(self.yaw[a])},
                    "size": {"x": sc, "y": sc, "z": sc}, "color": col}
            prims = {"texts": [fg.text((x, y, 1.6 * sc), f"agent{a} {mode}", LABEL_COLOR,
                                       font_size=12.0)]}
            if role == "leader":
                prims["cubes"] = [body]
            else:
                prims["spheres"] = [body]
            md = [fg.key_value("mode", mode), fg.key_value("role", role)]
            if st is not None:
                if not self.single:
                    prims["arrows"] = [_arrow(x, y, 0.5 * sc, st["mu_theta"], 3.0 * sc,
                                              DOA_COLOR)]
                md += [fg.key_value("mu_s", f"{st['mu_s']:.4g}"),
                       fg.key_value("mu_theta", f"{st['mu_theta']:.4f}"),
                       fg.key_value("P", f"{st['P']:.4g}"), fg.key_value("K", f"{st['K']:.4g}"),
                       fg.key_value("switches", st["switches"]),
                       fg.key_value("detections", st["detections"])]
            prims["metadata"] = md
            ents.append(entity(f"agent/{a}", **prims))
            trail = list(self.trails[a])
            if trail:
                trail.append({"x": x, "y": y, "z": 0.0})
                c = TRAIL_PALETTE[a % len(TRAIL_PALETTE)]
                ents.append(entity(f"trail/{a}", lines=[{
                    "type": int(fg.LineType.LINE_STRIP), "pose": _ID_POSE, "thickness": 2.0,
                    "scale_invariant": True, "points": trail, "color": fg.color(*c, 0.8),
                    "colors": [], "indices": []}]))

        if self.single and pos.shape[0] >= 4:
            pts = []
            for i, j in self.edges:
                pts += [(_r(pos[i, 0]), _r(pos[i, 1]), 0.02), (_r(pos[j, 0]), _r(pos[j, 1]), 0.02)]
            prims = {"lines": [fg.line_list(pts, EDGE_COLOR, thickness=1.5, scale_invariant=True)]}
            lead = next((self.status[a] for a in self.leaders if a in self.status), None)
            c = pos[:4].mean(axis=0)
            if lead is not None:
                prims["arrows"] = [_arrow(_r(c[0]), _r(c[1]), 0.3, lead["mu_theta"], 1.5,
                                          DOA_COLOR)]
            ents.append(entity("formation", **prims))

        for j, (sx, sy) in enumerate(self.sources.tolist()):
            ents.append(entity(f"source/{j}",
                               spheres=[fg.sphere((_r(sx), _r(sy), 0.4 * sc), 0.8 * sc, SOURCE_COLOR)],
                               texts=[fg.text((_r(sx), _r(sy), 1.4 * sc), f"source {j}",
                                              SOURCE_COLOR, font_size=12.0)],
                               metadata=[fg.key_value("x", _r(sx)), fg.key_value("y", _r(sy))]))

        r = self.replica
        if r is not None and r.counts[0]:
            kr = self.s.multi.kr
            for a in sorted(r.area_rows().tolist(), key=lambda row: (row[0], row[1])):
                radius = a[4] * kr ** int(a[5])
                cx, cy = _r(a[2]), _r(a[3])
                ents.append(entity(
                    f"area/{int(a[0])}/{int(a[1])}",
                    lines=[fg.circle((cx, cy, 0.01), _r(radius), AREA_LINE, segments=48,
                                     thickness=2.0, scale_invariant=True)],
                    cylinders=[fg.disc((cx, cy, 0.0), _r(radius), AREA_FILL)],
                    metadata=[fg.key_value("creator", int(a[0])), fg.key_value("seq", int(a[1])),
                              fg.key_value("radius", f"{radius:.3f}"),
                              fg.key_value("growths", int(a[5]))]))
            dets = r.detections()
            if dets:
                ents.append(entity("detections", spheres=[
                    fg.sphere((_r(x), _r(y), 0.2), 0.5, DETECTION_COLOR) for x, y in dets]))
        return {"deletions": [{"timestamp": ts, "type": int(fg.DeletionType.ALL), "id": ""}],
                "entities": ents}

    def transforms(self, t: float) -> dict:
        """``foxglove.FrameTransforms``: ``world`` → ``agent<i>`` for every agent."""
        pos = self.pos if self.pos is not None else np.zeros((0, 2))
        return fg.frame_transforms([
            fg.frame_transform(FRAME, f"agent{a}", t, (_r(pos[a, 0]), _r(pos[a, 1]), 0.0),
                               _quat(self.yaw[a]))
            for a in range(min(self.n, pos.shape[0]))])
