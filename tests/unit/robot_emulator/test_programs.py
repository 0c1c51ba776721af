"""Unit tests for robot_emulator.programs and the shipped swerve_control.script."""

from __future__ import annotations

import math
import re

import pytest

from protocol.rtde import command_channel as cc
from protocol.world.robots import UR5E
from robot_emulator.programs import (
    is_complete_program,
    load_swerve_program,
    parse_program_name,
    parse_register_offset,
)

# A synthetic text shaped like ur_rtde 1.6.5's upload (docs/protocol.md,
# "ur-rtde: control interface"): the offsets are injected as digits after the
# marker comments.
UR_RTDE_LIKE = (
    "def rtde_control():\n"
    "    global reg_offset_float = # float register offset\n"
    "{offset}    global reg_offset_int = # int register offset\n"
    "{offset}    global force_mode_type = 2\n"
    "    def signal_ready():\n"
    "        write_output_integer_register(0 + reg_offset_int, 1)\n"
    "    end\n"
    "    thread speed_thread():\n"
    "        while (True):\n"
    "            speedj(speed_target, speed_acceleration, speed_time)\n"
    "        end\n"
    "    end\n"
    "    while True:\n"
    "        cmd = read_input_integer_register(0 + reg_offset_int)\n"
    "        if cmd == 9:\n"
    "            signal_ready()\n"
    "        elif cmd == 0:\n"
    "            executing = False\n"
    "        else:\n"
    '            textmsg("unknown command, end of story")\n'
    "        end\n"
    "        sync()\n"
    "    end\n"
    "end\n"
)


# ------------------------------------------------------------ parse_program_name
@pytest.mark.parametrize(
    ("script", "name"),
    [
        ("def swerve_control():\nend\n", "swerve_control"),
        ("def  rtde_control ( ) :\n  sync()\nend\n", "rtde_control"),
        ("# header\n# def commented_out():\n\ndef real():\nend\n", "real"),
        ('textmsg("def fake():")\ndef real():\nend\n', "real"),
        # A top-level function with parameters is not a program.
        ("def helper(x):\n  return x\nend\ndef prog():\nend\n", "prog"),
        ("def outer():\n  def inner():\n  end\nend\n", "outer"),
        ("sync()\n", None),
        ("", None),
        ("def partial", None),
        ("def partial_name", None),
    ],
)
def test_parse_program_name(script: str, name: str | None) -> None:
    assert parse_program_name(script) == name


def test_parse_program_name_of_ur_rtde_like_text() -> None:
    assert parse_program_name(UR_RTDE_LIKE.format(offset=0)) == "rtde_control"


def test_nested_def_is_not_top_level() -> None:
    # The first def at depth 0 is the program; an inner def never wins.
    script = "if True:\n  def inner():\n  end\nend\ndef outer():\nend\n"
    assert parse_program_name(script) == "outer"


# ------------------------------------------------------------ parse_register_offset
@pytest.mark.parametrize("offset", [0, 24])
def test_parse_register_offset(offset: int) -> None:
    assert parse_register_offset(UR_RTDE_LIKE.format(offset=offset)) == offset


def test_parse_register_offset_exact_wire_shape() -> None:
    text = (
        "global reg_offset_float = # float register offset\n"
        "24    global reg_offset_int = # int register offset\n"
        "24    global force_mode_type = 2\n"
    )
    assert parse_register_offset(text) == 24


def test_parse_register_offset_crlf() -> None:
    assert parse_register_offset("x = # int register offset\r\n24\r\n") == 24


@pytest.mark.parametrize(
    "text",
    [
        "",
        "def swerve_control():\nend\n",
        "global reg_offset_int = # int register offset\n",
        "global reg_offset_int = # int register offset\n    x\n",
        # Only the float marker present.
        "global reg_offset_float = # float register offset\n0\n",
    ],
)
def test_parse_register_offset_missing(text: str) -> None:
    assert parse_register_offset(text) is None


# ------------------------------------------------------------ is_complete_program
def test_complete_ur_rtde_like() -> None:
    text = UR_RTDE_LIKE.format(offset=0)
    assert is_complete_program(text)


def test_every_strict_prefix_is_incomplete() -> None:
    text = UR_RTDE_LIKE.format(offset=24)
    for cut in range(len(text)):
        assert not is_complete_program(text[:cut]), repr(text[:cut][-40:])
    assert is_complete_program(text)


@pytest.mark.parametrize(
    "text",
    [
        "def f():\nend\n",
        "def f():\n  sync()\nend\n",
        "def f():\n  if a:\n    x = 1\n  elif b:\n    x = 2\n  else:\n    x = 3\n"
        "  end\nend\n",
        "def f():\n  while True:\n    if x:\n      sync()\n    end\n  end\nend\n",
        "def f():\n  thread t():\n    sync()\n  end\n  h = run t()\n  join h\nend\n",
        "def f():\n  for i in range(3):\n    sync()\n  end\nend\n",
        "def f():\n  def g():\n    return 1\n  end\nend\n",
        "sec f():\n  set_digital_out(0, True)\nend\n",
        # A comment mentioning end, and strings holding end or a '#'.
        "def f():\n  # the end is near\n  textmsg(\"end\")\n  y = 'end'\nend\n",
        'def f():\n  textmsg("# not a comment")\nend\n',
        # Trailing text after the closing end does not matter.
        "def f():\nend\nf()\n",
        "def f():\n  x = 1\nend # done\n",
        "def f():\r\n  sync()\r\nend\r\n",
        # Words that merely contain keywords.
        "def f():\n  endpoint = 1\n  ifx = 2\n  defined = endpoint + ifx\nend\n",
    ],
)
def test_complete_programs(text: str) -> None:
    assert is_complete_program(text)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "def f():\n",
        "def f():\n  sync()\n",
        # No newline after the final end yet: "end" might become "endpoint".
        "def f():\nend",
        "def f():\n  if a:\n    x = 1\n  end\n",
        "def f():\n  if a:\n    x = 1\n  elif b:\n    x = 2\n  end\n",
        "def f():\n  while True:\n    sync()\n  end\n",
        "def f():\n  # end\n",
        'def f():\n  textmsg("end")\n',
        "def f():\n  s = 'end end end'\n",
        '  textmsg("a # b")\ndef f():\n',
        "def f():\n  endpoint = 1\n",
        # A top-level statement block closing is not a program.
        "if x:\n  y = 1\nend\n",
        # A stray end before any program.
        "end\n",
        # An unterminated string ends at its newline, then the def is open.
        'def f():\n  textmsg("oops\n  sync()\n',
    ],
)
def test_incomplete_programs(text: str) -> None:
    assert not is_complete_program(text)


def test_unterminated_string_does_not_swallow_the_rest() -> None:
    assert is_complete_program('def f():\n  textmsg("oops\nend\n')


# ------------------------------------------------------------ swerve_control.script
def _code(script: str) -> str:
    """The script without comments (it has no '#' inside strings)."""
    return "\n".join(line.split("#", 1)[0] for line in script.splitlines())


def _index(register: str) -> int:
    return int(register.rsplit("_", 1)[1])


def _calls(code: str, function: str) -> list[int]:
    return [int(m) for m in re.findall(rf"\b{function}\(\s*(\d+)\s*[,)]", code)]


@pytest.fixture(scope="module")
def script() -> str:
    return load_swerve_program()


def test_shipped_script_shape(script: str) -> None:
    assert script.startswith("def swerve_control():\n")
    assert script.rstrip().endswith("end")
    assert script.endswith("\n")
    assert "\r" not in script
    assert "\t" not in script


def test_shipped_script_is_complete_and_named(script: str) -> None:
    assert is_complete_program(script)
    assert parse_program_name(script) == cc.PROGRAM_NAME == "swerve_control"
    assert parse_register_offset(script) is None


def test_shipped_script_closes_only_at_its_last_line(script: str) -> None:
    lines = script.splitlines(keepends=True)
    assert not is_complete_program("".join(lines[:-1]))


def test_shipped_script_block_balance(script: str) -> None:
    code = _code(script)
    code = re.sub(r'"[^"\n]*"', '""', code)
    words = re.findall(r"\b[A-Za-z_]\w*", code)
    openers = sum(w in {"def", "thread", "if", "while", "for", "sec"} for w in words)
    assert openers == words.count("end")
    assert words[0] == "def"
    assert words[-1] == "end"


def test_shipped_script_input_registers(script: str) -> None:
    code = _code(script)
    int_inputs = {_index(r) for r in (cc.CMD_SEQ_REGISTER, cc.CMD_STATE_SEQ_REGISTER)}
    int_inputs.add(_index(cc.CMD_MODE_REGISTER))
    double_inputs = {_index(r) for r in (*cc.QD_REGISTERS, cc.ACCEL_REGISTER)}
    assert set(_calls(code, "read_input_integer_register")) == int_inputs
    assert set(_calls(code, "read_input_float_register")) == double_inputs
    # Every input of the channel is read, nothing else.
    assert len(int_inputs) + len(double_inputs) == len(cc.COMMAND_INPUTS)


def test_shipped_script_output_registers(script: str) -> None:
    code = _code(script)
    int_outputs = {
        _index(r) for r in cc.STATE_OUTPUTS if r.startswith("output_int_register_")
    }
    double_outputs = {
        _index(r) for r in cc.STATE_OUTPUTS if r.startswith("output_double_register_")
    }
    assert set(_calls(code, "write_output_integer_register")) == int_outputs
    assert set(_calls(code, "write_output_float_register")) == double_outputs
    # Each output is written exactly once per loop iteration.
    writes = _calls(code, "write_output_integer_register")
    assert sorted(writes) == sorted(int_outputs)
    assert _calls(code, "write_output_float_register") == sorted(double_outputs)
    # No other register or IO families are touched.
    for other in (
        "read_input_boolean_register",
        "write_output_boolean_register",
        "read_output_integer_register",
        "read_output_float_register",
    ):
        assert other not in code


def test_shipped_script_register_meaning(script: str) -> None:
    """Each register is read into, or written from, the variable it means."""
    code = _code(script)
    reads = {
        name: int(index)
        for name, index in re.findall(
            r"(\w+) = read_input_integer_register\((\d+)\)", code
        )
    }
    assert reads["cmd_seq"] == _index(cc.CMD_SEQ_REGISTER)
    assert reads["cmd_state_seq"] == _index(cc.CMD_STATE_SEQ_REGISTER)
    assert reads["mode"] == _index(cc.CMD_MODE_REGISTER)
    assert reads["last_seen_cmd_seq"] == _index(cc.CMD_SEQ_REGISTER)

    qd_line = re.search(r"\bqd = \[(.*)\]", code)
    assert qd_line is not None
    assert _calls(qd_line[1], "read_input_float_register") == [
        _index(r) for r in cc.QD_REGISTERS
    ]
    assert re.search(
        rf"accel = read_input_float_register\({_index(cc.ACCEL_REGISTER)}\)", code
    )

    writes = dict(
        (int(index), value)
        for index, value in re.findall(
            r"write_output_integer_register\((\d+), (\w+)\)", code
        )
    )
    assert writes == {
        _index(cc.STATE_SEQ_REGISTER): "state_seq",
        _index(cc.PROGRAM_STATUS_REGISTER): "status",
        _index(cc.APPLIED_CMD_SEQ_REGISTER): "applied_cmd_seq",
        _index(cc.LATE_COMMANDS_REGISTER): "late_commands",
        _index(cc.WATCHDOG_TRIPS_REGISTER): "watchdog_trips",
        _index(cc.REJECTED_COMMANDS_REGISTER): "rejected_commands",
    }
    assert re.search(
        rf"write_output_float_register\({_index(cc.LATENCY_REGISTER)}, latency\)",
        code,
    )


def test_shipped_script_rtde_watchdog(script: str) -> None:
    code = _code(script)
    assert f'rtde_set_watchdog("{cc.CMD_SEQ_REGISTER}", RTDE_WATCHDOG_HZ, "stop")' in (
        code
    )
    assert _global(code, "RTDE_WATCHDOG_HZ") == "10"


def _global(code: str, name: str) -> str:
    match = re.search(rf"^\s*global {name} = (.+?)\s*$", code, re.MULTILINE)
    assert match is not None, name
    return match[1]


def test_shipped_script_constants_match_the_protocol(script: str) -> None:
    code = _code(script)
    assert int(_global(code, "WATCHDOG_CYCLES")) == cc.DEFAULT_WATCHDOG_CYCLES
    # Trips on the cycle after WATCHDOG_CYCLES stale ones, as the emulator does.
    assert "status == STATUS_ACTIVE and cycles_since_fresh > WATCHDOG_CYCLES" in code
    assert int(_global(code, "MODE_STOP")) == cc.CommandMode.STOP
    assert int(_global(code, "MODE_SPEEDJ")) == cc.CommandMode.SPEEDJ
    for status in cc.ProgramStatus:
        if status is cc.ProgramStatus.NOT_RUNNING:
            assert "STATUS_NOT_RUNNING" not in code
            continue
        assert int(_global(code, f"STATUS_{status.name}")) == status
    assert math.isclose(
        float(_global(code, "STOP_DECELERATION")), cc.DEFAULT_STOP_DECELERATION
    )
    assert int(_global(code, "SEQ_MAX")) == 2**31 - 1
    assert math.isclose(
        float(_global(code, "WATCHDOG_REST_SPEED")), cc.WATCHDOG_REST_SPEED
    )
    assert "stop_in_force = mode == MODE_STOP" in code


def test_shipped_script_limits_match_the_ur5e(script: str) -> None:
    """The script's bounds are the UR5e description's (the emulator checks those)."""
    code = _code(script)
    max_joint_speed = float(_global(code, "MAX_JOINT_SPEED"))
    assert max_joint_speed >= math.pi  # exactly pi is accepted
    assert math.isclose(max_joint_speed, math.pi, abs_tol=1e-9)
    assert all(math.isclose(max_joint_speed, q, abs_tol=1e-9) for q in UR5E.qd_max)
    assert float(_global(code, "MAX_ACCEL")) == max(UR5E.qdd_max) == 40.0


def test_shipped_script_paces_with_one_speedj_per_cycle(script: str) -> None:
    code = _code(script)
    assert re.findall(r"\bspeedj\(", code) == ["speedj("]
    assert "speedj(target_qd, target_accel, STEPTIME)" in code
    assert _global(code, "STEPTIME") == "get_steptime()"
    # sync() or a blocking stopj would break one-iteration-per-cycle.
    assert not re.search(r"\b(sync|stopj|sleep)\(", code)
