"""assess: every robot state that does not follow commands is named, with a remedy."""

from __future__ import annotations

import pytest

from controller.supervision import REMEDIES, Halt, Supervisor, assess, condition_of
from protocol.rtde import command_channel as cc
from protocol.rtde.robot_status import RobotMode, RuntimeState, SafetyMode

RUNNING = RobotMode.RUNNING
PLAYING = RuntimeState.PLAYING
ACTIVE = cc.ProgramStatus.ACTIVE


def test_a_running_arm_playing_the_program_is_commandable() -> None:
    assert assess(RUNNING, SafetyMode.NORMAL, PLAYING, ACTIVE) is None
    assert assess(RUNNING, SafetyMode.NORMAL, PLAYING) is None
    # Reduced mode lowers the arm's own limits; it still follows commands.
    assert assess(RUNNING, SafetyMode.REDUCED, PLAYING, ACTIVE) is None


@pytest.mark.parametrize(
    ("safety", "halt"),
    [
        (SafetyMode.PROTECTIVE_STOP, Halt.PROTECTIVE_STOP),
        (SafetyMode.SAFEGUARD_STOP, Halt.SAFEGUARD_STOP),
        (SafetyMode.AUTOMATIC_MODE_SAFEGUARD_STOP, Halt.SAFEGUARD_STOP),
        (SafetyMode.SAFETY_API_SAFEGUARD_STOP, Halt.SAFEGUARD_STOP),
        (SafetyMode.SYSTEM_EMERGENCY_STOP, Halt.EMERGENCY_STOP),
        (SafetyMode.ROBOT_EMERGENCY_STOP, Halt.EMERGENCY_STOP),
        (SafetyMode.PROFISAFE_EMERGENCY_STOP, Halt.EMERGENCY_STOP),
        (SafetyMode.RECOVERY, Halt.RECOVERY),
        (SafetyMode.VIOLATION, Halt.SAFETY_FAULT),
        (SafetyMode.FAULT, Halt.SAFETY_FAULT),
        (SafetyMode.VALIDATE_JOINT_ID, Halt.SAFETY_FAULT),
        (SafetyMode.TP_THREE_POSITION_ENABLING_STOP, Halt.ENABLING_STOP),
        (99, Halt.SAFETY_FAULT),  # a value this module does not know
    ],
)
def test_a_safety_stop_is_named_whatever_the_program_does(
    safety: int, halt: Halt
) -> None:
    # PolyScope pauses the program on most stops; the safety mode is the cause.
    for runtime in (PLAYING, RuntimeState.PAUSED):
        condition = assess(RUNNING, safety, runtime, ACTIVE)
        assert condition is not None and condition.halt is halt


def test_safety_comes_before_power_and_power_before_the_program() -> None:
    e_stop = assess(
        RobotMode.POWER_OFF, SafetyMode.ROBOT_EMERGENCY_STOP, RuntimeState.STOPPED
    )
    assert e_stop is not None and e_stop.halt is Halt.EMERGENCY_STOP
    off = assess(RobotMode.POWER_OFF, SafetyMode.NORMAL, RuntimeState.STOPPED)
    assert off is not None and off.halt is Halt.NOT_RUNNING


@pytest.mark.parametrize(
    "mode", [RobotMode.POWER_OFF, RobotMode.IDLE, RobotMode.BOOTING, -1, 42]
)
def test_an_arm_not_powered_with_brakes_released_is_not_running(mode: int) -> None:
    condition = assess(mode, SafetyMode.NORMAL, PLAYING, ACTIVE)
    assert condition is not None and condition.halt is Halt.NOT_RUNNING
    assert "`power on` then `brake release`" in condition.remedy


@pytest.mark.parametrize(
    ("runtime", "halt"),
    [
        (RuntimeState.STOPPED, Halt.PROGRAM_STOPPED),
        (RuntimeState.STOPPING, Halt.PROGRAM_STOPPED),
        (RuntimeState.PAUSED, Halt.PROGRAM_PAUSED),
        (RuntimeState.PAUSING, Halt.PROGRAM_PAUSED),
        (RuntimeState.RESUMING, Halt.PROGRAM_PAUSED),
        (7, Halt.PROGRAM_STOPPED),
    ],
)
def test_a_program_not_playing_is_named(runtime: int, halt: Halt) -> None:
    condition = assess(RUNNING, SafetyMode.NORMAL, runtime, ACTIVE)
    assert condition is not None and condition.halt is halt


def test_another_program_playing_is_a_replaced_program() -> None:
    condition = assess(
        RUNNING, SafetyMode.NORMAL, PLAYING, cc.ProgramStatus.NOT_RUNNING
    )
    assert condition is not None and condition.halt is Halt.PROGRAM_REPLACED
    # The program's own stops (watchdog, refusal) are still our program.
    for status in (cc.ProgramStatus.WATCHDOG_STOPPED, cc.ProgramStatus.REJECTED):
        assert assess(RUNNING, SafetyMode.NORMAL, PLAYING, status) is None


def test_the_words_name_the_modes_and_the_remedy() -> None:
    condition = assess(RUNNING, SafetyMode.PROTECTIVE_STOP, RuntimeState.PAUSED, ACTIVE)
    assert condition is not None
    text = condition.describe()
    assert text.startswith("protective stop (safety mode PROTECTIVE_STOP, ")
    assert "robot mode RUNNING, program PAUSED" in text
    assert "`unlock protective stop`" in text
    assert condition.as_dict() == {
        "halt": "protective stop",
        "robot_mode": "RUNNING",
        "safety_mode": "PROTECTIVE_STOP",
        "runtime_state": "PAUSED",
        "remedy": REMEDIES[Halt.PROTECTIVE_STOP],
    }
    unknown = assess(RUNNING, 99, PLAYING)
    assert unknown is not None and "safety mode 99 (unknown)" in unknown.detail


def test_every_halt_has_a_remedy() -> None:
    assert set(REMEDIES) == set(Halt)
    assert all(len(text) > 20 for text in REMEDIES.values())


def test_condition_of_reads_a_state_package() -> None:
    values: dict[str, object] = {
        "robot_mode": int(RUNNING),
        "safety_mode": int(SafetyMode.NORMAL),
        "runtime_state": int(RuntimeState.STOPPED),
        cc.PROGRAM_STATUS_REGISTER: int(cc.ProgramStatus.NOT_RUNNING),
    }
    condition = condition_of(values)
    assert condition is not None and condition.halt is Halt.PROGRAM_STOPPED
    values["runtime_state"] = int(PLAYING)
    replaced = condition_of(values)
    assert replaced is not None and replaced.halt is Halt.PROGRAM_REPLACED
    del values[cc.PROGRAM_STATUS_REGISTER]
    assert condition_of(values) is None
    with pytest.raises(TypeError, match="INT32"):
        condition_of({**values, "robot_mode": 7.0})


def _state(seq: int, runtime: int = PLAYING) -> dict[str, object]:
    return {
        "robot_mode": int(RUNNING),
        "safety_mode": int(SafetyMode.NORMAL),
        "runtime_state": int(runtime),
        cc.STATE_SEQ_REGISTER: seq,
        cc.PROGRAM_STATUS_REGISTER: int(ACTIVE),
    }


def test_a_frozen_heartbeat_while_a_program_plays_is_a_replaced_program() -> None:
    supervisor = Supervisor(frozen_after=3)
    assert all(supervisor.check(_state(seq)) is None for seq in range(100))
    # Another program plays; our last outputs stay in the registers.
    assert [supervisor.check(_state(99)) for _ in range(2)] == [None, None]
    replaced = supervisor.check(_state(99))
    assert replaced is not None and replaced.halt is Halt.PROGRAM_REPLACED
    assert supervisor.check(_state(100)) is None  # it beats again


def test_the_heartbeat_counts_only_while_nothing_else_is_wrong() -> None:
    supervisor = Supervisor(frozen_after=3)
    supervisor.check(_state(5))
    supervisor.check(_state(5))
    paused = supervisor.check(_state(5, RuntimeState.PAUSED))
    assert paused is not None and paused.halt is Halt.PROGRAM_PAUSED
    # A paused program does not beat: that was no replacement, and the count
    # starts again.
    assert [supervisor.check(_state(5)) for _ in range(3)] == [None] * 3
    with pytest.raises(ValueError, match="frozen_after"):
        Supervisor(frozen_after=0)
