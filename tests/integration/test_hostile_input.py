"""Hostile input against a real emulator process, on loopback, bounded in time.

What tests/integration/test_emulator_rtde.py checks one malformed package at a
time, and test_swerve_program.py one unsafe command at a time, is done here
as a storm and a schedule:

(a) garbage and malformed packages over TCP and garbage datagrams over UDP,
    while a well-behaved client streams at 500 Hz: the emulator keeps
    serving, the good client's stream is measured for gaps, the bad input is
    counted in the summary and logged;
(b) a schedule of unsafe commands on the swerve registers (NaN, infinities,
    over-limit speed and acceleration, non-positive acceleration, unknown
    modes) between valid ones: each is refused and counted, the arm
    decelerates, and no package ever shows a joint past its speed limit or a
    per-cycle speed change past the acceleration limit;
(c) a second client that tries to take the command registers (TCP and UDP)
    gets IN_USE, and its forged data packages never move the arm while the
    owner keeps control.

Each test writes its figures to stderr (``pytest -s`` shows them) and to the
junit properties.
"""

from __future__ import annotations

import itertools
import math
import random
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest

from protocol.rtde import MessageLevel, Role, TextMessage
from protocol.rtde import command_channel as cc
from protocol.world.robots import UR5E
from tests.integration.test_swerve_program import Driver
from tests.support.hostile import (
    RandomChooser,
    StateSpec,
    build_state,
    frame_raw,
    mutate,
    valid_stream,
)
from tests.support.processes import EmulatorProcess
from tests.support.rtde_client import RtdeTestClient

pytestmark = pytest.mark.timeout(90)

DT = 0.002
WATCHDOG_S = cc.DEFAULT_WATCHDOG_CYCLES * DT
"""No fresh command this long trips the program's watchdog [s]."""
QD_MAX = UR5E.qd_max
DV_MAX = max(UR5E.qdd_max) * DT
EPS = 1e-9


def _report(record: Callable[[str, object], None], figures: dict[str, Any]) -> None:
    for key, value in figures.items():
        record(key, value)
    sys.stderr.write(f"\nhostile-input figures: {figures}\n")


# ------------------------------------------------------------------ (a)
def _tcp_attacks(seed: int) -> list[bytes]:
    """Hostile byte streams, one per connection, from the shared generators."""
    ch = RandomChooser(seed)
    client_side = build_state(StateSpec(Role.SERVER, version=2))
    attacks = [
        ch.raw(4096),  # noise: almost surely a broken size field (fatal)
        struct.pack(">HB", 0xFFFF, ord("O")) + b"x" * 64,  # over the size limit
        struct.pack(">HB", 1, ord("V")),  # size below the header
        frame_raw(ord("Z"), b"\x00" * 8) * 150,  # recoverable x 150: > 100 errors
        frame_raw(ord("U"), b"\x07" + b"\x00" * 40) * 20,  # data, unknown recipe
        frame_raw(ord("S"), b"\x01\x02"),  # start with a payload
    ]
    for _ in range(14):
        attacks.append(mutate(ch, valid_stream(ch, client_side, 6)))
    return attacks


def _attack_tcp(
    host: str, port: int, attacks: list[bytes], stop: threading.Event
) -> None:
    for data in attacks:
        if stop.is_set():
            return
        with socket.create_connection((host, port), timeout=2.0) as s:
            try:
                s.sendall(data)
                s.settimeout(0.2)
                deadline = time.monotonic() + 0.3
                while time.monotonic() < deadline and s.recv(65536):
                    pass  # drain the emulator's text messages until it closes
            except OSError:
                pass  # closed on us: expected for a broken stream


def _attack_udp(host: str, port: int, count: int, stop: threading.Event) -> None:
    rng = random.Random(11)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(count):
            if stop.is_set():
                return
            if i % 2:
                s.sendto(rng.randbytes(rng.randint(1, 1400)), (host, port))
            else:  # framed but wrong: an unknown type, a truncated package
                s.sendto(
                    frame_raw(rng.randint(0, 255), rng.randbytes(20))[:-3], (host, port)
                )
            time.sleep(0.002)


def test_garbage_over_tcp_and_udp_while_a_client_streams(
    record_property: Callable[[str, object], None],
) -> None:
    with EmulatorProcess(["--udp-port", "0"]) as emu:
        host = emu.host
        udp_host, udp_port = emu.addresses["udp"]
        good = RtdeTestClient(host, emu.port())
        good.handshake()
        assert good.setup_outputs(["timestamp"], 500.0).accepted
        assert good.start()
        attacks = _tcp_attacks(3)
        stop = threading.Event()
        threads = [
            threading.Thread(
                target=_attack_tcp, args=(host, emu.port(), attacks, stop), daemon=True
            ),
            threading.Thread(
                target=_attack_udp, args=(udp_host, udp_port, 1000, stop), daemon=True
            ),
        ]
        for t in threads:
            t.start()
        samples = good.receive_for(4.0)
        stop.set()
        for t in threads:
            t.join(10.0)
        # still serving: a new client gets through the whole setup
        with RtdeTestClient(host, emu.port()) as late:
            assert late.handshake() == (5, 11, 1, 108318)
            assert late.setup_outputs(["timestamp"], 500.0).accepted
            assert late.start()
            assert late.receive()["timestamp"] > samples[-1]["timestamp"]
        good.close()
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
        log = emu.log_text()
    ticks = [round((s["timestamp"] - samples[0]["timestamp"]) / DT) for s in samples]
    missed = sum(b - a - 1 for a, b in itertools.pairwise(ticks))
    figures = {
        "good_packages": len(samples),
        "good_missed": missed,
        "tcp_attack_connections": len(attacks),
        "udp_datagrams": 1000,
        "bad_packages": summary["bad_packages"],
        "closed_for_errors": summary["closed_for_errors"],
        "udp_sessions": summary["udp_sessions"],
        "rtde_connections": summary["rtde_connections"],
        "tick_overruns": summary["tick_overruns"],
        "missed_ticks": summary["missed_ticks"],
    }
    _report(record_property, figures)
    assert all(b > a for a, b in itertools.pairwise(ticks)), "no repeats"
    # Ticks the robot itself skipped (a stolen vCPU: docs/testing.md) show as
    # timestamp gaps too since robot time keeps pace with the clock; the
    # attacks must not cost the good client a package from a tick that ran.
    lost = missed - summary["missed_ticks"]
    assert lost <= 2, f"the good client missed {missed} packages, {lost} of ticks run"
    assert summary["rtde_connections"] == len(attacks) + 2
    # every attack connection produced at least one counted error, and so did
    # the datagrams (each broken one ends its UDP session)
    assert summary["bad_packages"] >= len(attacks) + 500
    assert summary["closed_for_errors"] >= 3 + 400
    assert summary["udp_sessions"] >= 400
    assert "more than 100 errors" in log
    assert "exceeds the limit of 8192 bytes" in log
    assert "datagram ends inside a package" in log or "unknown package type" in log


# ------------------------------------------------------------------ (b)
HOSTILE_COMMANDS: list[tuple[str, int, list[float], float]] = [
    ("nan speed", 1, [math.nan, 0, 0, 0, 0, 0], 2.0),
    ("+inf speed", 1, [0, math.inf, 0, 0, 0, 0], 2.0),
    ("-inf speed", 1, [0, 0, 0, 0, 0, -math.inf], 2.0),
    ("nan accel", 1, [0.2, 0, 0, 0, 0, 0], math.nan),
    ("inf accel", 1, [0.2, 0, 0, 0, 0, 0], math.inf),
    ("speed over limit", 1, [0, 0, math.pi * 1.05, 0, 0, 0], 2.0),
    ("huge speed", 1, [1e300, 0, 0, 0, 0, 0], 2.0),
    ("accel over limit", 1, [0.2, 0, 0, 0, 0, 0], 41.0),
    ("zero accel", 1, [0.2, 0, 0, 0, 0, 0], 0.0),
    ("negative accel", 1, [0.2, 0, 0, 0, 0, 0], -5.0),
    ("mode 2", 2, [0.2, 0, 0, 0, 0, 0], 2.0),
    ("mode -1", -1, [0.2, 0, 0, 0, 0, 0], 2.0),
    ("mode int32 max", 2**31 - 1, [0.2, 0, 0, 0, 0, 0], 2.0),
    ("stop with nan", 0, [math.nan] * 6, 2.0),
]
CRUISE = [0.4, -0.3, 0.2, 0.0, 0.0, 0.1]


class Monitor:
    """Checks every state package against the limits and keeps the extremes."""

    def __init__(self) -> None:
        self.packages = 0
        self.max_speed = 0.0
        self.max_dv = 0.0
        self._last: tuple[float, ...] | None = None
        self._last_t = 0.0

    def see(self, state: dict[str, Any]) -> dict[str, Any]:
        qd = state["actual_qd"]
        assert all(math.isfinite(x) for x in (*qd, *state["actual_q"]))
        for x, limit in zip(qd, QD_MAX, strict=True):
            assert abs(x) <= limit * (1 + EPS), f"joint speed {x} over {limit}"
        self.max_speed = max(self.max_speed, *(abs(x) for x in qd))
        t = state["timestamp"]
        if self._last is not None:
            # per control cycle: cycles the emulator's host skipped (robot
            # time counts them) put several physics steps between packages
            cycles = max(1, round((t - self._last_t) / DT))
            dv = max(abs(a - b) for a, b in zip(qd, self._last, strict=True)) / cycles
            assert dv <= DV_MAX * (1 + 1e-6) + EPS, f"speed step {dv} over {DV_MAX}"
            self.max_dv = max(self.max_dv, dv)
        self._last = qd
        self._last_t = t
        self.packages += 1
        return state


def test_unsafe_command_schedule_is_refused_counted_and_decelerates(
    record_property: Callable[[str, object], None],
) -> None:
    with EmulatorProcess() as emu:
        d = Driver(emu)
        d.upload()
        mon = Monitor()
        state = mon.see(d.state())
        client_stalls = 0  # our own gaps between cruise commands > watchdog
        for refusals, (name, mode, qd, accel) in enumerate(HOSTILE_COMMANDS, 1):
            # back to cruise (0.4 rad/s at 4 rad/s^2: 50 cycles; more if late)
            sent_at = None
            for _ in range(500):
                now = time.monotonic()
                if sent_at is not None and now - sent_at > WATCHDOG_S:
                    client_stalls += 1
                sent_at = now
                d.command(state, CRUISE, accel=4.0)
                state = mon.see(d.state())
                if state["actual_qd"] != pytest.approx(CRUISE, abs=1e-9):
                    continue
                # At cruise in the newest package, not in one queued while
                # this client was stalled: the robot may be braking on its
                # watchdog by then, and the speeds after the refusal would
                # rise again as the cruise commands sent to catch up land.
                for queued in d.rtde.drain():
                    state = mon.see(queued)
                if state["actual_qd"] == pytest.approx(CRUISE, abs=1e-9):
                    break
            assert state["actual_qd"] == pytest.approx(CRUISE, abs=1e-9), name
            last_good = d.cmd_seq
            applied_before = state[cc.APPLIED_CMD_SEQ_REGISTER]
            d.cmd_seq += 1
            d.rtde.send_inputs(
                d.rid, [d.cmd_seq, state[cc.STATE_SEQ_REGISTER], mode, *qd, accel]
            )
            speeds = []
            applied = set()
            for _ in range(300):  # no command: 0.4 rad/s at 10 rad/s^2 is 40 ms
                state = mon.see(d.state())
                speeds.append(max(abs(x) for x in state["actual_qd"]))
                rejected = state[cc.REJECTED_COMMANDS_REGISTER] == refusals
                if rejected:
                    applied.add(state[cc.APPLIED_CMD_SEQ_REGISTER])
                if rejected and speeds[-1] == 0.0:
                    break
            assert state[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.REJECTED, name
            assert state[cc.REJECTED_COMMANDS_REGISTER] == refusals, name
            # The refused command changes nothing in force: one cruise command
            # stays applied, not older than the one applied when the hostile
            # one was sent. Which one it is depends on the client's timing:
            # the registers hold the last package that arrived before a tick,
            # so cruise commands sent in a burst (a client catching up on
            # queued state packages) may all be overwritten before any tick.
            assert len(applied) == 1, (name, applied)
            assert applied_before <= applied.pop() <= last_good, name
            assert all(b <= a + EPS for a, b in itertools.pairwise(speeds))
            step = cc.DEFAULT_STOP_DECELERATION * DT
            assert speeds[0] >= max(CRUISE) - 2 * step - EPS, "no jump to rest"
            assert speeds[-1] == 0.0, f"{name}: not at rest"
        d.close()
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
        log = emu.log_text()
    figures = {
        "hostile_commands": len(HOSTILE_COMMANDS),
        "rejected_commands": summary["rejected_commands"],
        "fresh_commands": summary["fresh_commands"],
        "packages_checked": mon.packages,
        "max_joint_speed": round(mon.max_speed, 6),
        "max_speed_step": round(mon.max_dv, 6),
        "watchdog_trips": summary["watchdog_trips"],
        "client_stalls": client_stalls,
    }
    _report(record_property, figures)
    assert summary["rejected_commands"] == len(HOSTILE_COMMANDS)
    assert log.count("rejected:") >= len(HOSTILE_COMMANDS)
    # A refusal disarms the watchdog: it may trip only where this client
    # itself went quiet past it while cruising (the VM's host stalls the test
    # process too: seen once beside CPU hogs, at up to 46 % steal).
    assert summary["watchdog_trips"] <= client_stalls, figures
    assert not summary["protective_stop"]


# ------------------------------------------------------------------ (c)
def test_a_second_client_cannot_take_or_drive_the_command_registers(
    record_property: Callable[[str, object], None],
) -> None:
    with EmulatorProcess(["--udp-port", "0"]) as emu:
        owner = Driver(emu)
        owner.upload()
        mon = Monitor()
        state = mon.see(owner.state())
        for _ in range(100):
            owner.command(state, CRUISE, accel=4.0)
            state = mon.see(owner.state())
        in_force = state[cc.APPLIED_CMD_SEQ_REGISTER]
        intruder = RtdeTestClient(emu.host, emu.port())
        intruder.handshake()
        refused = intruder.setup_inputs(cc.COMMAND_INPUTS)
        assert refused.recipe_id == 0 and not refused.accepted
        assert set(refused.types) == {"IN_USE"}
        one = intruder.setup_inputs([cc.QD_REGISTERS[0]])
        assert one.types == ("IN_USE",) and one.recipe_id == 0
        # a register of its own is fine, and gets a real recipe id (3)
        own = intruder.setup_inputs(["input_double_register_40"])
        assert own.accepted and own.recipe_id == 3
        udp_host, udp_port = emu.addresses["udp"]
        with RtdeTestClient(udp_host, udp_port, udp=True) as udp_intruder:
            udp_intruder.handshake()
            assert udp_intruder.setup_inputs(cc.COMMAND_INPUTS).types == (
                ("IN_USE",) * len(cc.COMMAND_INPUTS)
            )
        # forged command packages: every recipe id the intruder might guess
        forged = struct.pack(">iii7d", 10**6, 0, 1, *([3.0] * 6), 40.0)
        wild = [0.0] * 6
        sent = 0
        for i in range(200):
            rid = i % 8
            try:
                intruder.send_raw(frame_raw(ord("U"), bytes((rid,)) + forged))
                sent += 1
                if rid == own.recipe_id:
                    intruder.send_inputs(own.recipe_id, [3.0])  # its own register
            except OSError:
                pass  # closed for errors: the owner goes on regardless
            owner.command(state, CRUISE, accel=4.0)
            state = mon.see(owner.state())
            wild = [
                max(a, abs(b)) for a, b in zip(wild, state["actual_qd"], strict=True)
            ]
            assert state["actual_qd"] == pytest.approx(CRUISE, abs=1e-9)
            # the owner reads its stream a few packages behind after the pause
            # above, so the seq in force lags; it is always one of the owner's
            applied = state[cc.APPLIED_CMD_SEQ_REGISTER]
            assert in_force <= applied <= owner.cmd_seq
        # the owner still steers
        slow = [0.1, 0, 0, 0, 0, 0]
        for _ in range(100):
            owner.command(state, slow, accel=4.0)
            state = mon.see(owner.state())
        assert state["actual_qd"] == pytest.approx(slow, abs=1e-9)
        assert state[cc.REJECTED_COMMANDS_REGISTER] == 0
        intruder.close()
        owner.close()
        assert emu.stop() == 0, emu.log_text()
        summary = emu.summary()
        log = emu.log_text()
    figures = {
        "forged_packages": sent,
        "bad_packages": summary["bad_packages"],
        "closed_for_errors": summary["closed_for_errors"],
        "rejected_commands": summary["rejected_commands"],
        "max_joint_speed_during_forgery": round(max(wild), 6),
    }
    _report(record_property, figures)
    assert max(wild) <= max(CRUISE) + 1e-9
    # ids 0..2 and 4..7 are unknown on the intruder's connection: counted; the
    # connection is closed once it passes 100 errors
    assert summary["bad_packages"] >= 100
    assert summary["closed_for_errors"] == 1
    assert "input recipe refused" in log and "IN_USE" in log
    assert summary["rejected_commands"] == 0


# ------------------------------------------------ edge values and log lines
def test_subnormal_output_frequency_streams_and_client_text_cannot_forge_log_lines(
    emulator: EmulatorProcess,
) -> None:
    """A subnormal frequency and control characters in client text.

    A frequency of 5e-324 Hz is inside (0, 500] and is accepted; its
    decimation (``500 / 5e-324`` is infinite) is capped, so the connection
    streams and lives on rather than dying with an internal error. Client
    text is logged escaped, so a newline in a text message or a variable name
    cannot forge a line (here a fake ``ready:``, which
    tests/support/processes.py itself parses).
    """
    with RtdeTestClient(emulator.host, emulator.port()) as c:
        c.handshake()
        assert c.setup_outputs(["timestamp"], 5e-324).accepted
        assert c.start()
        # The first package goes out on the next tick, the one after in 2^31
        # cycles: take it, so the requests below read their own replies.
        c.receive()
        forged = "hi\nready: listening on 127.0.0.1:1 (rtde)"
        c.send(TextMessage(forged, "x\r\ny", MessageLevel.INFO))
        assert not c.setup_outputs(["timestamp", "a\nb"], 500.0).accepted
        assert c.handshake() == (5, 11, 1, 108318), "the connection lives on"
        emulator.wait_for_log(r"says \(x\\r\\ny, INFO\): hi\\nready")
    log = emulator.log_text()
    assert "internal error" not in log and "Traceback" not in log
    assert not any(
        line.startswith("ready: listening on 127.0.0.1:1 ") for line in log.splitlines()
    )
    assert not any(line.strip() == "b" for line in log.splitlines())
