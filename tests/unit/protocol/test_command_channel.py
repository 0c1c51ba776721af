"""The swerve command channel's register map (protocol/rtde/command_channel.py)."""

from __future__ import annotations

from typing import Any

import pytest

from protocol.rtde import (
    INPUTS,
    OUTPUTS,
    DataPackage,
    DataType,
    input_type,
    output_type,
)
from protocol.rtde import command_channel as cc
from tests.unit.protocol.rtde_pair import ConnectionPair


def _index(name: str) -> int:
    return int(name.rsplit("_", 1)[1])


def test_command_inputs_are_upper_range_input_registers() -> None:
    assert len(set(cc.COMMAND_INPUTS)) == len(cc.COMMAND_INPUTS)
    for name in cc.COMMAND_INPUTS:
        assert name in INPUTS
        assert INPUTS[name].type in (DataType.INT32, DataType.DOUBLE)
        assert 24 <= _index(name) <= 47
    assert (
        cc.CMD_SEQ_REGISTER,
        cc.CMD_STATE_SEQ_REGISTER,
        cc.CMD_MODE_REGISTER,
        *cc.QD_REGISTERS,
        cc.ACCEL_REGISTER,
    ) == cc.COMMAND_INPUTS
    assert len(cc.QD_REGISTERS) == 6
    for name in (cc.CMD_SEQ_REGISTER, cc.CMD_STATE_SEQ_REGISTER, cc.CMD_MODE_REGISTER):
        assert INPUTS[name].type is DataType.INT32
    for name in (*cc.QD_REGISTERS, cc.ACCEL_REGISTER):
        assert INPUTS[name].type is DataType.DOUBLE


def test_state_outputs_are_upper_range_output_registers() -> None:
    assert len(set(cc.STATE_OUTPUTS)) == len(cc.STATE_OUTPUTS)
    for name in cc.STATE_OUTPUTS:
        assert name.startswith("output_")
        assert name in OUTPUTS
        assert 24 <= _index(name) <= 47
    assert OUTPUTS[cc.LATENCY_REGISTER].type is DataType.DOUBLE
    for name in cc.STATE_OUTPUTS[:-1]:
        assert OUTPUTS[name].type is DataType.INT32


def test_channel_needs_the_upper_range_versions() -> None:
    for version in ((5, 3, 0), (3, 9, 0), (5, 11, 1), (10, 0, 0)):
        assert all(input_type(n, version) for n in cc.COMMAND_INPUTS)
        assert all(output_type(n, version) for n in cc.STATE_OUTPUTS)
    for version in ((5, 2, 0), (3, 8, 0)):
        assert not any(input_type(n, version) for n in cc.COMMAND_INPUTS)
        assert not any(output_type(n, version) for n in cc.STATE_OUTPUTS)


def test_channel_avoids_ur_rtde_lower_range_registers() -> None:
    # ur_rtde's script uses registers 0..23 by default (docs/protocol.md).
    used = {_index(n) for n in (*cc.COMMAND_INPUTS, *cc.STATE_OUTPUTS)}
    assert min(used) >= 24


def test_enums() -> None:
    assert [m.value for m in cc.CommandMode] == [0, 1]
    assert [m.value for m in cc.ProgramStatus] == [0, 1, 2, 3, 4]
    assert cc.PROGRAM_NAME == "swerve_control"
    assert cc.DEFAULT_WATCHDOG_CYCLES >= 1
    assert set(cc.__all__) <= set(dir(cc))


def test_channel_recipes_over_rtde(pair_v2: ConnectionPair) -> None:
    inputs = pair_v2.setup_inputs(cc.COMMAND_INPUTS)
    outputs = pair_v2.setup_outputs(cc.STATE_OUTPUTS)
    pair_v2.start()
    command = (7, 41, int(cc.CommandMode.SPEEDJ), 0.1, 0.0, 0.0, 0.0, 0.0, -0.1, 2.0)
    [event] = pair_v2.client_sends(DataPackage(inputs.recipe_id, command))
    assert isinstance(event, DataPackage)
    assert event.as_dict()[cc.CMD_MODE_REGISTER] == cc.CommandMode.SPEEDJ
    state = (42, int(cc.ProgramStatus.ACTIVE), 7, 0, 0, 0, 0.002)
    [event] = pair_v2.server_sends(DataPackage(outputs.recipe_id, state))
    assert isinstance(event, DataPackage)
    assert event.as_dict()[cc.PROGRAM_STATUS_REGISTER] == cc.ProgramStatus.ACTIVE
    assert event.as_dict()[cc.LATENCY_REGISTER] == 0.002


# ------------------------------------------------- joint counts other than six
def test_six_joints_is_exactly_the_standard_map() -> None:
    assert cc.command_inputs(6) == cc.COMMAND_INPUTS
    assert cc.state_outputs(6) == cc.STATE_OUTPUTS
    assert cc.qd_registers(6) == cc.QD_REGISTERS
    assert cc.joint_position_registers(6) == ()
    assert cc.joint_velocity_registers(6) == ()


def test_seven_joints_extend_the_map() -> None:
    inputs = cc.command_inputs(7)
    assert inputs[:9] == cc.COMMAND_INPUTS[:9]
    assert inputs[9:] == ("input_double_register_31", cc.ACCEL_REGISTER)
    assert cc.qd_registers(7) == (*cc.QD_REGISTERS, "input_double_register_31")
    assert cc.state_outputs(7) == (
        *cc.STATE_OUTPUTS,
        "output_double_register_36",
        "output_double_register_42",
    )


@pytest.mark.parametrize("dof", range(1, cc.MAX_DOF + 1))
def test_every_joint_count_fits_the_external_client_range(dof: int) -> None:
    inputs = cc.command_inputs(dof)
    outputs = cc.state_outputs(dof)
    assert len(inputs) == 4 + dof
    assert len(set(inputs)) == len(inputs)
    assert len(set(outputs)) == len(outputs)
    assert inputs[-1] == cc.ACCEL_REGISTER
    assert len(cc.qd_registers(dof)) == dof
    extra = max(dof - 6, 0)
    assert len(cc.joint_position_registers(dof)) == extra
    assert len(cc.joint_velocity_registers(dof)) == extra
    for name in inputs:
        assert INPUTS[name].type in (DataType.INT32, DataType.DOUBLE)
        assert 24 <= _index(name) <= 47
    for name in outputs:
        assert name in OUTPUTS
        assert 24 <= _index(name) <= 47
    # The extension never lands on a register the channel already uses.
    used = {*cc.COMMAND_INPUTS, *cc.STATE_OUTPUTS, cc.CLEARANCE_REGISTER}
    new = (set(inputs) | set(outputs)) - used
    assert len(new) == len(set(inputs) - set(cc.COMMAND_INPUTS)) + 2 * extra


@pytest.mark.parametrize("dof", [0, cc.MAX_DOF + 1, -1, True, 6.0])
def test_joint_counts_out_of_range_are_refused(dof: object) -> None:
    for function in (
        cc.command_inputs,
        cc.state_outputs,
        cc.qd_registers,
        cc.joint_position_registers,
        cc.joint_velocity_registers,
    ):
        with pytest.raises(ValueError, match="1 to 12 joints"):
            function(dof)  # type: ignore[arg-type]


@pytest.mark.parametrize("dof", [1, 4, 6, 7, 12])
def test_split_and_join_round_trip(dof: int) -> None:
    values = tuple(0.1 * (i + 1) for i in range(dof))
    vector6, extra = cc.split_joint_vector(values)
    assert len(vector6) == 6
    assert vector6[: min(dof, 6)] == values[:6]
    assert all(v == 0.0 for v in vector6[dof:])
    assert extra == values[6:]
    assert cc.joint_vector(vector6, extra, dof) == values
    assert cc.joint_vector(list(vector6), list(extra), dof) == values


def test_split_and_join_refuse_bad_shapes() -> None:
    with pytest.raises(ValueError, match="1 to 12 joints"):
        cc.split_joint_vector(())
    with pytest.raises(ValueError, match="1 to 12 joints"):
        cc.split_joint_vector([0.0] * 13)
    with pytest.raises(ValueError, match="VECTOR6D has 6"):
        cc.joint_vector((0.0,) * 5, (), 5)
    with pytest.raises(ValueError, match="7 joints need 1 extension values"):
        cc.joint_vector((0.0,) * 6, (), 7)


def test_seven_joint_recipes_over_rtde(pair_v2: ConnectionPair) -> None:
    inputs = pair_v2.setup_inputs(cc.command_inputs(7))
    outputs = pair_v2.setup_outputs(("actual_q", "actual_qd", *cc.state_outputs(7)))
    pair_v2.start()
    qd = (0.1, 0.0, 0.0, 0.0, 0.0, -0.1, 0.25)
    command = (7, 41, int(cc.CommandMode.SPEEDJ), *qd, 2.0)
    [event] = pair_v2.client_sends(DataPackage(inputs.recipe_id, command))
    assert isinstance(event, DataPackage)
    received = event.as_dict()
    assert tuple(received[n] for n in cc.qd_registers(7)) == qd
    assert received[cc.ACCEL_REGISTER] == 2.0
    q = tuple(0.01 * i for i in range(7))
    q6, q_extra = cc.split_joint_vector(q)
    qd6, qd_extra = cc.split_joint_vector(qd)
    state = (q6, qd6, 42, int(cc.ProgramStatus.ACTIVE), 7, 0, 0, 0, 0.002)
    [event] = pair_v2.server_sends(
        DataPackage(outputs.recipe_id, (*state, *q_extra, *qd_extra))
    )
    assert isinstance(event, DataPackage)
    values: dict[str, Any] = event.as_dict()
    extension = [values[n] for n in cc.joint_position_registers(7)]
    assert cc.joint_vector(values["actual_q"], extension, 7) == q
    extension = [values[n] for n in cc.joint_velocity_registers(7)]
    assert cc.joint_vector(values["actual_qd"], extension, 7) == qd
