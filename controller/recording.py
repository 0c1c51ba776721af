"""The run's recording: an MCAP file of the control loop, written as it runs.

Every controller run with an ``out_dir`` also writes ``<out_dir>/recording.mcap``
(unless ``record = false``): JSON messages (``json`` encoding) with their JSON
Schemas embedded (``jsonschema``), so Foxglove and PlotJuggler open it without
swerve installed. Topics (reference: ``docs/recording.md``):

========================  ===========================  ===========================
topic                     schema                       when
========================  ===========================  ===========================
``/swerve/joint_states``  ``swerve.JointStates``       every cycle
``/swerve/cycle``         ``swerve.Cycle``             every cycle
``/swerve/obstacles``     ``foxglove.SceneUpdate``     the scene in force changed
``/swerve/pairs``         ``swerve.PairDistances``     every ``pairs_every`` cycles
``/swerve/safety``        ``swerve.SafetyIntervention``  the layer changed the
                                                       command, and once after
``/swerve/status``        ``swerve.Status``            with the status line
========================  ===========================  ===========================

Times: a message's ``log_time`` is the wall clock when the cycle's command went
out (``wall_s`` of ``cycles.npz``) [ns, Unix epoch]; its ``publish_time`` is the
robot's ``timestamp`` of the state the cycle used [ns since the robot started].
Geometry is in the robot base frame (``frame_id`` ``base``) [m, m/s].

The per-cycle values are read from the :class:`~controller.runlog.CycleLog` row
just appended, so the MCAP holds the numbers of ``cycles.npz``, written with 10
significant digits (``%.10g``: a relative error below 5e-10; Python's exact
``repr`` costs three times as much on the 2-core VM). JSON has no NaN or
infinity: a non-finite value is ``null``. Messages are formatted from templates
built once and go into the open chunk (:class:`~controller.mcap_file.McapFile`);
every ``flush_interval_s`` of the cycles' wall clock the chunk goes to the
writer thread, which compresses and writes it, so a SIGKILL loses at most that
much and the chunk in the thread's hands. On :meth:`Recorder.close` the file
gets its summary and index. Memory is bounded by one chunk (~0.3 MB), the
thread's queue, and the chunk index (~100 bytes per flush).
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np

from controller.geometry import DistanceScene
from controller.mcap_file import McapFile
from controller.policy import CycleDecision
from controller.runlog import CycleLog
from protocol.wire.obstacles import Obstacle, Shape

__all__ = [
    "FILE_NAME",
    "FRAME_ID",
    "SCHEMAS",
    "TOPICS",
    "Recorder",
    "read_recording",
    "scene_update",
]

FILE_NAME: Final = "recording.mcap"
FRAME_ID: Final = "base"
"""``frame_id`` of the scene entities: the robot base frame."""
FLUSH_INTERVAL_S: Final = 0.5
"""Default time between chunk flushes [s]: what a SIGKILL loses at most."""
PAIRS_EVERY: Final = 5
"""Default: the pair distances every this many cycles (100 Hz at 500 Hz)."""
ARROW_SECONDS: Final = 0.5
"""A velocity arrow is as long as the obstacle travels in this time [s]."""
_MIN_ARROW_SPEED: Final = 1e-3
"""Below this speed no velocity arrow is drawn [m/s]."""
_ENTITY_CACHE: Final = 1024
"""Obstacle → entity text entries kept (a static scene is formatted once)."""
_F: Final = "%.10g"
"""How a float is written (module docstring)."""

_NUMBER: Final = {"type": "number"}
_NULLABLE: Final = {"type": ["number", "null"]}
_INTEGER: Final = {"type": "integer"}
_FLAG: Final = {"type": "integer", "enum": [0, 1]}


def _vector(description: str) -> dict[str, Any]:
    return {"type": "array", "items": _NUMBER, "description": description}


def _described(base: Mapping[str, Any], description: str) -> dict[str, Any]:
    return {**base, "description": description}


def _object(
    title: str, description: str, properties: Mapping[str, Any]
) -> dict[str, Any]:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": dict(properties),
        "required": list(properties),
    }


_T: Final = _described(_NUMBER, "scenario time from the robot's clock [s]")

JOINT_STATES_SCHEMA: Final = _object(
    "swerve.JointStates",
    "One control cycle's measured joints and commands (cycles.npz's columns).",
    {
        "t": _T,
        "state_seq": _described(_INTEGER, "robot cycle counter of the state used"),
        "q": _vector("measured joint positions [rad]"),
        "qd": _vector("measured joint velocities [rad/s]"),
        "qd_cmd": _vector("joint velocity command sent [rad/s]"),
        "qd_strategy": _vector("the strategy's command, before the layer [rad/s]"),
    },
)
CYCLE_SCHEMA: Final = _object(
    "swerve.Cycle",
    "One control cycle's timings, distances and flags (cycles.npz's columns); "
    "null where cycles.npz has nan or inf.",
    {
        "t": _T,
        "compute_us": _described(_NUMBER, "state received to command sent [us]"),
        "latency_us": _described(_NULLABLE, "robot-side latency it reported [us]"),
        "period_us": _described(_NULLABLE, "since the previous state arrived [us]"),
        "obstacle_age_us": _described(
            _NULLABLE, "age of the scene in force [us] (null: none)"
        ),
        "d_min": _described(
            _NULLABLE, "controller's closest robot-obstacle distance [m] (null: none)"
        ),
        "clearance": _described(
            _NULLABLE, "emulator ground truth [m] (null: not known or no obstacle)"
        ),
        "activation": _described(_NULLABLE, "repulsion activation a_v in [0, 1]"),
        "filtered": _described(_FLAG, "1 when the safety layer changed the command"),
        "blocked": _described(_FLAG, "1 while the task was held as blocked"),
        "stale": _described(_FLAG, "1 when the stale policy held the arm"),
        "skipped": _described(_INTEGER, "states dropped before this one"),
        "tcp": _vector("TCP position, base frame [m]"),
        "tcp_ref": _vector("the task's TCP position, base frame [m]"),
    },
)
PAIRS_SCHEMA: Final = _object(
    "swerve.PairDistances",
    "The robot-obstacle pairs closer than the influence distance.",
    {
        "t": _T,
        "influence_m": _described(_NUMBER, "pairs closer than this are listed [m]"),
        "pairs_total": _described(_INTEGER, "pairs computed this cycle"),
        "pairs": {
            "type": "array",
            "items": _object(
                "swerve.PairDistance",
                "One (obstacle, robot capsule) pair.",
                {
                    "obstacle_id": _described(_INTEGER, "the feed's obstacle id"),
                    "capsule": {"type": "string", "description": "robot capsule"},
                    "distance": _described(_NUMBER, "surface-to-surface distance [m]"),
                },
            ),
        },
    },
)
SAFETY_SCHEMA: Final = _object(
    "swerve.SafetyIntervention",
    "What the safety layer did to a command: sent on every cycle it changed "
    "the command, and on the first cycle after, with modified 0.",
    {
        "t": _T,
        "modified": _described(_FLAG, "1: the command was changed"),
        "infeasible": _described(_FLAG, "1: the dampers needed slack"),
        "slack_max": _described(_NUMBER, "largest damper violation [m/s or rad/s]"),
        "active": _described(_INTEGER, "damper rows at their bound"),
        "speed_cap": _described(_NUMBER, "near-obstacle joint speed cap [rad/s]"),
        "d_min": _described(_NULLABLE, "smallest distance over the rows [m]"),
        "qd_strategy": _vector("the strategy's command [rad/s]"),
        "qd_cmd": _vector("the command sent [rad/s]"),
    },
)
STATUS_SCHEMA: Final = {
    "title": "swerve.Status",
    "description": "The status line's numbers (the controller log's 'status:').",
    "type": "object",
    "properties": {
        "t": _T,
        "duration_s": _described(_NUMBER, "the run's length [s]"),
        "loop_hz": _described(_NULLABLE, "loop rate over the last 500 cycles [Hz]"),
        "latency_p99_us": _described(_NULLABLE, "reported latency p99, same [us]"),
        "clearance_min_m": _described(_NULLABLE, "smallest clearance so far [m]"),
        "deadline_misses": _INTEGER,
        "stale_cycles": _INTEGER,
        "blocked": {"type": "boolean"},
    },
}


def _scene_update_schema() -> dict[str, Any]:
    """The part of ``foxglove.SceneUpdate`` this file uses (the same names)."""
    vec3 = _object(
        "foxglove.Vector3", "A vector [m]", {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER}
    )
    quat = _object(
        "foxglove.Quaternion",
        "An orientation",
        {"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER},
    )
    pose = _object("foxglove.Pose", "A pose", {"position": vec3, "orientation": quat})
    color = _object(
        "foxglove.Color",
        "RGBA in [0, 1]",
        {"r": _NUMBER, "g": _NUMBER, "b": _NUMBER, "a": _NUMBER},
    )
    time_ = _object("time", "A time", {"sec": _INTEGER, "nsec": _INTEGER})
    sized = {"pose": pose, "size": vec3, "color": color}

    def array(item: Mapping[str, Any]) -> dict[str, Any]:
        return {"type": "array", "items": item}

    unused = array({"type": "object", "description": "not used here: always empty"})
    entity = _object(
        "foxglove.SceneEntity",
        "One obstacle: its shape, a velocity arrow, and metadata (id, shape, "
        "size [m], velocity [m/s])",
        {
            "timestamp": time_,
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": _object(
                "duration", "0: until replaced", {"sec": _INTEGER, "nsec": _INTEGER}
            ),
            "frame_locked": {"type": "boolean"},
            "metadata": array(
                _object(
                    "foxglove.KeyValuePair",
                    "A key and its value",
                    {"key": {"type": "string"}, "value": {"type": "string"}},
                )
            ),
            "arrows": array(
                _object(
                    "foxglove.ArrowPrimitive",
                    "An arrow along its pose's +x",
                    {
                        "pose": pose,
                        "shaft_length": _NUMBER,
                        "shaft_diameter": _NUMBER,
                        "head_length": _NUMBER,
                        "head_diameter": _NUMBER,
                        "color": color,
                    },
                )
            ),
            "cubes": array(_object("foxglove.CubePrimitive", "A box", sized)),
            "spheres": array(_object("foxglove.SpherePrimitive", "A sphere", sized)),
            "cylinders": array(
                _object(
                    "foxglove.CylinderPrimitive",
                    "A cylinder along its pose's z",
                    {**sized, "bottom_scale": _NUMBER, "top_scale": _NUMBER},
                )
            ),
            "lines": unused,
            "triangles": unused,
            "texts": unused,
            "models": unused,
        },
    )
    deletion = _object(
        "foxglove.SceneEntityDeletion",
        "type 1: every entity before timestamp",
        {"timestamp": time_, "type": _INTEGER, "id": {"type": "string"}},
    )
    return {
        "title": "foxglove.SceneUpdate",
        "description": "The obstacles in force (a subset of Foxglove's schema)",
        "type": "object",
        "properties": {"deletions": array(deletion), "entities": array(entity)},
        "required": ["deletions", "entities"],
    }


SCENE_UPDATE_SCHEMA: Final = _scene_update_schema()

TOPICS: Final = {
    "/swerve/joint_states": JOINT_STATES_SCHEMA,
    "/swerve/cycle": CYCLE_SCHEMA,
    "/swerve/obstacles": SCENE_UPDATE_SCHEMA,
    "/swerve/pairs": PAIRS_SCHEMA,
    "/swerve/safety": SAFETY_SCHEMA,
    "/swerve/status": STATUS_SCHEMA,
}
"""Topic → its JSON Schema (the schema's name is its ``title``)."""
SCHEMAS: Final = {t: s["title"] for t, s in TOPICS.items()}
"""Topic → schema name."""

_COLORS: Final = {
    Shape.SPHERE: '{"r":0.9,"g":0.3,"b":0.2,"a":0.6}',
    Shape.CAPSULE: '{"r":0.9,"g":0.6,"b":0.1,"a":0.6}',
    Shape.BOX: '{"r":0.3,"g":0.5,"b":0.9,"a":0.6}',
}
_ARROW_COLOR: Final = '{"r":0.1,"g":0.8,"b":0.2,"a":0.9}'
_VEC: Final = '{"x":%s,"y":%s,"z":%s}'.replace("%s", _F)
_QUAT: Final = '{"x":%s,"y":%s,"z":%s,"w":%s}'.replace("%s", _F)
_POSE: Final = '{"position":' + _VEC + ',"orientation":' + _QUAT + "}"
_ENTITY: Final = (
    ',"frame_id":"' + FRAME_ID + '","id":"%d","lifetime":{"sec":0,"nsec":0},'
    '"frame_locked":false,"metadata":[{"key":"id","value":"%d"},'
    '{"key":"shape","value":"%s"},{"key":"size","value":"[%s]"},'
    '{"key":"velocity","value":"[%s]"}],"arrows":[%s],"cubes":[%s],'
    '"spheres":[%s],"cylinders":[%s],"lines":[],"triangles":[],"texts":[],'
    '"models":[]}'
)
_SIZED: Final = '{"pose":%s,"size":' + _VEC + ',"color":%s}'
_CYLINDER: Final = (
    '{"pose":%s,"size":' + _VEC + ',"bottom_scale":1,"top_scale":1,"color":%s}'
)
_ARROW: Final = (
    '{"pose":%s,"shaft_length":' + _F + ',"shaft_diameter":0.01,'
    '"head_length":0.03,"head_diameter":0.025,"color":' + _ARROW_COLOR + "}"
)


def _nulled(text: str) -> str:
    """JSON text with Python's ``nan`` and ``inf`` (from ``%g``) as ``null``."""
    if "nan" in text or "inf" in text:
        text = text.replace("-inf", "null").replace("inf", "null")
        text = text.replace("nan", "null")
    return text


def _floats(name: str, n: int) -> str:
    """``"name":[%.10g,...]`` for ``n`` floats."""
    return f'"{name}":[' + ",".join([_F] * n) + "]"


def _arrow_orientation(
    v: Sequence[float], speed: float
) -> tuple[float, float, float, float]:
    """The quaternion ``(x, y, z, w)`` turning +x onto ``v`` (an arrow's axis)."""
    ux, uy, uz = v[0] / speed, v[1] / speed, v[2] / speed
    w = 1.0 + ux
    if w < 1e-9:  # noqa: PLR2004 (antiparallel: half a turn about z)
        return (0.0, 0.0, 1.0, 0.0)
    # (w, cross(x, u)) = (1 + ux, 0, -uz, uy), normalized.
    norm = math.sqrt(w * w + uz * uz + uy * uy)
    return (0.0, -uz / norm, uy / norm, w / norm)


def _entity_body(o: Obstacle) -> str:
    """One obstacle as a ``foxglove.SceneEntity`` after its ``timestamp``.

    A sphere is a sphere, a box a cube, a capsule a cylinder along its axis
    with a sphere at each end; a moving obstacle has an arrow along its
    velocity, :data:`ARROW_SECONDS` of travel long. Sizes in Foxglove's
    convention: full extents (diameters, lengths) [m].
    """
    position, orientation = o.position, o.orientation
    pose = _POSE % (*position, *orientation)
    color = _COLORS[o.shape]
    spheres: list[str] = []
    cubes = cylinders = arrows = ""
    if o.shape is Shape.SPHERE:
        r2 = 2.0 * o.size[0]
        spheres.append(_SIZED % (pose, r2, r2, r2, color))
    elif o.shape is Shape.BOX:
        hx, hy, hz = o.size
        cubes = _SIZED % (pose, 2.0 * hx, 2.0 * hy, 2.0 * hz, color)
    else:
        radius, half = o.size
        r2 = 2.0 * radius
        cylinders = _CYLINDER % (pose, r2, r2, 2.0 * half, color)
        qx, qy, qz, qw = orientation  # the local z axis in the base frame
        axis = (
            2.0 * (qx * qz + qw * qy),
            2.0 * (qy * qz - qw * qx),
            1.0 - 2.0 * (qx * qx + qy * qy),
        )
        for sign in (-half, half):
            end = [p + sign * a for p, a in zip(position, axis, strict=True)]
            spheres.append(_SIZED % (_POSE % (*end, *orientation), r2, r2, r2, color))
    speed = o.speed
    if speed > _MIN_ARROW_SPEED:
        turn = _arrow_orientation(o.velocity, speed)
        arrows = _ARROW % (_POSE % (*position, *turn), speed * ARROW_SECONDS)
    return _ENTITY % (
        o.id,
        o.id,
        o.shape,
        ",".join([_F % s for s in o.size]),
        ",".join([_F % v for v in o.velocity]),
        arrows,
        cubes,
        ",".join(spheres),
        cylinders,
    )


def _stamp(ns: int) -> str:
    sec, nsec = divmod(ns, 1_000_000_000)
    return f'{{"sec":{sec},"nsec":{nsec}}}'


def scene_update(
    obstacles: Sequence[Obstacle],
    stamp_ns: int,
    cache: dict[Obstacle, str] | None = None,
) -> bytes:
    """The obstacles as one ``foxglove.SceneUpdate`` (JSON): all replaced.

    Every update deletes the entities before it (``type`` 1, ALL) and lists
    the obstacles in force; an entity's ``id`` is the obstacle's, and its
    ``metadata`` says the id, shape, ``size`` (the wire's, :data:`SIZE_FIELDS
    <protocol.wire.obstacles.SIZE_FIELDS>`) [m] and ``velocity`` [m/s].

    Args:
        obstacles: The obstacles, base frame.
        stamp_ns: The update's time [ns, Unix epoch].
        cache: Obstacle → formatted entity, reused for an unchanged one.
    """
    stamp = _stamp(stamp_ns)
    entities = []
    for o in obstacles:
        body = None if cache is None else cache.get(o)
        if body is None:
            body = _entity_body(o)
            if cache is not None:
                if len(cache) >= _ENTITY_CACHE:
                    cache.clear()
                cache[o] = body
        entities.append('{"timestamp":' + stamp + body)
    return (
        '{"deletions":[{"timestamp":'
        + stamp
        + ',"type":1,"id":""}],"entities":['
        + ",".join(entities)
        + "]}"
    ).encode()


class Recorder:
    """Writes one run's MCAP file as it runs (module docstring).

    Args:
        path: The file to write.
        dof: Joints.
        capsule_names: The robot's capsules, in the distance scene's order.
        influence_m: Pairs closer than this go to ``/swerve/pairs`` [m].
        metadata: Strings for the file's ``swerve`` metadata record
            (scenario, strategy, joint names, ...).
        flush_interval_s: Hand the chunk to the writer this often, in the
            cycles' wall clock [s].
        pairs_every: Record the pair distances every this many cycles.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        dof: int,
        capsule_names: Sequence[str],
        influence_m: float,
        metadata: Mapping[str, str] | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        pairs_every: int = PAIRS_EVERY,
    ) -> None:
        self.path = Path(path)
        self._file = McapFile(open(self.path, "wb"))  # noqa: SIM115 (closed in close)
        channels: dict[str, int] = {}
        for topic, schema in TOPICS.items():
            schema_id = self._file.add_schema(
                str(schema["title"]),
                "jsonschema",
                json.dumps(schema, separators=(",", ":")).encode(),
            )
            channels[topic] = self._file.add_channel(topic, "json", schema_id)
        if metadata:
            self._file.add_metadata("swerve", metadata)
        self._file.start()
        self.channels: Final = channels
        """Topic → channel id."""
        self._joints = channels["/swerve/joint_states"]
        self._cycle_ch = channels["/swerve/cycle"]
        self._obstacles_ch = channels["/swerve/obstacles"]
        self._pairs_ch = channels["/swerve/pairs"]
        self._safety_ch = channels["/swerve/safety"]
        self._status_ch = channels["/swerve/status"]
        self._capsules = tuple(json.dumps(name) for name in capsule_names)
        self._m = len(capsule_names)
        self.influence_m = float(influence_m)
        self._flush_ns = int(flush_interval_s * 1e9)
        self._next_flush_ns = -1
        self._pairs_every = pairs_every
        arrays = ("q", "qd", "qd_cmd", "qd_strategy")
        self._joint_template = (
            '{"t":'
            + _F
            + ',"state_seq":%d,'
            + ",".join(_floats(k, dof) for k in arrays)
            + "}"
        )
        self._cycle_template = (
            '{"t":%s,"compute_us":%s,"latency_us":%s,"period_us":%s,'
            '"obstacle_age_us":%s,"d_min":%s,"clearance":%s,"activation":%s,'.replace(
                "%s", _F
            )
            + '"filtered":%d,"blocked":%d,"stale":%d,"skipped":%d,'
            + _floats("tcp", 3)
            + ","
            + _floats("tcp_ref", 3)
            + "}"
        )
        self._safety_template = (
            '{"t":'
            + _F
            + ',"modified":%d,"infeasible":%d,"slack_max":'
            + _F
            + ',"active":%d,"speed_cap":'
            + _F
            + ',"d_min":'
            + _F
            + ","
            + _floats("qd_strategy", dof)
            + ","
            + _floats("qd_cmd", dof)
            + "}"
        )
        self._pair_template = '{"obstacle_id":%d,"capsule":%s,"distance":' + _F + "}"
        self._pairs_head = (
            '{"t":' + _F + ',"influence_m":' + _F + ',"pairs_total":%d,"pairs":['
        )
        self._entities: dict[Obstacle, str] = {}
        self._last_obstacles: object = None
        self._intervening = False
        self._rows = 0
        self.closed = False

    @property
    def dropped_chunks(self) -> int:
        """Chunks the writer thread could not take (it was behind)."""
        return self._file.dropped_chunks

    @property
    def error(self) -> str | None:
        """Why the writer thread stopped writing (a disk error), if it did."""
        return None if self._file.error is None else str(self._file.error)

    # ------------------------------------------------------------ per cycle
    def cycle(
        self,
        log: CycleLog,
        robot_time_s: float,
        decision: CycleDecision,
        obstacles: Sequence[Obstacle],
        distances: DistanceScene | None,
    ) -> None:
        """Record the cycle just appended to ``log`` (its last row).

        Args:
            log: The run's per-cycle log; nothing is recorded when it took no
                new row since the last call (full).
            robot_time_s: The robot's ``timestamp`` of the cycle's state [s].
            decision: The cycle's decision, after accounting.
            obstacles: The obstacles in force (the same sequence object while
                the scene is unchanged: a new object is recorded).
            distances: The distance scene of the cycle (None: none computed).
        """
        i = log.rows - 1
        if i < self._rows:
            return  # no new row: the log is full
        self._rows = i + 1
        c = log.columns
        log_ns = int(float(c["wall_s"][i]) * 1e9)
        pub_ns = int(robot_time_s * 1e9)
        t = float(c["t"][i])
        add = self._file.add
        seq = i & 0xFFFFFFFF
        qd_strategy = c["qd_strategy"][i].tolist()
        qd_cmd = c["qd_cmd"][i].tolist()
        joints = self._joint_template % (
            t,
            int(c["state_seq"][i]),
            *c["q"][i].tolist(),
            *c["qd"][i].tolist(),
            *qd_cmd,
            *qd_strategy,
        )
        add(self._joints, log_ns, pub_ns, _nulled(joints).encode(), seq)
        cycle = self._cycle_template % (
            t,
            float(c["compute_us"][i]),
            float(c["latency_us"][i]),
            float(c["period_us"][i]),
            float(c["obstacle_age_us"][i]),
            float(c["d_min"][i]),
            float(c["clearance"][i]),
            float(c["activation"][i]),
            int(c["filtered"][i]),
            int(c["blocked"][i]),
            int(c["stale"][i]),
            int(c["skipped"][i]),
            *c["tcp"][i].tolist(),
            *c["tcp_ref"][i].tolist(),
        )
        add(self._cycle_ch, log_ns, pub_ns, _nulled(cycle).encode(), seq)
        if obstacles is not self._last_obstacles:
            self._last_obstacles = obstacles
            update = scene_update(obstacles, log_ns, self._entities)
            add(self._obstacles_ch, log_ns, pub_ns, update, seq)
        if (
            distances is not None
            and decision.step is not None
            and i % self._pairs_every == 0
        ):
            self._pairs(t, distances, log_ns, pub_ns, seq)
        safety = decision.safety
        if safety is not None and (safety.modified or self._intervening):
            self._intervening = safety.modified
            text = self._safety_template % (
                t,
                safety.modified,
                safety.infeasible,
                float(safety.slack_max),
                int(safety.active),
                float(safety.speed_cap),
                float(safety.d_min),
                *qd_strategy,
                *qd_cmd,
            )
            add(self._safety_ch, log_ns, pub_ns, _nulled(text).encode(), seq)
        if log_ns >= self._next_flush_ns:
            if self._next_flush_ns >= 0:
                self._file.flush()
            self._next_flush_ns = log_ns + self._flush_ns

    def _pairs(
        self, t: float, scene: DistanceScene, log_ns: int, pub_ns: int, seq: int
    ) -> None:
        d = scene.d
        near = np.flatnonzero(d < self.influence_m).tolist()
        text = self._pairs_head % (t, self.influence_m, d.size)
        if near:
            ids = scene.obstacle_ids.tolist()
            distance = d.tolist()
            m, template, capsules = self._m, self._pair_template, self._capsules
            text += ",".join(
                [template % (ids[k // m], capsules[k % m], distance[k]) for k in near]
            )
        self._file.add(self._pairs_ch, log_ns, pub_ns, (text + "]}").encode(), seq)

    def status(
        self, numbers: Mapping[str, Any], wall_ns: int, robot_time_s: float
    ) -> None:
        """Record the status line's numbers (:data:`STATUS_SCHEMA`'s fields)."""
        values = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in numbers.items()
        }
        data = json.dumps(values, separators=(",", ":")).encode()
        self._file.add(self._status_ch, wall_ns, int(robot_time_s * 1e9), data)

    def close(self) -> None:
        """Write the last chunk, the summary and the index; close the file."""
        if not self.closed:
            self.closed = True
            self._file.close()


def read_recording(path: str | Path) -> Iterator[tuple[str, int, int, Any]]:
    """Every message of a recording as ``(topic, log_time, publish_time, value)``.

    In file order, the JSON decoded, times in ns. Reads sequentially with
    ``mcap``'s stream reader, so a file cut short (the controller killed)
    yields everything up to its last complete chunk instead of failing.
    """
    from mcap.exceptions import McapError  # noqa: PLC0415 (only readers need it)
    from mcap.records import Channel, Message  # noqa: PLC0415
    from mcap.stream_reader import StreamReader  # noqa: PLC0415

    channels: dict[int, str] = {}
    with open(path, "rb") as fh:
        try:
            for record in StreamReader(fh).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    value = json.loads(record.data)
                    topic = channels[record.channel_id]
                    yield topic, record.log_time, record.publish_time, value
        except (McapError, struct.error, ValueError, EOFError):
            return
