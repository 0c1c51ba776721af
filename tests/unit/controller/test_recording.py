"""The MCAP recorder: rows written, read back with the ``mcap`` reader, decoded."""

from __future__ import annotations

import io
import json
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from controller.mcap_file import McapFile
from controller.policy import CommandKind, CycleDecision
from controller.recording import SCHEMAS, TOPICS, Recorder, read_recording
from controller.runlog import CycleLog
from controller.safety import SafetyResult
from controller.strategies.base import StepResult
from protocol.wire.obstacles import Obstacle, Shape

DOF = 6
CAPSULES = ("upper_arm", "forearm", "wrist")
ROWS = 40


class _Distances:
    """The two attributes of a DistanceScene the recorder reads."""

    def __init__(self, d: list[float], ids: list[int]) -> None:
        self.d = np.asarray(d)
        self.obstacle_ids = np.asarray(ids)


def _decision(modified: bool) -> CycleDecision:
    step = StepResult(qd=np.zeros(DOF), qd_nominal=np.zeros(DOF), d_min=0.1)
    safety = SafetyResult(
        qd=np.zeros(DOF),
        modified=modified,
        infeasible=False,
        slack_max=0.0,
        active=2 if modified else 0,
        speed_cap=1.5,
        d_min=0.1,
    )
    return CycleDecision(
        np.zeros(DOF), CommandKind.SPEEDJ, False, False, 0.1, 0.4, step, safety, ()
    )


_SCENE_A = (
    Obstacle(1, Shape.SPHERE, (0.4, 0.1, 0.3), size=(0.05,), velocity=(-0.2, 0, 0)),
    Obstacle(2, Shape.CAPSULE, (0.3, -0.2, 0.5), size=(0.04, 0.1)),
    Obstacle(3, Shape.BOX, (0.6, 0.0, 0.1), size=(0.1, 0.2, 0.05)),
)
_SCENE_B = (_SCENE_A[0],)


def _record(path: Path, flush_interval_s: float = 0.5) -> CycleLog:
    """ROWS cycles, 2 ms apart: a new scene at row 20, the layer acting at 10-14."""
    rng = np.random.default_rng(7)
    log = CycleLog(ROWS + 5, DOF)
    recorder = Recorder(
        path,
        dof=DOF,
        capsule_names=CAPSULES,
        influence_m=0.2,
        metadata={"scenario": "unit"},
        flush_interval_s=flush_interval_s,
        pairs_every=5,
    )
    wall0 = time.time()
    distances = _Distances([0.05, 0.3, 0.15, 0.5, 0.5, 0.5, 0.1, 0.9, 0.9], [1, 2, 3])
    for i in range(ROWS):
        log.append(
            t=i * 0.002,
            state_seq=100 + i,
            q=rng.normal(size=DOF),
            qd=rng.normal(size=DOF),
            qd_cmd=rng.normal(size=DOF),
            qd_strategy=rng.normal(size=DOF),
            tcp=rng.normal(size=3),
            tcp_ref=rng.normal(size=3),
            d_min=math.inf if i < 3 else 0.05,
            clearance=math.nan,
            period_us=2000.0 + i,
            compute_us=rng.uniform(100, 900),
            obstacle_age_us=math.nan if i == 0 else 4000.0,
            latency_us=800.0,
            wall_s=wall0 + i * 0.002,
            skipped=float(i == 7),
            stale=0.0,
            activation=0.3,
            filtered=float(10 <= i < 15),
            blocked=0.0,
        )
        recorder.cycle(
            log,
            50.0 + i * 0.002,
            _decision(modified=10 <= i < 15),
            _SCENE_A if i < 20 else _SCENE_B,
            distances,  # type: ignore[arg-type]
        )
    recorder.status({"t": 0.07, "loop_hz": math.nan, "blocked": False}, 1, 50.07)
    recorder.close()
    return log


def _by_topic(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {topic: [] for topic in TOPICS}
    for topic, _, _, value in read_recording(path):
        out[topic].append(value)
    return out


def test_the_reader_finds_every_channel_with_its_schema_embedded(
    tmp_path: Path,
) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for topic, channel in channels.items():
            assert channel.message_encoding == "json"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == SCHEMAS[topic]
            assert json.loads(schema.data)["title"] == schema.name
        counts = {
            c.topic: summary.statistics.channel_message_counts.get(i, 0)
            for i, c in summary.channels.items()
        }
        # Indexed reading (what Foxglove does) sees every message too.
        indexed = sum(1 for _ in reader.iter_messages())
        metadata = list(reader.iter_metadata())
    assert counts["/swerve/joint_states"] == ROWS
    assert counts["/swerve/cycle"] == ROWS
    assert counts["/swerve/obstacles"] == 2
    assert counts["/swerve/pairs"] == ROWS // 5
    assert counts["/swerve/safety"] == 6
    assert counts["/swerve/status"] == 1
    assert indexed == sum(counts.values())
    assert metadata[0].name == "swerve"
    assert metadata[0].metadata == {"scenario": "unit"}


def test_the_values_are_the_logs(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    v = _record(path).view()
    got = _by_topic(path)
    joints, cycles = got["/swerve/joint_states"], got["/swerve/cycle"]
    for name in ("q", "qd", "qd_cmd", "qd_strategy"):
        np.testing.assert_allclose([m[name] for m in joints], v[name], rtol=1e-9)
    assert [m["state_seq"] for m in joints] == list(range(100, 100 + ROWS))
    np.testing.assert_allclose([m["t"] for m in cycles], v["t"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(
        [m["compute_us"] for m in cycles], v["compute_us"], rtol=1e-9
    )
    # JSON has no nan or inf: null.
    assert [m["d_min"] for m in cycles[:4]] == [None, None, None, 0.05]
    assert cycles[0]["obstacle_age_us"] is None
    assert all(m["clearance"] is None for m in cycles)
    assert [m["skipped"] for m in cycles[6:9]] == [0, 1, 0]
    assert [m["filtered"] for m in cycles[9:16]] == [0, 1, 1, 1, 1, 1, 0]
    safety = got["/swerve/safety"]
    assert [m["modified"] for m in safety] == [1, 1, 1, 1, 1, 0]
    assert safety[0]["active"] == 2
    np.testing.assert_allclose(safety[0]["qd_cmd"], v["qd_cmd"][10], rtol=1e-9)
    assert got["/swerve/status"] == [{"t": 0.07, "loop_hz": None, "blocked": False}]


def test_the_pairs_within_influence_by_obstacle_and_capsule(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    pairs = _by_topic(path)["/swerve/pairs"][0]
    assert pairs["influence_m"] == 0.2
    assert pairs["pairs_total"] == 9
    # Pair i: obstacle i // 3 against capsule i % 3; those under 0.2 m.
    assert pairs["pairs"] == [
        {"obstacle_id": 1, "capsule": "upper_arm", "distance": 0.05},
        {"obstacle_id": 1, "capsule": "wrist", "distance": 0.15},
        {"obstacle_id": 3, "capsule": "upper_arm", "distance": 0.1},
    ]


def test_the_obstacles_as_foxglove_scene_entities(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _record(path)
    first, second = _by_topic(path)["/swerve/obstacles"]
    assert first["deletions"][0]["type"] == 1  # all replaced
    sphere, capsule, box = first["entities"]
    assert sphere["frame_id"] == "base"
    assert sphere["id"] == "1"
    assert sphere["spheres"][0]["size"] == {"x": 0.1, "y": 0.1, "z": 0.1}
    assert sphere["spheres"][0]["pose"]["position"] == {"x": 0.4, "y": 0.1, "z": 0.3}
    (arrow,) = sphere["arrows"]  # moving at 0.2 m/s along -x
    assert arrow["shaft_length"] == pytest.approx(0.1)
    assert arrow["pose"]["orientation"] == {"x": 0, "y": 0, "z": 1, "w": 0}
    meta = {kv["key"]: kv["value"] for kv in sphere["metadata"]}
    assert meta == {
        "id": "1",
        "shape": "sphere",
        "size": "[0.05]",
        "velocity": "[-0.2,0,0]",
    }
    (cylinder,) = capsule["cylinders"]
    assert cylinder["size"] == {"x": 0.08, "y": 0.08, "z": 0.2}
    ends = sorted(s["pose"]["position"]["z"] for s in capsule["spheres"])
    assert ends == pytest.approx([0.4, 0.6])
    assert capsule["arrows"] == []
    assert box["cubes"][0]["size"] == {"x": 0.2, "y": 0.4, "z": 0.1}
    assert [e["id"] for e in second["entities"]] == ["1"]


def test_a_file_cut_short_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _record(path, flush_interval_s=0.01)  # a chunk every 5 cycles
    data = path.read_bytes()
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    # (Flushed every 5 cycles in a tight loop, the writer thread may drop
    # some: a chunk lost whole, never a torn one.)
    assert len(chunks) >= 2
    # Cut in the middle of the last chunk: the ones before read back.
    last = chunks[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])
    joints = [m for topic, *_, m in read_recording(cut) if topic.endswith("states")]
    in_three = sum(
        1
        for topic, log_ns, *_ in read_recording(path)
        if topic.endswith("states") and log_ns <= chunks[-2].message_end_time
    )
    assert len(joints) == in_three > 0


class _GatedFile(io.FileIO):
    """A file whose writes wait for ``gate`` once ``hold`` is set."""

    def __init__(self, path: Path, gate: threading.Event) -> None:
        super().__init__(path, "wb")
        self.gate = gate
        self.hold = False

    def write(self, data: Any) -> int:
        if self.hold:
            self.gate.wait(10.0)
        return super().write(data)


def test_a_writer_behind_drops_whole_chunks_and_counts_them(tmp_path: Path) -> None:
    gate = threading.Event()
    path = tmp_path / "slow.mcap"
    stream = _GatedFile(path, gate)
    file = McapFile(stream)
    channel = file.add_channel("/x", "json", file.add_schema("x", "jsonschema", b"{}"))
    file.start()
    stream.hold = True  # the disk stalls: the writer thread waits in write
    for k in range(10):
        file.add(channel, k + 1, k + 1, b"{}")
        file.flush()  # never waits
    # One chunk in the thread's hands (or about to be), four queued.
    assert file.dropped_chunks in {5, 6}
    gate.set()
    file.close()
    written = [m for topic, *_, m in read_recording(path) if topic == "/x"]
    assert len(written) == 10 - file.dropped_chunks
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.message_count == len(written)
