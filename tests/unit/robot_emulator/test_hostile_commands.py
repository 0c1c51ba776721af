"""The swerve program under hostile commands: nothing unsafe reaches the arm.

Whatever lands in the command registers (NaN, infinities, speeds and
accelerations over the limits, unknown modes, repeated or wrapped sequence
numbers, silence), the arm's speed and per-cycle speed change stay within the
UR5e's limits, and each fresh command is refused exactly when the documented
rule says so (tests/support/hostile_robot.py has the checks).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.rtde import command_channel as cc
from protocol.world.robots import UR5E
from tests.support.hostile_robot import Command, SwerveBench

HOSTILE = settings(
    max_examples=60,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
pytestmark = pytest.mark.timeout(60)

INT32 = st.integers(-(2**31), 2**31 - 1)
speed = st.one_of(
    st.floats(-1.2 * math.pi, 1.2 * math.pi), st.floats(), st.sampled_from([math.pi])
)
accel = st.one_of(st.floats(-1.0, 45.0), st.floats(), st.sampled_from([40.0, 0.0]))
commands = st.builds(
    Command,
    cmd_seq=st.one_of(st.integers(0, 6), INT32),
    state_seq=INT32,
    mode=st.one_of(st.sampled_from([0, 1]), INT32),
    qd=st.tuples(*[speed] * 6),
    accel=accel,
)


@HOSTILE
@given(st.lists(st.one_of(st.none(), commands), max_size=40))
def test_no_command_sequence_breaks_the_limits(steps: list[Command | None]) -> None:
    bench = SwerveBench()
    for command in steps:
        bench.step(command)


@pytest.mark.parametrize(
    ("qd", "acc", "mode"),
    [
        ((math.nan, 0, 0, 0, 0, 0), 2.0, 1),
        ((0, 0, math.inf, 0, 0, 0), 2.0, 1),
        ((0, 0, 0, 0, 0, -math.inf), 2.0, 1),
        ((0.5, 0, 0, 0, 0, 0), math.nan, 1),
        ((math.pi * 1.01, 0, 0, 0, 0, 0), 2.0, 1),
        ((0.5, 0, 0, 0, 0, 0), 40.5, 1),
        ((0.5, 0, 0, 0, 0, 0), -1.0, 1),
        ((0.5, 0, 0, 0, 0, 0), 2.0, 2),
        ((0.5, 0, 0, 0, 0, 0), 2.0, -1),
        ((math.nan, 0, 0, 0, 0, 0), 2.0, 0),  # STOP with garbage is refused too
    ],
)
def test_a_refused_command_decelerates_and_is_counted(
    qd: tuple[float, ...], acc: float, mode: int
) -> None:
    bench = SwerveBench()
    for seq in range(1, 200):  # cruise at 0.5 rad/s on two joints
        bench.step(Command(seq, 0, 1, (0.5, -0.5, 0, 0, 0, 0), 4.0))
    assert bench.robot.arm.qd[0] == pytest.approx(0.5)
    bench.step(Command(1000, 0, mode, qd, acc))
    assert bench.robot.latency.rejected_commands == 1
    values = bench.robot.values
    assert values[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.REJECTED
    assert values[cc.REJECTED_COMMANDS_REGISTER] == 1
    assert values[cc.APPLIED_CMD_SEQ_REGISTER] == 199, "a refused one is not in force"
    speeds = [float(np.max(np.abs(bench.robot.arm.qd)))]
    for _ in range(40):  # 80 ms: 0.5 rad/s at 10 rad/s^2 takes 50 ms
        bench.step(None)
        speeds.append(float(np.max(np.abs(bench.robot.arm.qd))))
    assert all(b <= a for a, b in itertools.pairwise(speeds))
    assert speeds[-1] == 0.0
    # the next valid fresh command resumes
    bench.step(Command(1001, 0, 1, (0.1, 0, 0, 0, 0, 0), 4.0))
    assert values[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE


def test_limits_are_inclusive() -> None:
    """Exactly the speed limit and exactly the acceleration limit are valid."""
    bench = SwerveBench()
    top = (UR5E.qd_max[0], -UR5E.qd_max[1], 0, 0, 0, 0)
    for seq in range(1, 100):
        bench.step(Command(seq, 0, 1, top, max(UR5E.qdd_max)))
    assert bench.robot.latency.rejected_commands == 0
    assert bench.robot.arm.qd[0] == pytest.approx(UR5E.qd_max[0])
