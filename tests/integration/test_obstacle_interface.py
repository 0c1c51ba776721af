"""The obstacle interface for other programs, as docs/obstacle-interface.md gives it.

* The JSON Schema (``docs/obstacle-message.schema.json``) accepts what swerve's own
  encoder writes and refuses what its decoder refuses, for the cases it can
  express. ``jsonschema`` is not a dependency: :func:`errors` implements the
  keywords the schema uses, and a test holds the schema to those.
* The example (``examples/publish_obstacles.py``) stays under 40 lines and
  imports nothing but the standard library, zenoh and msgpack.
* The example runs as a process against a real emulator and controller on
  loopback: the emulator takes its ground truth from the example's scenes, the
  controller holds case 3's TCP, and the sphere that would hit the arm at rest
  passes without a contact.
"""

from __future__ import annotations

import ast
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh

from protocol.process.zenoh_settings import subscriber_settings
from protocol.wire.obstacles import (
    Obstacle,
    ObstacleSchemaError,
    Scene,
    Shape,
    decode_scene,
    encode_scene,
)
from protocol.world.robots import UR5E
from protocol.world.scenario_file import load_scenario
from robot_emulator.clearance import capsule_clearances
from robot_emulator.kinematics import capsule_segments_in_base
from tests.support.cell import Process
from tests.support.processes import REPO, EmulatorProcess, free_port

pytestmark = pytest.mark.timeout(120)

SCHEMA_PATH = REPO / "docs" / "obstacle-message.schema.json"
EXAMPLE = REPO / "examples" / "publish_obstacles.py"
EXAMPLE_MAX_LINES = 39
"""'under 40 lines', docstring and comments included."""
Q0 = (0.0, -1.9, 1.9, -1.57, -1.57, 0.0)
"""Case 3's start pose, where the controller holds the TCP [rad]."""
RUN_S = 12.0
"""Controller run: its loop starts before the example, whose sphere passes in 5 s."""


# ------------------------------------------------------------ schema subset
Schema = dict[str, Any] | bool

ANNOTATIONS = frozenset({"$schema", "$id", "title", "description", "$comment"})
KEYWORDS = frozenset(
    {
        "type",
        "const",
        "enum",
        "minimum",
        "maximum",
        "exclusiveMinimum",
        "minItems",
        "maxItems",
        "items",
        "prefixItems",
        "required",
        "properties",
        "maxProperties",
        "maxLength",
        "oneOf",
        "$ref",
        "$defs",
    }
)


def _is_type(value: Any, name: str) -> bool:
    """JSON Schema types as msgpack reads them: no bool is a number, no float an int."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    return {
        "object": isinstance(value, dict),
        "array": isinstance(value, list),
        "string": isinstance(value, str),
        "integer": number and isinstance(value, int),
        "number": number and math.isfinite(value),
    }[name]


def _same(a: Any, b: Any) -> bool:
    """``const``/``enum`` equality that tells True from 1 and 1.0 from 1."""
    return type(a) is type(b) and a == b


def errors(
    value: Any, schema: Schema, root: dict[str, Any], path: str = ""
) -> list[str]:
    """Why ``value`` fails ``schema`` (the subset in :data:`KEYWORDS`); [] if valid."""
    if isinstance(schema, bool):
        return [] if schema else [f"{path}: nothing is allowed here"]
    out: list[str] = []
    if "$ref" in schema:
        target: Any = root
        for part in schema["$ref"].removeprefix("#/").split("/"):
            target = target[part]
        out += errors(value, target, root, path)
    if "type" in schema and not _is_type(value, schema["type"]):
        return [*out, f"{path}: not of type {schema['type']}: {value!r}"]
    if "const" in schema and not _same(value, schema["const"]):
        out.append(f"{path}: not {schema['const']!r}: {value!r}")
    if "enum" in schema and not any(_same(value, e) for e in schema["enum"]):
        out.append(f"{path}: not one of {schema['enum']}: {value!r}")
    if _is_type(value, "number"):
        if "minimum" in schema and value < schema["minimum"]:
            out.append(f"{path}: below {schema['minimum']}: {value!r}")
        if "maximum" in schema and value > schema["maximum"]:
            out.append(f"{path}: above {schema['maximum']}: {value!r}")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            out.append(f"{path}: not above {schema['exclusiveMinimum']}: {value!r}")
    if isinstance(value, str) and len(value) > schema.get("maxLength", math.inf):
        out.append(f"{path}: longer than {schema['maxLength']}")
    if isinstance(value, list):
        if (
            not schema.get("minItems", 0)
            <= len(value)
            <= schema.get("maxItems", math.inf)
        ):
            out.append(f"{path}: {len(value)} items")
        prefix = schema.get("prefixItems", [])
        for i, item in enumerate(value):
            sub = prefix[i] if i < len(prefix) else schema.get("items", True)
            out += errors(item, sub, root, f"{path}/{i}")
    if isinstance(value, dict):
        out += [f"{path}: no {k}" for k in schema.get("required", ()) if k not in value]
        if len(value) > schema.get("maxProperties", math.inf):
            out.append(f"{path}: more than {schema['maxProperties']} keys")
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                out += errors(value[key], sub, root, f"{path}/{key}")
    if "oneOf" in schema:
        matches = sum(not errors(value, s, root, path) for s in schema["oneOf"])
        if matches != 1:
            out.append(f"{path}: matches {matches} of oneOf, not 1")
    return out


def schema_keywords(schema: Schema) -> Iterator[str]:
    """Every keyword the schema uses, at any depth."""
    if isinstance(schema, bool):
        return
    for key, sub in schema.items():
        yield key
        if key in ("properties", "$defs"):
            for each in sub.values():
                yield from schema_keywords(each)
        elif key in ("prefixItems", "oneOf"):
            for each in sub:
                yield from schema_keywords(each)
        elif key == "items":
            yield from schema_keywords(sub)


@pytest.fixture(scope="module")
def schema() -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    return loaded


def decoded(data: bytes) -> Any:
    return msgpack.unpackb(data, raw=False)


# ------------------------------------------------------------ the schema
def test_schema_uses_only_the_keywords_the_validator_implements(
    schema: dict[str, Any],
) -> None:
    unknown = set(schema_keywords(schema)) - KEYWORDS - ANNOTATIONS
    assert not unknown, f"teach errors() these keywords first: {sorted(unknown)}"


def test_schema_accepts_what_swerve_encodes(schema: dict[str, Any]) -> None:
    crowd = load_scenario("moving_crowd")  # spheres, capsules and boxes, moving
    shapes = set()
    for seq, t in enumerate((0.0, 1.7, 33.3, 250.0)):
        scene = Scene(seq, 1_700_000_000_000_000_000 + seq, t, crowd.obstacles_at(t))
        shapes |= {o.shape for o in scene.obstacles}
        doc = decoded(encode_scene(scene))
        assert errors(doc, schema, schema) == [], doc
    assert shapes == set(Shape)
    empty = Scene(0, 0, 0.0, (), "")
    assert errors(decoded(encode_scene(empty)), schema, schema) == []


def _valid_doc() -> dict[str, Any]:
    scene = Scene(
        7,
        1_700_000_000_000_000_000,
        1.5,
        (
            Obstacle(1, Shape.SPHERE, (0.1, 0.2, 0.3), size=(0.05,)),
            Obstacle(2, Shape.CAPSULE, (0.0, 0.0, 1.0), size=(0.05, 0.2)),
            Obstacle(3, Shape.BOX, (1.0, 0.0, 0.0), size=(0.1, 0.2, 0.3)),
        ),
        "unit",
    )
    doc: dict[str, Any] = decoded(encode_scene(scene))
    return doc


def _set(path: tuple[Any, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        target: Any = doc
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value

    return mutate


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda doc: doc.pop(key)


REFUSED: dict[str, Callable[[dict[str, Any]], None]] = {
    "version 2": _set(("v",), 2),
    "version 1.0": _set(("v",), 1.0),
    "version true": _set(("v",), True),
    "no seq": _drop("seq"),
    "negative seq": _set(("seq",), -1),
    "float seq": _set(("seq",), 3.0),
    "negative stamp": _set(("stamp_ns",), -5),
    "float stamp": _set(("stamp_ns",), 1.7e18),
    "t not finite": _set(("t",), math.nan),
    "t a string": _set(("t",), "1.5"),
    "src not a string": _set(("src",), 5),
    "src as bin": _set(("src",), b"my_sensor"),
    "src of 257 characters": _set(("src",), "s" * 257),
    "obs a map": _set(("obs",), {}),
    "too many obstacles": lambda doc: doc.update(
        obs=[
            [i, "sphere", [0, 0, 0], [0, 0, 0, 1], [0.1], [0, 0, 0]] for i in range(257)
        ]
    ),
    "obstacle of 5 items": _set(
        ("obs", 0), [1, "sphere", [0, 0, 0], [0, 0, 0, 1], [1]]
    ),
    "negative id": _set(("obs", 0, 0), -1),
    "id 2^31": _set(("obs", 0, 0), 2**31),
    "float id": _set(("obs", 0, 0), 1.0),
    "unknown shape": _set(("obs", 0, 1), "cone"),
    "position of 2": _set(("obs", 0, 2), [0.1, 0.2]),
    "position NaN": _set(("obs", 0, 2), [0.1, math.nan, 0.3]),
    "position infinite": _set(("obs", 0, 2), [0.1, math.inf, 0.3]),
    "position bool": _set(("obs", 0, 2), [0.1, True, 0.3]),
    "position 101 m": _set(("obs", 0, 2), [101.0, 0.0, 0.0]),
    "orientation of 3": _set(("obs", 0, 3), [0, 0, 1]),
    "orientation far from unit": _set(("obs", 0, 3), [0, 0, 0, 2]),
    "sphere with two sizes": _set(("obs", 0, 4), [0.05, 0.1]),
    "zero radius": _set(("obs", 0, 4), [0.0]),
    "capsule with one size": _set(("obs", 1, 4), [0.05]),
    "box with negative half": _set(("obs", 2, 4), [0.1, -0.2, 0.3]),
    "velocity 150 m/s": _set(("obs", 0, 5), [150.0, 0.0, 0.0]),
    "too many keys": lambda doc: doc.update({f"x{i}": 0 for i in range(11)}),
}


def test_schema_accepts_the_valid_document(schema: dict[str, Any]) -> None:
    doc = _valid_doc()
    assert errors(doc, schema, schema) == []
    doc["extra"] = "ignored"  # unknown keys pass both, up to 16 entries
    assert errors(doc, schema, schema) == []
    decode_scene(msgpack.packb(doc))


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_schema_refuses_what_the_decoder_refuses(
    schema: dict[str, Any], case: str
) -> None:
    doc = _valid_doc()
    REFUSED[case](doc)
    with pytest.raises(ObstacleSchemaError):
        decode_scene(msgpack.packb(doc))
    assert errors(doc, schema, schema), f"the schema accepts {case}"


# ------------------------------------------------------------ the example
def test_example_is_short_and_needs_only_zenoh_and_msgpack() -> None:
    text = EXAMPLE.read_text(encoding="utf-8")
    assert text.count("\n") <= EXAMPLE_MAX_LINES
    imported = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
    assert imported - set(sys.stdlib_module_names) == {"msgpack", "zenoh"}


def _clearance_at_rest(obstacles: list[Obstacle]) -> float:
    """Least clearance of the arm standing at :data:`Q0` to any of them [m]."""
    segments = capsule_segments_in_base(UR5E, Q0)
    arrays = (
        np.array([s[0] for s in segments]),
        np.array([s[1] for s in segments]),
        np.array([s[2] for s in segments]),
    )
    return float(capsule_clearances(arrays, obstacles).min())


class _Recorder:
    """Every scene on the key, as bytes, from a session that dials the example."""

    def __init__(self, endpoint: str) -> None:
        config = zenoh.Config()
        for key, value in subscriber_settings([endpoint]).items():
            config.insert_json5(key, json.dumps(value))
        self.payloads: list[bytes] = []
        self._lock = threading.Lock()
        self.session = zenoh.open(config)
        self.sub = self.session.declare_subscriber(
            "swerve/default/obstacles/scene", self._on_sample
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.payloads.append(sample.payload.to_bytes())

    def taken(self) -> list[bytes]:
        with self._lock:
            return list(self.payloads)

    def close(self) -> None:
        self.sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


def _run(tmp_path: Path, emulator: EmulatorProcess, endpoint: str) -> list[bytes]:
    """Controller, then the example; the scenes published while the controller ran."""
    controller: Process | None = None
    example: Process | None = None
    recorder = _Recorder(endpoint)
    try:
        controller = Process(
            [
                *("-m", "controller", "--scenario", "case3", "--out", str(tmp_path)),
                *("--duration", str(RUN_S), "--feed-connect", endpoint),
                *("--robot-host", emulator.host, "--rtde-port", str(emulator.port())),
                *("--script-port", str(emulator.port("script"))),
                *("--dashboard-port", str(emulator.port("dashboard"))),
            ],
            tmp_path / "controller.log",
        )
        # In its loop, holding still without obstacle data: now the sphere may come.
        controller.wait_for(r"obstacle data stale \(none received\)", 60.0)
        example = Process([str(EXAMPLE), endpoint], tmp_path / "example.log")
        controller.wait_for("obstacle data fresh again", 20.0)
        assert controller.wait(RUN_S + 30.0) == 0, controller.text()
        during_run = recorder.taken()
        example.proc.send_signal(signal.SIGINT)
        assert example.wait(10.0) == 0, example.text()
        return during_run
    finally:
        recorder.close()
        if example is not None:
            example.stop()
        if controller is not None:
            controller.stop()


def test_the_controller_avoids_what_the_example_publishes(
    tmp_path: Path, schema: dict[str, Any]
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    q0 = ",".join(repr(x) for x in Q0)
    started = time.monotonic()
    emulator_args = ["--feed-connect", endpoint, "--set", f"q0={q0}"]
    with EmulatorProcess(emulator_args) as emulator:
        during_run = _run(tmp_path, emulator, endpoint)
        assert emulator.stop() == 0, emulator.log_text()
        truth = emulator.summary()
    elapsed_s = time.monotonic() - started

    # What the example published: valid by the schema and by swerve's decoder.
    assert len(during_run) > 100
    scenes = [decode_scene(p) for p in during_run]
    for payload in during_run[:: max(1, len(during_run) // 50)]:
        assert errors(decoded(payload), schema, schema) == []
    assert {s.source for s in scenes} == {"my_sensor"}
    obstacles = [o for s in scenes for o in s.obstacles]
    # The whole pass came while the controller ran: the sphere came to rest.
    assert obstacles[-1].speed == 0.0 and obstacles[0].speed > 0.0
    would_hit = _clearance_at_rest(obstacles)
    assert would_hit < 0.0, f"the sphere misses the arm at rest: {would_hit:.3f} m"

    # The controller took them and kept clear (the emulator's ground truth).
    s = json.loads((tmp_path / "controller_summary.json").read_text())
    assert s["scenes_received"] > 100
    assert s["scenes_rejected"] == 0
    assert s["min_distance_belief_m"] > 0.0
    assert s["min_clearance_reported_m"] > 0.0
    assert truth["clearance_source"] == "feed"
    assert truth["feed_scenes_received"] > 100
    assert truth["feed_rejected"] == 0
    assert truth["contacts"] == 0, truth
    assert truth["min_clearance_m"] > 0.0
    print(  # noqa: T201 (the figures behind docs/obstacle-interface.md)
        f"example: {len(during_run)} scenes, at rest it would be "
        f"{would_hit * 1e3:.1f} mm; controller {s['scenes_received']} scenes, "
        f"obstacle age p50/p99 {s['obstacle_age_us']['p50']:.0f}/"
        f"{s['obstacle_age_us']['p99']:.0f} us, belief min "
        f"{s['min_distance_belief_m'] * 1e3:.1f} mm; truth min "
        f"{truth['min_clearance_m'] * 1e3:.1f} mm; {elapsed_s:.1f} s in all"
    )
