"""What the run looks like: the ground station's derived view of the messages, as Foxglove messages.

:class:`RunView` follows the run from the messages the ground station records (world snapshots,
agent status, map changes, final states) and builds the derived channels of the log:

* a ``foxglove.SceneUpdate`` of the scene in frame ``world`` (agents coloured by mode, their
  DoA arrows and labels, the formation's edges, the true sources, explored areas and detection
  points), and one of the trails — every update is complete (it deletes what came before on its
  topic), so a player that seeks shows the right scene from the last update alone;
* a ``foxglove.FrameTransforms`` with ``world`` → ``agent<i>`` (position and heading);
* plot rows (plain JSON objects).

It is pure bookkeeping: it never touches the nodes, and the recorder calls it only with messages
the wire contract accepted.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from ground_station import foxglove as fg
from soundseek.core.initial import formation_edges
from soundseek.core.params import SINGLE, Scenario
from soundseek.model.exploration import Replica
from soundseek.model.metrics import located_targets

FRAME = "world"

LISTENING, MOVING, SILENT = "listening", "moving", "silent"

# colours (r, g, b, a)
MODE_COLOR = {
    LISTENING: fg.color(0.16, 0.47, 1.0, 1.0),  # blue: standing still, listening
    MOVING: fg.color(1.0, 0.55, 0.0, 1.0),  # orange: moving
    SILENT: fg.color(0.55, 0.55, 0.55, 0.8),
}  # grey: silent, braked by the world
SOURCE_COLOR = fg.color(0.9, 0.1, 0.15, 1.0)
DETECTION_COLOR = fg.color(0.1, 0.75, 0.25, 1.0)
AREA_LINE = fg.color(0.1, 0.7, 0.7, 0.9)
AREA_FILL = fg.color(0.1, 0.7, 0.7, 0.12)
EDGE_COLOR = fg.color(0.85, 0.85, 0.85, 0.9)
DOA_COLOR = fg.color(1.0, 0.85, 0.1, 1.0)
LABEL_COLOR = fg.color(1.0, 1.0, 1.0, 1.0)
TRAIL_PALETTE = [
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
]

_ID_POSE = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def _r(x: float) -> float:
    """Coordinates to the millimetre (short JSON, far below what a scene can show)."""
    return round(float(x), 3)


def _quat(yaw: float) -> dict:
    h = 0.5 * float(yaw)
    return {"x": 0.0, "y": 0.0, "z": round(math.sin(h), 6), "w": round(math.cos(h), 6)}


def _arrow(x: float, y: float, z: float, yaw: float, length: float, col: dict) -> dict:
    """A ``foxglove.ArrowPrimitive`` from (x, y, z) along ``yaw``: head 30 %, shaft 10 % wide."""
    return {
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": _quat(yaw)},
        "shaft_length": _r(0.7 * length),
        "shaft_diameter": _r(0.1 * length),
        "head_length": _r(0.3 * length),
        "head_diameter": _r(0.2 * length),
        "color": col,
    }


def mode_name(mode) -> str:
    if mode is None:
        return SILENT
    return LISTENING if mode < 0.5 else MOVING


def json_number(x) -> float | None:
    """A float for JSON: None for ±inf/NaN (e.g. the step variance P = ∞ right after a reset)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _js(obj) -> str:
    return fg.encode(obj).decode()


def _fl(x: float) -> str:
    """A finite float as JSON text (repr; the caller rounds)."""
    return repr(float(x))


_MODE_COLOR_JS = {m: _js(c) for m, c in MODE_COLOR.items()}
_DOA_JS = _js(DOA_COLOR)
_LABEL_JS = _js(LABEL_COLOR)
_ZERO_DUR = '{"sec":0,"nsec":0}'


class RunView:
    """The derived state of a run (see the module docstring)."""

    def __init__(
        self, scenario: Scenario, *, trail_seconds: float = 60.0, trail_step: float = 1.0
    ) -> None:
        self.s = scenario
        self.n = scenario.n_agents
        self.single = scenario.kind == SINGLE
        self.scale = 0.25 if self.single else 1.0
        self.t = 0.0
        self.pos: np.ndarray | None = None
        self.vel: np.ndarray | None = None
        self.modes: list = [0.0] * self.n
        self.silent: set = set()
        self.sources = np.zeros((0, 2))
        self.status: dict = {}  # agent -> last status message
        self.yaw = [0.0] * self.n
        self.trail_step = trail_step
        self.trails = [
            collections.deque(maxlen=max(2, int(trail_seconds / trail_step))) for _ in range(self.n)
        ]
        # the trails' points as JSON text, encoded once when sampled (parallel to self.trails)
        self._trail_pts = [collections.deque(maxlen=t.maxlen) for t in self.trails]
        self._quat_js = ['"z":0.0,"w":1.0'] * self.n  # the heading's quaternion (z, w), JSON
        self._pos_r: list = []  # positions to the mm, (x, y) floats
        self._pos_js: list = []  # the same as JSON text
        self.last_trail_t = -math.inf
        self.trail_sampled = False
        self._source_cache = None
        self._area_cache = None
        self._team_cache = None
        self._js_cache: dict = {}
        self._trail_js = [
            _js(fg.color(*TRAIL_PALETTE[a % len(TRAIL_PALETTE)], 0.8)) for a in range(self.n)
        ]
        self._trail_tpl = [self._trail_template(a) for a in range(self.n)]
        sc = self.scale
        self._z_body, self._z_text, self._size = repr(0.5 * sc), repr(1.6 * sc), repr(float(sc))
        ln = 3.0 * sc
        self._arrow_dims = (
            f'"shaft_length":{_r(0.7 * ln)!r},"shaft_diameter":{_r(0.1 * ln)!r},'
            f'"head_length":{_r(0.3 * ln)!r},"head_diameter":{_r(0.2 * ln)!r},'
            f'"color":{_DOA_JS}}}'
        )
        self.replica = Replica(scenario.multi.max_areas) if not self.single else None
        self.edges = formation_edges(4) if self.single else []
        self.leaders = sorted(scenario.single.leaders) if self.single else []
        self.roles = {}

    # ------------------------------------------------------------------ input
    def world_state(self, msg) -> tuple:
        """Apply a world snapshot; returns (newly silent, live again) agent ids.

        ``self.trail_sampled`` tells whether the trails took a new sample.
        """
        self.t = msg.t
        pos = np.asarray(msg.pos, dtype=float).reshape(-1, 2)
        vel = np.asarray(msg.vel, dtype=float).reshape(-1, 2)
        self.pos, self.vel = pos, vel
        modes = list(msg.modes)
        self.modes = modes + [None] * (self.n - len(modes))
        self.sources = np.asarray(msg.sources, dtype=float).reshape(-1, 2)
        silent = set(msg.silent)
        lost, back = sorted(silent - self.silent), sorted(self.silent - silent)
        self.silent = silent
        m = min(self.n, pos.shape[0])
        yaw, quat = self.yaw, self._quat_js
        for a, (vx, vy) in enumerate(vel[:m].tolist()):
            if vx * vx + vy * vy > 1e-8:
                y = math.atan2(vy, vx)
                if y != yaw[a] or y == 0.0:  # (-0.0 too)
                    yaw[a] = y
                    h = 0.5 * y
                    quat[a] = f'"z":{round(math.sin(h), 6)!r},"w":{round(math.cos(h), 6)!r}'
        # positions to the millimetre, as floats and as JSON text (every output uses them)
        self._pos_r = [(round(x, 3), round(y, 3)) for x, y in pos[:m].tolist()]
        self._pos_js = [(repr(x), repr(y)) for x, y in self._pos_r]
        self.trail_sampled = self.t - self.last_trail_t >= self.trail_step - 1e-9
        if self.trail_sampled:
            self.last_trail_t = self.t
            for a, (x, y) in enumerate(self._pos_r):
                self.trails[a].append({"x": x, "y": y, "z": 0.0})
                xs, ys = self._pos_js[a]
                self._trail_pts[a].append(f'{{"x":{xs},"y":{ys},"z":0.0}}')
        return lost, back

    def merge_map(self, areas, growths) -> tuple:
        """Merge map rows; returns (new area rows, new growth rows) as lists."""
        r = self.replica
        if r is None:
            return [], []
        na, ng = int(r.counts[0]), int(r.counts[1])
        r.merge_rows(
            np.asarray(areas, dtype=float).reshape(-1, 5).tolist(),
            np.asarray(growths, dtype=float).reshape(-1, 6).tolist(),
        )
        return r.areas[na : r.counts[0], :].tolist(), r.growths[ng : r.counts[1], :].tolist()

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

    def speed(self, a: int) -> float | None:
        if self.vel is None or a >= self.vel.shape[0]:
            return None
        return math.hypot(self.vel[a, 0], self.vel[a, 1])

    def centroid_distance(self) -> float | None:
        if self.pos is None or not len(self.sources) or not len(self.pos):
            return None
        c = self.pos.mean(axis=0)
        return math.hypot(c[0] - self.sources[0, 0], c[1] - self.sources[0, 1])

    def team(self) -> dict:
        """Multi-source progress: detections, areas and sources located so far."""
        r = self.replica
        key = (
            (int(r.counts[0]), int(r.counts[1]), self.sources.tobytes()) if r is not None else None
        )
        if self._team_cache is None or self._team_cache[0] != key:
            dets = r.detections() if r is not None else []
            located = (
                located_targets(self.sources, dets, self.s.multi.r_tt)
                if dets and len(self.sources)
                else 0
            )
            self._team_cache = (
                key,
                {
                    "detections": len(dets),
                    "areas": int(r.counts[0]) if r is not None else 0,
                    "located": int(located),
                    "sources": int(len(self.sources)),
                },
            )
        return dict(self._team_cache[1])

    # ------------------------------------------------------------------ output
    def _entity(self, ts: dict, eid: str, **prims) -> dict:
        e = {
            "timestamp": ts,
            "frame_id": FRAME,
            "id": eid,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            "metadata": prims.pop("metadata", []),
            "arrows": [],
            "cubes": [],
            "spheres": [],
            "cylinders": [],
            "lines": [],
            "triangles": [],
            "texts": [],
            "models": [],
        }
        e.update(prims)
        return e

    def scene(self, t: float) -> dict:
        """A complete ``foxglove.SceneUpdate`` at sim time ``t`` (as a dict)."""
        import json

        return json.loads(self.scene_json(t))

    def scene_json(self, t: float) -> bytes:
        """A complete ``foxglove.SceneUpdate`` at sim time ``t``, as JSON bytes.

        It starts with a deletion of everything earlier, then lists every entity. Entities that
        did not change since an earlier update (sources, explored areas) are re-sent as they were
        encoded then, with the timestamp they were made at. Trails are :meth:`trails_json`.
        """
        ts = fg.timestamp(t)
        tsj = f'{{"sec":{ts["sec"]},"nsec":{ts["nsec"]}}}'
        pos = self.pos if self.pos is not None else np.zeros((0, 2))
        parts = [self._agent_json(a, tsj, pos).encode() for a in range(min(self.n, pos.shape[0]))]
        if self.single and pos.shape[0] >= 4:
            parts.append(fg.encode(self._formation(ts, pos)))
        parts += self._source_parts(ts)
        parts += self._area_parts(ts)
        return (
            b'{"deletions":[{"timestamp":' + tsj.encode() + b',"type":1,"id":""}],'
            b'"entities":[' + b",".join(parts) + b"]}"
        )

    def _agent_json(self, a: int, tsj: str, pos) -> str:
        """The entity of agent ``a``: body (cube: leader, sphere: otherwise) coloured by mode,
        its DoA arrow (explorers), label, the trail's last piece and metadata (JSON text).

        The positions (to the millimetre) and headings come as JSON text from the last
        :meth:`world_state`; ``pos`` is that snapshot's positions."""
        xs, ys = self._pos_js[a]
        mode = self.agent_mode(a)
        st = self.status.get(a)
        role = (
            st.role
            if st is not None
            else (
                "explorer" if not self.single else ("leader" if a in self.leaders else "follower")
            )
        )
        zb = self._z_body
        size = self._size
        body = (
            f'{{"pose":{{"position":{{"x":{xs},"y":{ys},"z":{zb}}},'
            f'"orientation":{{"x":0.0,"y":0.0,{self._quat_js[a]}}}}},'
            f'"size":{{"x":{size},"y":{size},"z":{size}}},'
            f'"color":{_MODE_COLOR_JS[mode]}}}'
        )
        text = (
            f'{{"pose":{{"position":{{"x":{xs},"y":{ys},"z":{self._z_text}}},'
            f'"orientation":{{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}}},"billboard":true,'
            f'"font_size":12.0,"scale_invariant":true,"color":{_LABEL_JS},'
            f'"text":"agent{a} {mode}"}}'
        )
        lines = ""
        pts = self._trail_pts[a]
        if pts:  # the trail's last piece: from its newest sample to here
            lines = (
                f'{{"type":0,"pose":{{"position":{{"x":0.0,"y":0.0,"z":0.0}},'
                f'"orientation":{{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}}},"thickness":2.0,'
                f'"scale_invariant":true,"points":[{pts[-1]},{{"x":{xs},"y":{ys},'
                f'"z":0.0}}],"color":{self._trail_js[a]},"colors":[],"indices":[]}}'
            )
        arrows = ""
        str_js = self._str_js
        meta = f'{{"key":"mode","value":{str_js(mode)}}},{{"key":"role","value":{str_js(role)}}}'
        if st is not None:
            if not self.single:
                hh = 0.5 * st.mu_theta
                arrows = (
                    f'{{"pose":{{"position":{{"x":{xs},"y":{ys},"z":{zb}}},'
                    f'"orientation":{{"x":0.0,"y":0.0,"z":{float(round(math.sin(hh), 6))!r},'
                    f'"w":{float(round(math.cos(hh), 6))!r}}}}},' + self._arrow_dims
                )
            # numbers as text: JSON strings without anything to escape
            meta += (
                f',{{"key":"mu_s","value":"{st.mu_s:.4g}"}}'
                f',{{"key":"mu_theta","value":"{st.mu_theta:.4f}"}}'
                f',{{"key":"P","value":"{st.P:.4g}"}}'
                f',{{"key":"K","value":"{st.K:.4g}"}}'
                f',{{"key":"switches","value":"{st.switches}"}}'
                f',{{"key":"detections","value":"{st.detections}"}}'
            )
        shape = "cubes" if role == "leader" else "spheres"
        other = "spheres" if role == "leader" else "cubes"
        return (
            f'{{"timestamp":{tsj},"frame_id":"{FRAME}","id":"agent/{a}",'
            f'"lifetime":{_ZERO_DUR},"frame_locked":false,"metadata":[{meta}],'
            f'"arrows":[{arrows}],"{shape}":[{body}],"{other}":[],"cylinders":[],'
            f'"lines":[{lines}],"triangles":[],"texts":[{text}],"models":[]}}'
        )

    def _str_js(self, v: str) -> str:
        """A JSON string literal (cached: roles and modes repeat)."""
        out = self._js_cache.get(v)
        if out is None:
            out = _js(str(v))
            if len(self._js_cache) < 4096:
                self._js_cache[v] = out
        return out

    def _formation(self, ts: dict, pos) -> dict:
        """The formation's edges (the square and both diagonals) and its DoA arrow."""
        pts = []
        for i, j in self.edges:
            pts += [(_r(pos[i, 0]), _r(pos[i, 1]), 0.02), (_r(pos[j, 0]), _r(pos[j, 1]), 0.02)]
        prims = {"lines": [fg.line_list(pts, EDGE_COLOR, thickness=1.5, scale_invariant=True)]}
        lead = next((self.status[a] for a in self.leaders if a in self.status), None)
        c = pos[:4].mean(axis=0)
        if lead is not None:
            prims["arrows"] = [_arrow(_r(c[0]), _r(c[1]), 0.3, lead.mu_theta, 1.5, DOA_COLOR)]
        return self._entity(ts, "formation", **prims)

    def trails_update(self, t: float) -> dict:
        """A complete ``foxglove.SceneUpdate`` of the trails (line strips of the positions
        sampled every ``trail_step`` over the last ``trail_seconds``), as a dict."""
        ts = fg.timestamp(t)
        entities = []
        for a, trail in enumerate(self.trails):
            if len(trail) >= 2:
                entities.append(
                    self._entity(
                        ts,
                        f"trail/{a}",
                        lines=[
                            {
                                "type": int(fg.LineType.LINE_STRIP),
                                "pose": _ID_POSE,
                                "thickness": 2.0,
                                "scale_invariant": True,
                                "points": list(trail),
                                "color": fg.color(*TRAIL_PALETTE[a % len(TRAIL_PALETTE)], 0.8),
                                "colors": [],
                                "indices": [],
                            }
                        ],
                    )
                )
        return {"deletions": [fg.deletion(t)], "entities": entities}

    def _trail_template(self, a: int) -> tuple:
        """Agent ``a``'s trail entity as JSON text around its timestamp and points."""
        text = _js(
            self._entity(
                {},
                f"trail/{a}",
                lines=[
                    {
                        "type": int(fg.LineType.LINE_STRIP),
                        "pose": _ID_POSE,
                        "thickness": 2.0,
                        "scale_invariant": True,
                        "points": [],
                        "color": fg.color(*TRAIL_PALETTE[a % len(TRAIL_PALETTE)], 0.8),
                        "colors": [],
                        "indices": [],
                    }
                ],
            )
        )
        head, rest = text.split('"timestamp":{}', 1)
        mid, tail = rest.split('"points":[]', 1)
        return head + '"timestamp":', mid + '"points":[', "]" + tail

    def trails_json(self, t: float) -> bytes:
        """:meth:`trails_update` as JSON bytes (the points encoded once, when sampled)."""
        ts = fg.timestamp(t)
        tsj = f'{{"sec":{ts["sec"]},"nsec":{ts["nsec"]}}}'
        parts = []
        for a, pts in enumerate(self._trail_pts):
            if len(pts) >= 2:
                head, mid, tail = self._trail_tpl[a]
                parts.append(head + tsj + mid + ",".join(pts) + tail)
        return (
            b'{"deletions":[{"timestamp":' + tsj.encode() + b',"type":1,"id":""}],'
            b'"entities":[' + ",".join(parts).encode() + b"]}"
        )

    def _source_parts(self, ts: dict) -> list:
        sc = self.scale
        key = self.sources.tobytes()
        if self._source_cache is None or self._source_cache[0] != key:
            parts = []
            for j, (sx, sy) in enumerate(self.sources.tolist()):
                parts.append(
                    fg.encode(
                        self._entity(
                            ts,
                            f"source/{j}",
                            spheres=[fg.sphere((_r(sx), _r(sy), 0.4 * sc), 0.8 * sc, SOURCE_COLOR)],
                            texts=[
                                fg.text(
                                    (_r(sx), _r(sy), 1.4 * sc),
                                    f"source {j}",
                                    SOURCE_COLOR,
                                    font_size=12.0,
                                )
                            ],
                            metadata=[fg.key_value("x", _r(sx)), fg.key_value("y", _r(sy))],
                        )
                    )
                )
            self._source_cache = (key, parts)
        return self._source_cache[1]

    def _area_parts(self, ts: dict) -> list:
        r = self.replica
        if r is None or not r.counts[0]:
            return []
        key = (int(r.counts[0]), int(r.counts[1]))
        if self._area_cache is None or self._area_cache[0] != key:
            kr = self.s.multi.kr
            parts = []
            for a in sorted(r.area_rows().tolist(), key=lambda row: (row[0], row[1])):
                radius = a[4] * kr ** int(a[5])
                cx, cy = _r(a[2]), _r(a[3])
                parts.append(
                    fg.encode(
                        self._entity(
                            ts,
                            f"area/{int(a[0])}/{int(a[1])}",
                            lines=[
                                fg.circle(
                                    (cx, cy, 0.01),
                                    _r(radius),
                                    AREA_LINE,
                                    segments=48,
                                    thickness=2.0,
                                    scale_invariant=True,
                                )
                            ],
                            cylinders=[fg.disc((cx, cy, 0.0), _r(radius), AREA_FILL)],
                            metadata=[
                                fg.key_value("creator", int(a[0])),
                                fg.key_value("seq", int(a[1])),
                                fg.key_value("radius", f"{radius:.3f}"),
                                fg.key_value("growths", int(a[5])),
                            ],
                        )
                    )
                )
            dets = r.detections()
            if dets:
                parts.append(
                    fg.encode(
                        self._entity(
                            ts,
                            "detections",
                            spheres=[
                                fg.sphere((_r(x), _r(y), 0.2), 0.5, DETECTION_COLOR)
                                for x, y in dets
                            ],
                        )
                    )
                )
            self._area_cache = (key, parts)
        return self._area_cache[1]

    def transforms(self, t: float) -> dict:
        """``foxglove.FrameTransforms``: ``world`` → ``agent<i>`` for every agent."""
        import json

        return json.loads(self.transforms_json(t))

    def transforms_json(self, t: float) -> bytes:
        """:meth:`transforms` as JSON bytes."""
        ts = fg.timestamp(t)
        tsj = f'{{"sec":{ts["sec"]},"nsec":{ts["nsec"]}}}'
        quat = self._quat_js
        out = [
            f'{{"timestamp":{tsj},"parent_frame_id":"{FRAME}",'
            f'"child_frame_id":"agent{a}","translation":{{"x":{xs},'
            f'"y":{ys},"z":0.0}},"rotation":{{"x":0.0,"y":0.0,{quat[a]}}}}}'
            for a, (xs, ys) in enumerate(self._pos_js)
        ]
        return ('{"transforms":[' + ",".join(out) + "]}").encode()
