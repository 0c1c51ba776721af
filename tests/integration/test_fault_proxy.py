"""The fault proxy (deploy.faultproxy): alone against an echo server, and in the loop.

The first tests run the proxy process against a loopback echo server and check
what it promises: TCP order under jitter, the delay it adds, UDP loss counts and
reordering, stall windows, refusals and a clean exit. The last three are full
closed-loop runs of case 2 through the launcher with the proxy between
controller and emulator, judged by the emulator's ground truth and counters.
"""

from __future__ import annotations

import itertools
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from deploy.launcher import RunOptions, launch
from protocol.rtde import command_channel as cc
from protocol.world.robots import get_description
from tests.support.faultproxy import EchoServer, start_proxy
from tests.support.host import StealMeter

pytestmark = pytest.mark.timeout(90)

UR5E = get_description("ur5e")
MSG = 16  # bytes per numbered message


def _stream(
    address: tuple[str, int], transport: str, count: int, interval_s: float
) -> tuple[list[float], dict[int, float], list[int]]:
    """Send ``count`` numbered messages every ``interval_s``; collect the echoes.

    Returns the send times, the receive time by number and the order received
    (monotonic seconds).
    """
    kind = socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM
    sent: list[float] = []
    received: dict[int, float] = {}
    order: list[int] = []
    with socket.socket(socket.AF_INET, kind) as s:
        s.connect(address)
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(0.5)
        done = threading.Event()

        def reader() -> None:
            buf = b""
            while not done.is_set() or len(order) < count:
                try:
                    data = s.recv(65536)
                except TimeoutError:
                    if done.is_set():
                        return
                    continue
                except OSError:
                    return
                if not data:
                    return
                now = time.monotonic()
                buf += data
                while len(buf) >= MSG:
                    seq = int.from_bytes(buf[:4], "big")
                    buf = buf[MSG:]
                    received[seq] = now
                    order.append(seq)

        thread = threading.Thread(target=reader, daemon=True)
        thread.start()
        next_t = time.monotonic()
        for i in range(count):
            sent.append(time.monotonic())
            s.send(i.to_bytes(4, "big") + bytes(MSG - 4))
            next_t += interval_s
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.3)  # the last echoes
        done.set()
        thread.join(2.0)
    return sent, received, order


@pytest.fixture
def tcp_echo() -> Any:
    echo = EchoServer("tcp")
    yield echo
    echo.close()


@pytest.fixture
def udp_echo() -> Any:
    echo = EchoServer("udp")
    yield echo
    echo.close()


def _stop(proc: subprocess.Popen[str]) -> int:
    proc.send_signal(signal.SIGTERM)
    return proc.wait(10)


def test_tcp_keeps_order_under_jitter_and_adds_the_delay(
    tcp_echo: Any, tmp_path: Path
) -> None:
    summary = tmp_path / "proxy.json"
    args = ("--delay-ms", "3", "--jitter-ms", "2", "--summary", str(summary))
    with start_proxy(tcp_echo.address, "tcp", args) as (proc, address):
        # One message per ms: jitter (+-2 ms) would reorder them if allowed.
        sent, received, order = _stream(address, "tcp", 1000, 0.001)
        assert _stop(proc) == 0
    assert order == list(range(1000))
    rtt_ms = [(received[i] - sent[i]) * 1e3 for i in range(1000)]
    print(  # noqa: T201
        f"\nTCP 3+-2 ms each way: RTT min {min(rtt_ms):.2f} median "
        f"{statistics.median(rtt_ms):.2f} ms"
    )
    assert min(rtt_ms) >= 2.0  # never less than twice delay - jitter
    # Each way: median ~3.4 ms (order costs delay at 1 kHz, model test), so
    # ~6.8 ms, plus the proxy's and the echo's own hops; the top bound leaves
    # room for a VM whose host steals a third of its time (9.8 ms seen then).
    # The proxy's own figure below is the tight one.
    assert 6.0 <= statistics.median(rtt_ms) <= 12.0
    s = json.loads(summary.read_text())
    for d in ("up", "down"):
        stats = s["directions"][d]
        assert stats["dropped"] == stats["retransmitted"] == 0
        assert stats["bytes"] == 1000 * MSG
        assert 2.9e3 <= stats["added_delay_us"]["p50"] <= 4.0e3
        assert stats["release_error_us"]["p50"] < 200  # absolute deadlines


def test_udp_loss_is_counted_per_direction(udp_echo: Any, tmp_path: Path) -> None:
    summary = tmp_path / "proxy.json"
    args = ("--loss", "10%", "--seed", "3", "--summary", str(summary))
    with start_proxy(udp_echo.address, "udp", args) as (proc, address):
        _sent, received, order = _stream(address, "udp", 2000, 0.0005)
        assert _stop(proc) == 0
    s = json.loads(summary.read_text())
    up, down = s["directions"]["up"], s["directions"]["down"]
    assert up["forwarded"] + up["dropped"] == 2000
    assert down["forwarded"] == len(order) == len(received)
    assert down["forwarded"] + down["dropped"] == up["forwarded"]
    sigma = (2000 * 0.1 * 0.9) ** 0.5
    assert abs(up["dropped"] - 200) < 4 * sigma
    assert abs(len(received) - 2000 * 0.81) < 4 * (2000 * 0.81 * 0.19) ** 0.5
    assert order == sorted(order)  # no jitter: loss alone never reorders


def test_udp_jitter_reorders_datagrams(udp_echo: Any) -> None:
    args = ("--delay-ms", "2", "--jitter-ms", "2")
    with start_proxy(udp_echo.address, "udp", args) as (_proc, address):
        _sent, received, order = _stream(address, "udp", 500, 0.001)
    assert len(received) == 500
    inversions = sum(b < a for a, b in itertools.pairwise(order))
    assert inversions > 20


def test_stall_holds_a_direction_then_releases_it(
    tcp_echo: Any, tmp_path: Path
) -> None:
    summary = tmp_path / "proxy.json"
    args = ("--stall-ms", "up:200", "--stall-at-s", "up:0.8", "--summary", str(summary))
    with start_proxy(tcp_echo.address, "tcp", args) as (proc, address):
        sent, received, order = _stream(address, "tcp", 800, 0.002)  # 1.6 s
        assert _stop(proc) == 0
    assert order == list(range(800))
    rtt_ms = np.array([(received[i] - sent[i]) * 1e3 for i in range(800)])
    # The stall starts 0.8 s after the connection; a message slowed in the
    # first 0.4 s is the connection's start-up on a loaded machine (seen:
    # the first echo 546 ms late), not the stall under test.
    after_start_up = np.array(sent) - sent[0] >= 0.4
    rtt_ms = np.where(after_start_up, rtt_ms, 0.0)
    # The held messages: the run of slowed ones around the slowest. A message
    # slowed elsewhere is the host descheduling a vCPU for 20 ms or more (seen
    # in CI: ten messages held 0.45 s after the stall), not the proxy.
    slow = rtt_ms > 20
    first = last = int(np.argmax(rtt_ms))
    while first > 0 and slow[first - 1]:
        first -= 1
    while last < len(slow) - 1 and slow[last + 1]:
        last += 1
    held = np.zeros_like(slow)
    held[first : last + 1] = True
    print(  # noqa: T201
        f"\nstall: {held.sum()} held, longest {rtt_ms.max():.0f} ms, "
        f"{(slow & ~held).sum()} slowed elsewhere"
    )
    assert 150 <= rtt_ms.max() <= 260
    assert 70 <= held.sum() <= 110  # 200 ms of messages every 2 ms
    # Held ones leave together: their receive times are within a few ms.
    held_rx = [received[int(i)] for i in np.flatnonzero(held)]
    assert max(held_rx) - min(held_rx) < 0.01
    s = json.loads(summary.read_text())["directions"]
    assert s["up"]["stalls"] == 1 and s["down"]["stalls"] == 0
    assert s["up"]["before_faults"] == 0  # no start instant: faults from the start
    # The proxy counts what it read in its 200 ms window; the sender's send
    # times bound it. Beside a CPU hog this VM's vCPUs are stolen by the host
    # (steal ~9-17 %, docs/testing.md): the proxy then reads some messages
    # sent in the window only after it, so the bound is loose below.
    window_start = sent[int(np.flatnonzero(held)[0])]
    in_window = sum(window_start <= t < window_start + 0.2 for t in sent)
    stalled = s["up"]["stalled"]
    assert 0.7 * in_window <= stalled <= in_window + 3, (stalled, in_window)


def test_with_a_start_instant_the_faults_count_from_it(
    tcp_echo: Any, tmp_path: Path
) -> None:
    """``--start-at-ns``: nothing held before the instant, the stall timed from it."""
    summary = tmp_path / "proxy.json"
    # The instant 1.5 s after launch (the launcher's gate opens when every
    # process is ready); the stall 0.3 s after it, long after 0.3 s from ready.
    start_mono = time.monotonic() + 1.5
    start_ns = time.time_ns() + 1_500_000_000
    args = (
        *("--stall-ms", "up:200", "--stall-at-s", "up:0.3"),
        *("--start-at-ns", str(start_ns), "--summary", str(summary)),
    )
    with start_proxy(tcp_echo.address, "tcp", args) as (proc, address):
        count = max(0, round((start_mono + 0.9 - time.monotonic()) / 0.002))
        sent, received, order = _stream(address, "tcp", count, 0.002)
        assert _stop(proc) == 0
    assert order == list(range(count))
    assert sent[0] < start_mono, "the stream began after the instant"
    rtt_ms = np.array([(received[i] - sent[i]) * 1e3 for i in range(count)])
    # Stall window [0.3, 0.5) s after the instant: what is sent in its first
    # half waits 100-200 ms. A host stall of the VM can delay a message too
    # (seen: over 20 ms, beside CPU hogs), but rarely by 100 ms.
    held = np.flatnonzero(rtt_ms > 100)
    first_held_s = sent[int(held[0])] - start_mono
    print(f"\nfirst held {first_held_s:.3f} s after the instant")  # noqa: T201
    assert 0.28 <= first_held_s <= 0.33, first_held_s
    assert sent[int(held[-1])] - start_mono < 0.42
    s = json.loads(summary.read_text())["directions"]
    assert s["up"]["stalls"] == 1 and s["down"]["stalls"] == 0
    # What passed before the instant is counted, but is no delay sample; the
    # unfaulted direction samples everything (the proxy's own cost).
    up, down = s["up"], s["down"]
    assert up["before_faults"] >= 1
    assert up["added_delay_us"]["n"] == up["forwarded"] - up["before_faults"]
    assert down["before_faults"] == 0
    assert down["added_delay_us"]["n"] == down["forwarded"]


def _proxy_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "deploy.faultproxy", *args],
        capture_output=True,
        text=True,
        timeout=20,
        check=False,
    )


def test_refuses_remote_addresses_taken_ports_and_bad_settings() -> None:
    r = _proxy_cli("--listen", "10.1.2.3:5000", "--target", "127.0.0.1:30004")
    assert r.returncode == 1
    assert "not a loopback address" in r.stderr and "--allow-remote" in r.stderr
    r = _proxy_cli("--listen", "127.0.0.1:0", "--target", "192.0.2.1:30004")
    assert r.returncode == 1 and "not a loopback address" in r.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = _proxy_cli("--listen", f"127.0.0.1:{port}", "--target", "127.0.0.1:1")
    assert r.returncode == 1 and "taken" in r.stderr
    r = _proxy_cli(
        "--listen", "127.0.0.1:0", "--target", "127.0.0.1:1", "--loss", "1.5"
    )
    assert r.returncode == 2
    r = _proxy_cli("--help")
    assert r.returncode == 0 and "examples:" in r.stdout


# ------------------------------------------------------------ closed loop
def _loop(tmp_path: Path, transport: str, *proxy_args: str) -> dict[str, Any]:
    options = RunOptions(
        scenario="case2",
        transport=transport,
        out=str(tmp_path),
        plots=False,
        proxy_args=(*proxy_args, "--summary", str(tmp_path / "proxy_summary.json")),
    )
    summary: dict[str, Any] = launch(options)
    summary["proxy"] = json.loads((tmp_path / "proxy_summary.json").read_text())
    return summary


def _assert_safe_end(s: dict[str, Any]) -> None:
    assert s["controller_exit_code"] == 0, s.get("stopped_by")
    assert s["proxy_exit_code"] == 0
    assert s["contacts"] == 0
    assert s["min_clearance_m"] > 0.0
    assert s["robot_at_rest_at_exit"]


def _assert_within_limits(c: dict[str, np.ndarray[Any, Any]]) -> np.ndarray[Any, Any]:
    """Measured speeds and accelerations against the UR5e limits; returns qdd."""
    assert np.all(np.abs(c["qd"]) <= np.array(UR5E.qd_max) * (1 + 1e-9))
    dt = np.diff(c["t"])
    assert np.all(dt > 0)
    qdd = np.abs(np.diff(c["qd"], axis=0)) / dt[:, None]
    assert np.all(qdd <= np.array(UR5E.qdd_max) * (1 + 1e-6)), qdd.max()
    return qdd


def _cycles(tmp_path: Path) -> dict[str, np.ndarray[Any, Any]]:
    with np.load(tmp_path / "cycles.npz") as data:
        return {k: data[k] for k in data.files}


def test_loop_under_tcp_delay_and_jitter(tmp_path: Path, host: StealMeter) -> None:
    s = _loop(tmp_path, "tcp", "--delay-ms", "2", "--jitter-ms", "1")
    _assert_safe_end(s)
    assert s["goal_reached"], s["final_position_error_m"]
    lat = s["latency_us"]
    print(f"\nlatency p50 {lat['p50']:.0f} µs, p99 {lat['p99']:.0f} µs")  # noqa: T201
    # Twice 2 ms (+ the order-preserving jitter's share) on top of ~0.3-0.5 ms;
    # a host that takes the time can only add to it (seen in CI: 13.5 ms).
    assert lat["p50"] >= 4000
    if host.host_kept_time(s):
        assert lat["p50"] <= 7500
    assert s["lost_commands"] == 0 and s["reordered_commands"] == 0
    # A command computed from state k now arrives after tick k+1: late.
    assert s["late_commands"] >= 0.5 * s["commands_received"]
    for d in ("up", "down"):
        # Only what passed after the start instant: the set-up before it
        # (longer beside CPU hogs) passes untouched and is not sampled.
        direction = s["proxy"]["directions"][d]
        assert direction["before_faults"] >= 1
        assert 1900 <= direction["added_delay_us"]["p50"] <= 2800
    _assert_within_limits(_cycles(tmp_path))


def test_loop_under_udp_loss_counts_lost_commands(tmp_path: Path) -> None:
    # Loss from the first datagram: the controller sends each setup request
    # again until answered (controller/rtde_link.py, UDP_RETRY_S).
    s = _loop(tmp_path, "udp", "--loss", "0.1")
    _assert_safe_end(s)
    up = s["proxy"]["directions"]["up"]
    print(f"\ndropped {up['dropped']} commands, emulator lost {s['lost_commands']}")  # noqa: T201
    assert 0.07 <= up["dropped"] / (up["dropped"] + up["forwarded"]) <= 0.13
    # Every dropped command leaves a gap in cmd_seq, except a dropped last few.
    assert up["dropped"] - 5 <= s["lost_commands"] <= up["dropped"]
    assert s["reordered_commands"] == 0
    # The rest of what went up: the setup requests (V, v, O, I, S, some
    # sent again after a loss) and P.
    assert 0 <= up["forwarded"] - s["commands_received"] <= 20
    _assert_within_limits(_cycles(tmp_path))


def test_loop_command_stall_trips_the_watchdog_and_brakes(tmp_path: Path) -> None:
    # Commands only: the controller still gets every state, so cycles.npz
    # shows the robot braking. The launcher times the proxy's faults from the
    # start gate's instant, so the stall is at 2 s of scenario time, mid-path.
    s = _loop(tmp_path, "tcp", "--stall-ms", "up:300", "--stall-at-s", "up:2")
    _assert_safe_end(s)
    assert s["watchdog_trips"] >= 1
    up = s["proxy"]["directions"]["up"]
    assert up["stalls"] == 1 and up["stalled"] >= 100
    c = _cycles(tmp_path)
    qdd = _assert_within_limits(c)
    t, speed = c["t"], np.abs(c["qd"]).max(axis=1)
    at_rest = np.flatnonzero((speed < 1e-6) & (t > 0.5) & (t < 4.5))
    assert at_rest.size >= 50, "the stall did not bring the arm to rest mid-path"
    rest = int(at_rest[0])
    # The last fresh command before it: the reported latency stops changing.
    lat = c["latency_us"]
    fresh = np.flatnonzero(np.diff(lat[: rest + 1]) != 0)
    last_fresh = int(fresh[-1]) + 1
    braking = np.flatnonzero(np.diff(speed[last_fresh : rest + 1]) < -1e-9)
    brake_start = last_fresh + int(braking[0])
    print(  # noqa: T201
        f"\nstall at t {t[last_fresh]:.3f} s, speed {speed[last_fresh]:.3f} rad/s, "
        f"braking after {(t[brake_start] - t[last_fresh]) * 1e3:.0f} ms, at rest "
        f"after {(t[rest] - t[last_fresh]) * 1e3:.0f} ms"
    )
    assert speed[last_fresh] > 0.05, "the arm was moving when the stall began"
    watchdog_s = cc.DEFAULT_WATCHDOG_CYCLES * 0.002
    assert t[brake_start] - t[last_fresh] <= watchdog_s + 0.006
    # Braking at the watchdog's deceleration (10 rad/s²), not harder, from the
    # cycle it trips (the 6th without a fresh command); before that the last
    # command's own speedj ramp is in force (it may itself be slowing, at the
    # controller's acceleration, held to the limits above).
    tripped = int(np.searchsorted(t, t[last_fresh] + watchdog_s + 0.002))
    decel = qdd[max(brake_start, tripped) : rest - 1].max(axis=1)
    assert np.all(decel <= cc.DEFAULT_STOP_DECELERATION * (1 + 1e-6))
    assert np.median(decel) >= 0.9 * cc.DEFAULT_STOP_DECELERATION
    assert s["goal_reached"], s["final_position_error_m"]
