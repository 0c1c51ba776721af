"""SDU ur_rtde (the unchanged ``ur-rtde`` wheel) against the emulator process.

Every test starts ``python -m robot_emulator`` on its own 127.0.0.x address with
UR's fixed ports (ur_rtde cannot be told others) and drives it through the real
``rtde_receive``, ``rtde_control``, ``rtde_io`` and ``dashboard_client``
modules. Expected behaviour is docs/protocol.md, "What real clients expect"
and "Dashboard server". Input registers written by ``RTDEIOInterface`` cannot be read
back through ur_rtde (it has no getter for them), so a minimal RTDE reader
built from raw sockets and ``struct`` (``tests/interop/ur_clients.py``) reads
them as outputs (RTDE guide: input registers may be requested as outputs),
independently of the project's own codec.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pytest
import rtde_control

from tests.interop.ur_clients import RawRtdeReader

if TYPE_CHECKING:
    from tests.interop.ur_clients import Clients
    from tests.support.processes import EmulatorProcess

pytestmark = [pytest.mark.interop, pytest.mark.timeout(60)]

HOME_Q = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
"""The emulator's start configuration for the UR5e [rad]."""
E_SERIES_PERIOD_S = 0.002
CB3_PERIOD_S = 0.008
CB3_ARGS = ("--controller-version", "3.15.7.106331")
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
JOINT_MODE_RUNNING = 253
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
RUNTIME_PAUSED = 4
STATUS_POWER_ON = 1 << 0
STATUS_PROGRAM_RUNNING = 1 << 1
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOP = 1 << 2
WATCHDOG_SEEN_WITHIN_S = 0.05
"""How long after the watchdog trips this test may take to see it [s]: the
receive interface's 2 ms packages and a 1 ms poll, with room for a loaded
machine."""
JOINT_LIMIT_RAD = 2 * math.pi
"""UR5e joint range is +/-360 deg [rad]."""
FLAGS = rtde_control.RTDEControlInterface
UPPER_RANGE_FLAGS = int(FLAGS.FLAG_UPLOAD_SCRIPT) | int(
    FLAGS.FLAG_UPPER_RANGE_REGISTERS
)

Matrix = npt.NDArray[np.float64]

# UR5e standard DH parameters (UR's "DH parameters" article) [m, rad], for an
# independent forward-kinematics check of actual_TCP_pose.
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


# ------------------------------------------------------------------ helpers
def wait_until(predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    """Poll ``predicate`` every 2 ms until true or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)


def close(a: Sequence[float], b: Sequence[float], tol: float = 1e-9) -> bool:
    """Element-wise ``|a - b| <= tol``."""
    return len(a) == len(b) and all(
        abs(x - y) <= tol for x, y in zip(a, b, strict=True)
    )


def sample_timestamps(receive: Any, duration_s: float) -> tuple[list[float], float]:
    """Distinct ``getTimestamp()`` values seen in ``duration_s``, and wall time."""
    seen = [receive.getTimestamp()]
    start = time.monotonic()
    while time.monotonic() - start < duration_s:
        ts = receive.getTimestamp()
        if ts != seen[-1]:
            seen.append(ts)
        time.sleep(0.0005)
    return seen, time.monotonic() - start


def assert_timestamp_steps(
    timestamps: list[float], wall_s: float, period_s: float
) -> None:
    """Steps are positive whole multiples of ``period_s``, some exactly one."""
    steps = np.diff(timestamps)
    assert len(steps) > 10, timestamps
    assert np.all(steps > 0), steps
    cycles = steps / period_s
    assert np.allclose(cycles, np.round(cycles), atol=1e-6), steps
    assert np.isclose(steps.min(), period_s, atol=1e-9), steps
    rate = (timestamps[-1] - timestamps[0]) / wall_s
    assert 0.8 < rate < 1.1, (rate, timestamps[0], timestamps[-1], wall_s)


def stream(
    command: Callable[[], object], duration_s: float, period_s: float = 0.002
) -> None:
    """Call ``command`` every ``period_s`` for ``duration_s``, as a client would."""
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        assert command() is True
        time.sleep(period_s)


def dh_forward_kinematics(q: Sequence[float]) -> Matrix:
    """Base-to-flange transform of the UR5e, standard DH, (4, 4)."""
    t = np.eye(4)
    for theta, a, d, alpha in zip(q, DH_A, DH_D, DH_ALPHA, strict=True):
        ct, st, ca, sa = (
            math.cos(theta),
            math.sin(theta),
            math.cos(alpha),
            math.sin(alpha),
        )
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return np.asarray(t, dtype=np.float64)


def rotation_from_rotvec(rv: Sequence[float]) -> Matrix:
    """Rodrigues: rotation vector [rad] to a rotation matrix, (3, 3)."""
    r = np.asarray(rv, dtype=float)
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rotation = np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx
    return np.asarray(rotation, dtype=np.float64)


# -------------------------------------------------------- RTDEReceiveInterface
def test_receive_reports_the_idle_robot(clients: Clients) -> None:
    r = clients.receive()
    assert r.isConnected()
    assert close(r.getActualQ(), HOME_Q, 1e-12)
    assert close(r.getTargetQ(), HOME_Q, 1e-12)
    assert close(r.getActualQd(), [0.0] * 6)
    assert r.getTimestamp() > 40.0
    assert r.getRobotMode() == ROBOT_MODE_RUNNING
    assert r.getSafetyMode() == SAFETY_MODE_NORMAL
    assert list(r.getJointMode()) == [JOINT_MODE_RUNNING] * 6
    assert r.getRuntimeState() == RUNTIME_STOPPED
    assert r.getRobotStatus() == STATUS_POWER_ON
    assert r.getSafetyStatusBits() == SAFETY_BIT_NORMAL
    assert not r.isProtectiveStopped()
    assert not r.isEmergencyStopped()
    assert r.getSpeedScaling() == pytest.approx(1.0)
    assert r.getTargetSpeedFraction() == pytest.approx(1.0)
    # e-Series 5.11: payload fields are in the default recipe (version-gated);
    # the emulated arm carries no payload.
    assert r.getPayload() == 0.0
    assert list(r.getPayloadInertia()) == [0.0] * 6


def test_receive_tcp_pose_is_the_forward_kinematics_of_actual_q(
    clients: Clients,
) -> None:
    r = clients.receive()
    pose = r.getActualTCPPose()
    assert len(pose) == 6
    assert any(abs(x) > 1e-3 for x in pose[:3])
    expected = dh_forward_kinematics(r.getActualQ())
    # Module docstring of protocol/world/robots/ur5e.py: about (-0.492, -0.133, 0.488).
    assert np.allclose(pose[:3], expected[:3, 3], atol=1e-6), (pose, expected)
    assert np.allclose(rotation_from_rotvec(pose[3:]), expected[:3, :3], atol=1e-6)
    assert close(r.getTargetTCPPose(), pose, 1e-9)
    assert close(r.getActualTCPSpeed(), [0.0] * 6)


def test_receive_timestamps_advance_at_500_hz(clients: Clients) -> None:
    r = clients.receive()
    timestamps, wall_s = sample_timestamps(r, 0.5)
    assert_timestamp_steps(timestamps, wall_s, E_SERIES_PERIOD_S)


@pytest.mark.parametrize(("frequency", "period_s"), [(125.0, 0.008), (250.0, 0.004)])
def test_receive_frequency_argument_decimates_the_stream(
    clients: Clients, frequency: float, period_s: float
) -> None:
    r = clients.receive(frequency)
    timestamps, wall_s = sample_timestamps(r, 0.5)
    assert_timestamp_steps(timestamps, wall_s, period_s)


def test_receive_custom_variables_recipe(clients: Clients) -> None:
    r = clients.receive(-1.0, ["timestamp", "actual_q", "robot_mode", "runtime_state"])
    assert close(r.getActualQ(), HOME_Q, 1e-12)
    assert r.getRobotMode() == ROBOT_MODE_RUNNING
    assert r.getRuntimeState() == RUNTIME_STOPPED
    first = r.getTimestamp()
    assert first > 40.0
    assert wait_until(lambda: r.getTimestamp() > first + 0.01)
    with pytest.raises(RuntimeError, match="actual_qd"):
        r.getActualQd()  # not in the recipe: ur_rtde has no value for it


def test_receive_unknown_variable_is_refused_by_the_controller(
    clients: Clients,
) -> None:
    with pytest.raises(RuntimeError, match=r"not found by the controller.*no_such"):
        clients.receive(-1.0, ["timestamp", "no_such_variable"])


def test_receive_upper_range_registers(clients: Clients) -> None:
    r = clients.receive(-1.0, [], False, True)
    assert r.getOutputIntRegister(36) == 0
    assert r.getOutputIntRegister(43) == 0
    assert r.getOutputDoubleRegister(36) == 0.0
    assert r.getOutputDoubleRegister(43) == 0.0
    assert close(r.getActualQ(), HOME_Q, 1e-12)


def test_receive_disconnect_and_reconnect(clients: Clients) -> None:
    r = clients.receive()
    r.disconnect()
    assert not r.isConnected()
    assert r.reconnect()
    assert r.isConnected()
    first = r.getTimestamp()
    assert wait_until(lambda: r.getTimestamp() > first)


# -------------------------------------------------------- RTDEControlInterface
def test_control_uploads_its_script_and_runs(
    emulator: EmulatorProcess, clients: Clients
) -> None:
    r = clients.receive()
    c = clients.control()
    assert c.isConnected()
    assert c.isProgramRunning()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_PLAYING)
    assert r.getRobotStatus() == STATUS_POWER_ON | STATUS_PROGRAM_RUNNING
    emulator.wait_for_log(r"dashboard client connected")
    emulator.wait_for_log(r"script client connected")
    emulator.wait_for_log(r"program rtde_control started")


def test_control_speedj_moves_at_the_commanded_speed_and_speedstop_halts(
    clients: Clients,
) -> None:
    r = clients.receive()
    c = clients.control()
    qd = [0.2, 0.0, 0.0, 0.0, 0.0, 0.1]
    stream(lambda: c.speedJ(qd, 2.0, 0.002), 0.5)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert close(r.getTargetQd(), qd), r.getTargetQd()
    assert c.speedStop()
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 0.5), r.getActualQd()
    q = r.getActualQ()
    moved = [a - b for a, b in zip(q, HOME_Q, strict=True)]
    assert moved[0] > 0.05, moved
    # speedj ramps synchronously: joint 5 keeps half of joint 0's travel.
    assert moved[0] == pytest.approx(2.0 * moved[5], rel=1e-6), moved
    assert close(moved[1:5], [0.0] * 4, 1e-12), moved


def test_control_movej_reaches_its_target(clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    target = [
        h + d for h, d in zip(HOME_Q, (0.2, -0.1, 0.15, 0.1, -0.2, 0.3), strict=True)
    ]
    start = time.monotonic()
    assert c.moveJ(target, 2.0, 4.0)
    elapsed = time.monotonic() - start
    # Leading axis 0.3 rad at a = 4 rad/s^2: at least 2 sqrt(0.3 / 4) = 0.55 s.
    assert elapsed > 0.5, elapsed
    assert wait_until(lambda: close(r.getActualQ(), target, 1e-6), 0.5), r.getActualQ()
    assert close(r.getActualQd(), [0.0] * 6)


def test_control_async_movej_can_be_stopped_with_stopj(clients: Clients) -> None:
    # ur_rtde's examples/py/move_async_example.py, in short.
    r = clients.receive()
    c = clients.control()
    target = list(HOME_Q)
    target[0] += 0.2
    # 0.2 rad at 1.4 rad/s^2 never reaches 1.05 rad/s: 2 sqrt(0.2 / 1.4) s.
    move_s = 2.0 * math.sqrt(0.2 / 1.4)
    start = time.monotonic()
    assert c.moveJ(target, 1.05, 1.4, True)
    assert time.monotonic() - start < move_s  # returns before the move ends
    time.sleep(0.2)
    assert r.getActualQd()[0] > 0.05, r.getActualQd()
    c.stopJ(0.5)
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 1.0)
    q = r.getActualQ()
    assert HOME_Q[0] < q[0] < target[0] - 0.01, q  # stopped short of the target
    assert c.moveJ(list(HOME_Q), 1.05, 1.4)
    assert wait_until(lambda: close(r.getActualQ(), HOME_Q, 1e-6), 0.5)


def test_control_async_movej_reports_progress_while_running(
    clients: Clients,
) -> None:
    r = clients.receive()
    c = clients.control()
    target = list(HOME_Q)
    target[0] += 0.2
    assert c.moveJ(target, 1.05, 1.4, True)
    # As ur_rtde's examples/py/move_path_async_example.py waits for it.
    assert wait_until(
        lambda: c.getAsyncOperationProgressEx().isAsyncOperationRunning(), 0.5
    ), (c.getAsyncOperationProgress(), r.getActualQd())
    assert c.getAsyncOperationProgress() == 0  # running; moveJ reports no steps
    assert wait_until(
        lambda: not c.getAsyncOperationProgressEx().isAsyncOperationRunning(), 2.0
    )
    assert c.getAsyncOperationProgress() < 0
    assert wait_until(lambda: close(r.getActualQ(), target, 1e-6), 0.5)


def test_control_servoj_tracks_a_moving_target(clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    speed = 0.3  # of the target on joint 0 [rad/s]
    t0 = time.monotonic()
    target = list(HOME_Q)

    def servo() -> bool:
        target[0] = HOME_Q[0] + speed * (time.monotonic() - t0)
        return bool(c.servoJ(target, 0.5, 0.5, 0.002, 0.1, 300))

    stream(servo, 0.6)
    q = r.getActualQ()
    assert q[0] > HOME_Q[0] + 0.1, q
    assert abs(target[0] - q[0]) < 0.05, (target[0], q[0])
    assert r.getActualQd()[0] == pytest.approx(speed, rel=0.2)
    final = list(target)
    stream(lambda: c.servoJ(final, 0.5, 0.5, 0.002, 0.1, 300), 0.5)
    q = r.getActualQ()
    assert abs(final[0] - q[0]) < 1e-3, (final[0], q[0])
    assert close(q[1:], HOME_Q[1:], 1e-9), q
    assert c.servoStop()
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 0.5)


def test_control_watchdog_stops_the_program_when_not_kicked(
    emulator: EmulatorProcess, clients: Clients
) -> None:
    r = clients.receive()
    c = clients.control()
    frequency = 10.0  # [Hz]: 0.1 s without a kick stops the program
    assert c.setWatchdog(frequency)
    qd = [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]
    stream(lambda: c.speedJ(qd, 4.0, 0.002), 0.2)  # every command is a kick
    # kickWatchdog alone keeps the program (and the last speed) alive.
    stream(c.kickWatchdog, 0.3, 0.02)
    # The last kick: the emulator sees it no earlier than it is sent.
    last_kick = time.monotonic()
    assert c.kickWatchdog()
    assert c.isProgramRunning()
    assert close(r.getActualQd(), qd)
    samples: list[tuple[float, int, float]] = []
    while time.monotonic() - last_kick < 1.0:
        samples.append((time.monotonic(), r.getRuntimeState(), r.getActualQd()[0]))
        if samples[-1][1] == RUNTIME_STOPPED and samples[-1][2] == 0.0:
            break
        time.sleep(0.001)
    tripped = [t for t, state, _ in samples if state == RUNTIME_STOPPED]
    assert tripped, samples[-5:]
    delay = tripped[0] - last_kick
    # Never before a whole watchdog period without a kick; after it, within
    # a tick plus the time this poll takes to see the state [s].
    assert 1.0 / frequency <= delay < 1.0 / frequency + WATCHDOG_SEEN_WITHIN_S, delay
    # The arm decelerates to rest (speeds between full and zero are seen).
    assert any(0.0 < v < qd[0] - 1e-6 for _, _, v in samples), samples
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 0.5)
    assert wait_until(lambda: not c.isProgramRunning())
    assert c.speedJ(qd, 4.0, 0.002) is False  # the script is gone
    emulator.wait_for_log(r"RTDE watchdog")


def test_control_stop_script(emulator: EmulatorProcess, clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_PLAYING)
    c.stopScript()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_STOPPED)
    assert wait_until(lambda: not c.isProgramRunning())
    assert r.getRobotStatus() == STATUS_POWER_ON
    emulator.wait_for_log(r"program rtde_control stopped: stopScript")
    assert c.reuploadScript()
    assert wait_until(c.isProgramRunning)
    qd = [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]
    stream(lambda: c.speedJ(qd, 4.0, 0.002), 0.1)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert c.speedStop()


def test_control_disconnect_and_reconnect(clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    assert c.isConnected()
    c.disconnect()
    assert not c.isConnected()
    assert c.reconnect()
    assert c.isConnected()
    assert c.isProgramRunning()
    qd = [0.0, 0.0, 0.0, 0.0, 0.0, 0.2]
    stream(lambda: c.speedJ(qd, 4.0, 0.002), 0.2)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert c.speedStop()


def test_control_upper_range_registers(clients: Clients) -> None:
    r = clients.receive(-1.0, [], False, True)
    c = clients.control(-1.0, UPPER_RANGE_FLAGS)
    assert c.isProgramRunning()
    names = ["output_int_register_24", "output_int_register_0"]
    with RawRtdeReader(clients.host, names) as reader:
        # The script acknowledges on register 0 + 24 and leaves 0 alone.
        reader.wait_for({"output_int_register_24": 1, "output_int_register_0": 0})
    qd = [0.0, 0.0, 0.0, 0.0, 0.15, 0.0]
    stream(lambda: c.speedJ(qd, 4.0, 0.002), 0.2)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert c.speedStop()
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 0.5)


def test_second_control_interface_is_refused_while_the_first_is_connected(
    emulator: EmulatorProcess, clients: Clients
) -> None:
    r = clients.receive()
    first = clients.control()
    with pytest.raises(RuntimeError, match="already in use"):
        clients.control()
    emulator.wait_for_log(r"input recipe refused: input_int_register_0=IN_USE")
    # The first one is unaffected.
    assert first.isConnected()
    assert first.isProgramRunning()
    qd = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    stream(lambda: first.speedJ(qd, 4.0, 0.002), 0.15)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert first.speedStop()
    first.disconnect()
    # Its inputs are released: a new one takes over (and restarts the script).
    second = clients.control()
    assert second.isConnected()
    assert second.isProgramRunning()
    stream(lambda: second.speedJ(qd, 4.0, 0.002), 0.15)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert second.speedStop()


def test_control_protective_stop_at_a_joint_limit_and_recovery(
    clients: Clients,
) -> None:
    r = clients.receive()
    c = clients.control()
    d = clients.dashboard()
    qd = [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]  # elbow from pi/2 towards +2 pi
    deadline = time.monotonic() + 3.0
    while not r.isProtectiveStopped() and time.monotonic() < deadline:
        c.speedJ(qd, 40.0, 0.002)
        time.sleep(0.002)
    assert r.isProtectiveStopped()
    assert r.getSafetyMode() == SAFETY_MODE_PROTECTIVE_STOP
    assert r.getSafetyStatusBits() & SAFETY_BIT_PROTECTIVE_STOP
    assert d.safetymode() == "Safetymode: PROTECTIVE_STOP"
    assert d.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6, 1e-6), 1.0)
    assert r.getActualQ()[2] <= JOINT_LIMIT_RAD
    assert c.speedJ(qd, 40.0, 0.002) is False  # refused while stopped
    d.unlockProtectiveStop()  # ur_rtde insists on "Protective stop releasing"
    assert wait_until(lambda: r.getSafetyMode() == SAFETY_MODE_NORMAL)
    assert not r.isProtectiveStopped()
    if r.getRuntimeState() != RUNTIME_PLAYING:
        d.play()  # resume the paused program
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_PLAYING)
    # The control interface reads its own stream: wait until it sees the
    # script running too (CI saw speedJ refused 80 ms after the release).
    assert wait_until(c.isProgramRunning)
    back = [0.0, 0.0, -0.5, 0.0, 0.0, 0.0]
    stream(lambda: c.speedJ(back, 4.0, 0.002), 0.2)
    assert close(r.getActualQd(), back), r.getActualQd()
    assert c.speedStop()


# ------------------------------------------------------------- RTDEIOInterface
def test_io_digital_outputs(clients: Clients) -> None:
    r = clients.receive()
    io = clients.io()
    expected = 0
    steps = [
        (io.setStandardDigitalOut, 0, True, 0),
        (io.setStandardDigitalOut, 7, True, 7),
        (io.setConfigurableDigitalOut, 2, True, 10),
        (io.setToolDigitalOut, 1, True, 17),
        (io.setStandardDigitalOut, 0, False, 0),
        (io.setConfigurableDigitalOut, 2, False, 10),
    ]

    def bits_are(value: int) -> Callable[[], bool]:
        return lambda: bool(r.getActualDigitalOutputBits() == value)

    for setter, index, state, bit in steps:
        assert setter(index, state)
        expected = expected | (1 << bit) if state else expected & ~(1 << bit)
        assert wait_until(bits_are(expected)), (
            setter,
            index,
            bin(r.getActualDigitalOutputBits()),
        )
        assert r.getDigitalOutState(bit) is state


def test_io_speed_slider(clients: Clients) -> None:
    r = clients.receive()
    io = clients.io()
    assert io.setSpeedSlider(0.5)
    assert wait_until(lambda: r.getTargetSpeedFraction() == pytest.approx(0.5))
    assert io.setSpeedSlider(1.0)
    assert wait_until(lambda: r.getTargetSpeedFraction() == pytest.approx(1.0))


def test_io_analog_outputs(clients: Clients) -> None:
    r = clients.receive()
    io = clients.io()
    assert io.setAnalogOutputVoltage(0, 0.25)
    assert wait_until(lambda: r.getStandardAnalogOutput0() == pytest.approx(0.25))
    assert r.getStandardAnalogOutput1() == 0.0
    assert io.setAnalogOutputCurrent(1, 0.75)
    assert wait_until(lambda: r.getStandardAnalogOutput1() == pytest.approx(0.75))
    assert r.getStandardAnalogOutput0() == pytest.approx(0.25)


def test_io_coexists_with_control_and_refuses_a_second_io(
    emulator: EmulatorProcess, clients: Clients
) -> None:
    r = clients.receive()
    io = clients.io()
    c = clients.control()  # registers 0..17 and 18..23 do not overlap
    assert c.isProgramRunning()
    assert io.setStandardDigitalOut(1, True)
    assert wait_until(lambda: r.getDigitalOutState(1))
    with pytest.raises(RuntimeError, match="already in use"):
        clients.io()
    emulator.wait_for_log(r"input recipe refused: input_int_register_23=IN_USE")
    io.disconnect()
    assert not io.isConnected()
    again = clients.io()  # the inputs were released
    assert again.setSpeedSlider(0.3)
    assert wait_until(lambda: r.getTargetSpeedFraction() == pytest.approx(0.3))
    assert r.getDigitalOutState(1)  # outputs keep their last value


@pytest.mark.parametrize("upper", [False, True], ids=["lower", "upper"])
def test_io_input_registers_read_back_as_outputs(clients: Clients, upper: bool) -> None:
    offset = 24 if upper else 0
    io = clients.io(False, upper)
    ints = {18 + offset: 1234, 22 + offset: -5}
    doubles = {20 + offset: 2.5, 21 + offset: -0.125}
    for index, value in ints.items():
        assert io.setInputIntRegister(index, value)
    for index, fvalue in doubles.items():
        assert io.setInputDoubleRegister(index, fvalue)
    expected: dict[str, Any] = {f"input_int_register_{i}": v for i, v in ints.items()}
    expected |= {f"input_double_register_{i}": v for i, v in doubles.items()}
    with RawRtdeReader(clients.host, list(expected)) as reader:
        assert reader.types == ["INT32"] * 2 + ["DOUBLE"] * 2
        reader.wait_for(expected)


# ----------------------------------------------------------- DashboardClient
def test_dashboard_queries(clients: Clients) -> None:
    d = clients.dashboard()
    assert d.isConnected()
    assert d.polyscopeVersion() == "5.11.1.108318"
    serial = d.getSerialNumber()
    assert serial.isdigit(), serial
    assert serial.startswith("20")
    assert d.getRobotModel() == "UR5e"
    assert d.robotmode() == "Robotmode: RUNNING"
    assert d.safetymode() == "Safetymode: NORMAL"
    assert d.safetystatus() == "Safetystatus: NORMAL"
    assert d.isInRemoteControl() is True
    assert d.programState().startswith("STOPPED")
    assert d.running() is False
    assert isinstance(d.isProgramSaved(), bool)
    assert isinstance(d.getLoadedProgram(), str)
    d.send("robotmode\n")
    assert d.receive() == "Robotmode: RUNNING"


def test_dashboard_power_and_brakes(clients: Clients) -> None:
    r = clients.receive()
    d = clients.dashboard()
    d.powerOff()
    assert d.robotmode() == "Robotmode: POWER_OFF"
    assert wait_until(lambda: r.getRobotMode() == ROBOT_MODE_POWER_OFF)
    assert r.getRobotStatus() & STATUS_POWER_ON == 0
    d.powerOn()
    assert wait_until(
        lambda: d.robotmode() in ("Robotmode: IDLE", "Robotmode: RUNNING")
    )
    assert wait_until(lambda: r.getRobotMode() in (ROBOT_MODE_IDLE, ROBOT_MODE_RUNNING))
    assert r.getRobotStatus() & STATUS_POWER_ON
    d.brakeRelease()
    assert wait_until(lambda: d.robotmode() == "Robotmode: RUNNING")
    assert wait_until(lambda: r.getRobotMode() == ROBOT_MODE_RUNNING)
    d.restartSafety()  # ends in POWER_OFF, as on a real controller
    assert wait_until(lambda: r.getRobotMode() == ROBOT_MODE_POWER_OFF)
    d.brakeRelease()
    assert wait_until(lambda: r.getRobotMode() == ROBOT_MODE_RUNNING)


def test_dashboard_pause_play_stop_the_rtde_control_program(clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    d = clients.dashboard()
    assert d.programState().startswith("PLAYING")
    assert d.running() is True
    d.pause()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_PAUSED)
    assert d.programState().startswith("PAUSED")
    d.play()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_PLAYING)
    assert d.programState().startswith("PLAYING")
    d.stop()
    assert wait_until(lambda: r.getRuntimeState() == RUNTIME_STOPPED)
    assert d.programState().startswith("STOPPED")
    assert d.running() is False
    assert wait_until(lambda: not c.isProgramRunning())


def test_dashboard_popups_log_and_errors(
    emulator: EmulatorProcess, clients: Clients
) -> None:
    d = clients.dashboard()
    d.popup("interop popup")
    d.closePopup()
    d.closeSafetyPopup()
    d.addToLog("interop log line")
    d.unlockProtectiveStop()
    emulator.wait_for_log(r"dashboard popup: interop popup")
    emulator.wait_for_log(r"addToLog: interop log line")
    with pytest.raises(RuntimeError):
        d.loadURP("no_such_program.urp")
    with pytest.raises(RuntimeError):
        d.play()  # nothing to play
    assert d.robotmode() == "Robotmode: RUNNING"  # still in step after errors


def test_dashboard_quit_closes_and_connect_reopens(clients: Clients) -> None:
    d = clients.dashboard()
    d.quit()  # the server answers "Disconnected" and closes
    with pytest.raises(RuntimeError):
        d.robotmode()
    d.disconnect()
    d.connect()
    assert d.isConnected()
    assert d.robotmode() == "Robotmode: RUNNING"


# -------------------------------------------------------------------- CB3
@pytest.mark.parametrize("emulator", [CB3_ARGS], indirect=True, ids=["cb3"])
def test_cb3_receive_streams_at_125_hz(clients: Clients) -> None:
    r = clients.receive()
    assert close(r.getActualQ(), HOME_Q, 1e-12)
    assert r.getRobotMode() == ROBOT_MODE_RUNNING
    assert list(r.getPayloadInertia()) == [0.0] * 6  # 3.15 has payload_inertia
    timestamps, wall_s = sample_timestamps(r, 0.5)
    assert_timestamp_steps(timestamps, wall_s, CB3_PERIOD_S)


@pytest.mark.parametrize("emulator", [CB3_ARGS], indirect=True, ids=["cb3"])
def test_cb3_control_speedj(clients: Clients) -> None:
    r = clients.receive()
    c = clients.control()
    assert c.isProgramRunning()
    assert clients.dashboard().polyscopeVersion() == "3.15.7.106331"
    qd = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    stream(lambda: c.speedJ(qd, 4.0, CB3_PERIOD_S), 0.3, CB3_PERIOD_S)
    assert close(r.getActualQd(), qd), r.getActualQd()
    assert c.speedStop()
    assert wait_until(lambda: close(r.getActualQd(), [0.0] * 6), 0.5)
