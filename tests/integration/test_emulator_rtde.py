"""The emulator as a real process, driven over loopback with our own RTDE client."""

from __future__ import annotations

import itertools
import math
import socket
import struct
import subprocess
import sys
import time

import pytest

from protocol.rtde import (
    ControlPackageSetupOutputs,
    DataPackage,
    MessageLevel,
    RequestProtocolVersion,
    RequestProtocolVersionReply,
    TextMessage,
)
from robot_emulator.robot import TIMESTAMP_AT_START_S
from tests.support.processes import REPO, EmulatorProcess
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(60)

DT = 0.002


def _client(emu: EmulatorProcess) -> RtdeTestClient:
    return RtdeTestClient(emu.host, emu.port())


def _steps(samples: list[dict[str, object]]) -> list[float]:
    ts = [float(s["timestamp"]) for s in samples]  # type: ignore[arg-type]
    return [round(b - a, 9) for a, b in itertools.pairwise(ts)]


def test_sigterm_exits_zero_with_a_summary_that_counts_the_ticks_served(
    emulator: EmulatorProcess,
) -> None:
    # Stop only after a package has shown ticks running: a SIGTERM right after
    # "ready" may land before the first tick (0 ticks, seen under CPU load).
    with _client(emulator) as client:
        client.handshake()
        assert client.setup_outputs(["timestamp"], 500.0).accepted
        assert client.start()
        timestamp = client.receive()["timestamp"]
    ticks_by_then = round((timestamp - TIMESTAMP_AT_START_S) / DT)
    assert emulator.stop() == 0
    summary = emulator.summary()
    assert ticks_by_then >= 1
    # Robot time counts the cycles an overrun skipped too (Robot.catch_up).
    assert summary["ticks"] + summary["missed_ticks"] >= ticks_by_then
    assert summary["packages_sent"] >= 1
    assert summary["tick_period_us"]["count"] == summary["ticks"] - 1


def test_port_taken_gives_clear_error(emulator: EmulatorProcess) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robot_emulator", "--port", str(emulator.port())],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 1
    assert f"rtde port {emulator.port()} on 127.0.0.1 is already in use" in proc.stderr


def test_non_loopback_host_refused_without_flag() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robot_emulator", "--host", "0.0.0.0"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2  # a usage error, as the feed and controller say
    assert "not a loopback address" in proc.stderr


def test_v2_stream_at_500hz_with_idle_state(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        assert c.handshake() == (5, 11, 1, 108318)
        names = [
            "timestamp",
            "actual_q",
            "robot_mode",
            "safety_mode",
            "joint_mode",
            "runtime_state",
            "robot_status_bits",
            "safety_status_bits",
            "actual_TCP_pose",
        ]
        reply = c.setup_outputs(names, 500.0)
        assert reply.recipe_id == 1
        assert reply.types == (
            "DOUBLE",
            "VECTOR6D",
            "INT32",
            "INT32",
            "VECTOR6INT32",
            "UINT32",
            "UINT32",
            "UINT32",
            "VECTOR6D",
        )
        assert c.start()
        samples = c.receive_for(0.5)
    assert 200 <= len(samples) <= 260
    # every tick delivered, none twice
    _assert_only_the_robots_own_gaps(emulator, _missed(samples, DT))
    first = samples[0]
    assert first["timestamp"] > 40.0
    assert first["robot_mode"] == 7
    assert first["safety_mode"] == 1
    assert first["joint_mode"] == (253,) * 6
    assert first["runtime_state"] == 1
    assert first["robot_status_bits"] == 1
    assert first["safety_status_bits"] == 1


def test_protocol_v1_outputs_without_recipe_id(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        reply = c.request(RequestProtocolVersion(1))
        assert reply == RequestProtocolVersionReply(True)
        o = c.setup_outputs(["timestamp", "actual_q"])
        assert o.recipe_id is None
        assert o.types == ("DOUBLE", "VECTOR6D")
        assert c.start()
        raw = c.sock.recv(65536)
    # header + 8 + 48 bytes of fields, no recipe id byte
    assert struct.unpack_from(">HB", raw) == (3 + 56, ord("U"))


def test_unsupported_protocol_version_refused(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        assert c.request(RequestProtocolVersion(3)) == RequestProtocolVersionReply(
            False
        )
        assert c.conn.protocol_version == 1


@pytest.mark.parametrize(("hz", "step"), [(125.0, 0.008), (100.0, 0.010), (250, 0.004)])
def test_output_frequency_decimates_by_whole_cycles(
    emulator: EmulatorProcess, hz: float, step: float
) -> None:
    with _client(emulator) as c:
        c.handshake()
        c.setup_outputs(["timestamp"], hz)
        c.start()
        samples = c.receive_for(0.3)
    _assert_only_the_robots_own_gaps(emulator, _missed(samples, step))


def test_out_of_range_frequency_and_unknown_name_refused(
    emulator: EmulatorProcess,
) -> None:
    with _client(emulator) as c:
        c.handshake()
        bad = c.setup_outputs(["timestamp"], 1000.0)
        assert bad.recipe_id == 0 and not bad.accepted
        unknown = c.setup_outputs(["timestamp", "no_such_output"], 500.0)
        assert unknown.recipe_id == 0
        assert unknown.types == ("DOUBLE", "NOT_FOUND")
        assert not c.start(), "no valid output recipe: start refused"


def test_trailing_comma_accepted(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        c.handshake()
        payload = struct.pack(">d", 500.0) + b"timestamp,actual_q,"
        c.send_raw(struct.pack(">HB", 3 + len(payload), ord("O")) + payload)
        # Decode the reply with a connection that knows a request is pending.
        c.conn._pending.append(
            ControlPackageSetupOutputs(("timestamp", "actual_q"), 500)
        )
        reply = c.next_event()
        assert reply.types == ("DOUBLE", "VECTOR6D")  # type: ignore[union-attr]


def test_four_clients_each_with_own_recipe_and_rate(emulator: EmulatorProcess) -> None:
    clients = [_client(emulator) for _ in range(4)]
    rates = [500.0, 250.0, 125.0, 50.0]
    recipes = [
        ["timestamp"],
        ["timestamp", "actual_q"],
        ["timestamp", "actual_qd", "robot_mode"],
        ["timestamp", "actual_TCP_pose"],
    ]
    missed = 0
    try:
        for c, names, hz in zip(clients, recipes, rates, strict=True):
            c.handshake()
            assert c.setup_outputs(names, hz).accepted
            c.start()
        for c, names, hz in zip(clients, recipes, rates, strict=True):
            samples = c.receive_for(0.2)
            assert set(samples[0]) == set(names)
            # each client on its own grid; its missing packages only ones
            # the host skipped (the clients sample one after the other)
            missed = max(missed, _missed(samples, round(1 / hz, 9)))
    finally:
        for c in clients:
            c.close()
    _assert_only_the_robots_own_gaps(emulator, missed)


def test_inputs_owned_per_connection_and_released(emulator: EmulatorProcess) -> None:
    names = ["input_int_register_24", "input_double_register_24"]
    with _client(emulator) as a, _client(emulator) as b:
        a.handshake()
        b.handshake()
        assert a.setup_inputs(names).recipe_id == 1
        # the same names again on the same connection are fine (ur_rtde does it)
        assert a.setup_inputs(names[:1]).recipe_id == 2
        refused = b.setup_inputs(["input_double_register_24", "input_int_register_30"])
        assert refused.recipe_id == 0
        assert refused.types == ("IN_USE", "INT32")
        a.close()
        time.sleep(0.1)
        again = b.setup_inputs(["input_double_register_24"])
        # a refused recipe still used up id 1 on b's connection
        assert again.recipe_id == 2 and again.accepted


def test_inputs_applied_without_start_and_readable_as_outputs(
    emulator: EmulatorProcess,
) -> None:
    with _client(emulator) as writer, _client(emulator) as reader:
        writer.handshake()
        rid = writer.setup_inputs(
            ["input_int_register_40", "input_double_register_40"]
        ).recipe_id
        writer.send_inputs(rid, [12345, -2.5])  # never sends START
        reader.handshake()
        reader.setup_outputs(["input_int_register_40", "input_double_register_40"])
        reader.start()
        time.sleep(0.05)
        sample = reader.receive_for(0.05)[-1]
    assert sample == {"input_int_register_40": 12345, "input_double_register_40": -2.5}


def _streamer(emu: EmulatorProcess) -> RtdeTestClient:
    c = _client(emu)
    c.handshake()
    c.setup_outputs(["timestamp"], 500.0)
    c.start()
    return c


def _cycles_missed(c: RtdeTestClient) -> int:
    """Packages missing from 0.3 s of a 500 Hz stream."""
    return _missed(c.receive_for(0.3), DT)


def _missed(samples: list[dict[str, object]], period: float) -> int:
    """Packages a stream decimated to ``period`` [s] left out.

    Every step must be a whole number of periods (the decimation grid, no
    repeats); the periods beyond one per step are returned. A skipped control
    cycle on the grid costs a decimated stream one package.
    """
    steps = _steps(samples)
    assert steps, samples
    periods = [s / period for s in steps]
    assert all(n >= 1 and math.isclose(n, round(n)) for n in periods), steps
    return sum(round(n) - 1 for n in periods)


def _assert_only_the_robots_own_gaps(emu: EmulatorProcess, missed: int) -> None:
    """Every package the stream missed is owed to a cycle the host skipped.

    Robot time counts the cycles an overrun skipped (a stolen vCPU beside a
    CPU hog), so those show as gaps; a misbehaving client must cause none.
    """
    assert emu.stop() == 0, emu.log_text()
    skipped = emu.summary()["missed_ticks"]
    assert missed <= skipped, f"{missed} packages missing, {skipped} cycles skipped"


def test_unknown_package_type_gets_text_and_connection_goes_on(
    emulator: EmulatorProcess,
) -> None:
    with _streamer(emulator) as other, _client(emulator) as bad:
        bad.handshake()
        bad.send_raw(struct.pack(">HB", 5, ord("Z")) + b"\x00\x00")
        event = bad.next_event(skip_text=False)
        assert event.level == MessageLevel.ERROR  # type: ignore[union-attr]
        assert "unknown package type" in event.message  # type: ignore[union-attr]
        # the same connection still works
        assert bad.handshake() == (5, 11, 1, 108318)
        missed = _cycles_missed(other)
    _assert_only_the_robots_own_gaps(emulator, missed)


def test_malformed_payload_rejected_and_nothing_applied(
    emulator: EmulatorProcess,
) -> None:
    with _client(emulator) as c, _client(emulator) as reader:
        c.handshake()
        rid = c.setup_inputs(
            ["input_int_register_41", "input_int_register_42"]
        ).recipe_id
        # a data package one byte short of its recipe
        c.send_raw(struct.pack(">HBB", 3 + 1 + 7, ord("U"), rid) + b"\x00" * 7)
        event = c.next_event(skip_text=False)
        assert "needs 8 bytes" in event.message  # type: ignore[union-attr]
        # for an unknown recipe
        c.send_raw(struct.pack(">HBBi", 8, ord("U"), 77, 5))
        event = c.next_event(skip_text=False)
        assert "unknown recipe 77" in event.message  # type: ignore[union-attr]
        reader.handshake()
        reader.setup_outputs(["input_int_register_41", "input_int_register_42"])
        reader.start()
        assert reader.receive() == {
            "input_int_register_41": 0,
            "input_int_register_42": 0,
        }


def test_oversized_package_closes_only_that_connection(
    emulator: EmulatorProcess,
) -> None:
    with _streamer(emulator) as other, _client(emulator) as bad:
        bad.handshake()
        bad.send_raw(struct.pack(">HB", 60000, ord("O")) + b"x" * 100)
        event = bad.next_event(skip_text=False)
        assert event.level == MessageLevel.EXCEPTION  # type: ignore[union-attr]
        assert "exceeds the limit" in event.message  # type: ignore[union-attr]
        assert isinstance(bad.next_event(), type(bad.next_event())) and bad.closed
        missed = _cycles_missed(other)
    _assert_only_the_robots_own_gaps(emulator, missed)
    assert emulator.summary()["closed_for_errors"] == 1


def test_client_vanishing_mid_package_applies_nothing() -> None:
    with EmulatorProcess() as emu:
        c = _client(emu)
        c.handshake()
        rid = c.setup_inputs(["input_int_register_43"]).recipe_id
        full = struct.pack(">HBBi", 8, ord("U"), rid, 999)
        c.send_raw(full[:6])  # half the package, then gone
        c.close()
        with _client(emu) as reader:
            reader.handshake()
            reader.setup_outputs(["input_int_register_43"])
            reader.start()
            assert reader.receive() == {"input_int_register_43": 0}
        emu.wait_for_log(r"stream ended inside a package \(6 bytes dropped\)")
        assert emu.stop() == 0


def test_stalled_client_is_closed_and_others_unaffected() -> None:
    with EmulatorProcess(["--set", "stall_timeout_s=0.3"]) as emu:
        other = _streamer(emu)
        stalled = _client(emu)
        stalled.handshake()
        stalled.send_raw(b"\x00\x20")  # a header promising 32 bytes, never sent
        missed = _cycles_missed(other)
        stalled.sock.settimeout(2.0)
        events = []
        while not stalled.closed:
            events.append(stalled.next_event(skip_text=False))
        assert any(
            "stalled in mid-package" in getattr(e, "message", "") for e in events
        )
        other.close()
        stalled.close()
        _assert_only_the_robots_own_gaps(emu, missed)
        assert emu.summary()["closed_for_stall"] == 1


def test_client_that_stops_reading_is_closed() -> None:
    with EmulatorProcess(["--set", "max_backlog_bytes=20000"]) as emu:
        lazy = _client(emu)
        lazy.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        lazy.handshake()
        big = ["actual_q", "actual_qd", "target_q", "target_qd", "target_qdd"]
        big += ["actual_TCP_pose", "actual_TCP_speed", "target_TCP_pose"]
        lazy.setup_outputs(["timestamp", *big], 500.0)
        lazy.start()
        other = _streamer(emu)
        emu.wait_for_log(r"closed: not reading", timeout_s=20)
        missed = _cycles_missed(other)
        other.close()
        lazy.close()
        _assert_only_the_robots_own_gaps(emu, missed)
        assert emu.summary()["closed_for_backlog"] == 1


def test_cb3_version_streams_at_125hz() -> None:
    with EmulatorProcess(["--controller-version", "3.15.7.106331"]) as emu:
        with _client(emu) as c:
            assert c.handshake() == (3, 15, 7, 106331)
            assert not c.setup_outputs(["timestamp"], 500.0).accepted
            c.setup_outputs(["timestamp"], 125.0)
            c.start()
            missed = _missed(c.receive_for(0.3), 0.008)
            # a 5.x-only output is unknown on CB3
            assert c.setup_outputs(["ft_raw_wrench"], 125.0).types == ("NOT_FOUND",)
        # on CB3 the control cycle itself is 8 ms
        _assert_only_the_robots_own_gaps(emu, missed)


def test_udp_transport_carries_the_same_packages() -> None:
    with EmulatorProcess(["--udp-port", "0"]) as emu:
        host, port = emu.addresses["udp"]
        with RtdeTestClient(host, port, udp=True) as c:
            assert c.handshake() == (5, 11, 1, 108318)
            c.setup_outputs(["timestamp", "actual_q"], 500.0)
            rid = c.setup_inputs(["input_double_register_44"]).recipe_id
            c.send_inputs(rid, [1.25])
            c.setup_outputs(["timestamp", "input_double_register_44"], 500.0)
            c.start()
            samples = c.receive_for(0.3)
        assert samples[-1]["input_double_register_44"] == 1.25
        steps = _steps(samples)
        # UDP may drop on a busy machine, never duplicate or reorder
        assert all(s > 0 and math.isclose(s / DT, round(s / DT)) for s in steps)
        assert emu.stop() == 0
        assert emu.summary()["udp_sessions"] == 1


def test_text_message_from_client_is_logged(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        c.handshake()
        c.send(TextMessage("hello", "Python Client", MessageLevel.INFO))
        emulator.wait_for_log(r"says \(Python Client, INFO\): hello")


def test_data_package_roundtrip_through_registers(emulator: EmulatorProcess) -> None:
    with _client(emulator) as c:
        c.handshake()
        rid = c.setup_inputs(
            ["input_bit_register_64", "input_int_register_45"]
        ).recipe_id
        c.send(DataPackage(rid, (True, -7)))
        c.setup_outputs(["input_bit_register_64", "input_int_register_45"])
        c.start()
        time.sleep(0.02)
        assert c.receive_for(0.02)[-1] == {
            "input_bit_register_64": True,
            "input_int_register_45": -7,
        }
