"""The variable table against docs/protocol.md ("Variables", "Register ranges").

The documented names and types are written out here by hand, from the
reference, rather than derived from the code under test.
"""

from __future__ import annotations

import pytest

from protocol.rtde import (
    INPUTS,
    OUTPUTS,
    DataPackage,
    DataType,
    Recipe,
    Role,
    Variable,
    input_type,
    output_type,
)
from tests.unit.protocol.rtde_pair import ConnectionPair

Version = tuple[int, int, int]

B, U8, U32, U64, I32, D = (
    DataType.BOOL,
    DataType.UINT8,
    DataType.UINT32,
    DataType.UINT64,
    DataType.INT32,
    DataType.DOUBLE,
)
V3D, V6D, V6I32 = DataType.VECTOR3D, DataType.VECTOR6D, DataType.VECTOR6INT32

# ------------------------------------------------------------ §1.5 inputs
DOCUMENTED_INPUTS: dict[str, DataType] = {
    "speed_slider_mask": U32,
    "speed_slider_fraction": D,
    "standard_digital_output_mask": U8,
    "standard_digital_output": U8,
    "configurable_digital_output_mask": U8,
    "configurable_digital_output": U8,
    "standard_analog_output_mask": U8,
    "standard_analog_output_type": U8,
    "standard_analog_output_0": D,
    "standard_analog_output_1": D,
    "external_force_torque": V6D,
    "input_bit_registers0_to_31": U32,
    "input_bit_registers32_to_63": U32,
    **{f"input_bit_register_{i}": B for i in range(64, 128)},
    **{f"input_int_register_{i}": I32 for i in range(48)},
    **{f"input_double_register_{i}": D for i in range(48)},
    # "NOT IN OFFICIAL DOCS" (URCL) but used by SDU RTDEIOInterface recipe 3.
    "tool_digital_output_mask": U8,
    "tool_digital_output": U8,
}

# ------------------------------------------------------------ §1.5 outputs
DOCUMENTED_OUTPUTS: dict[str, DataType] = {
    "timestamp": D,
    # VECTOR6D
    "target_q": V6D,
    "target_qd": V6D,
    "target_qdd": V6D,
    "target_current": V6D,
    "target_moment": V6D,
    "actual_q": V6D,
    "actual_qd": V6D,
    "actual_current": V6D,
    "joint_control_output": V6D,
    "actual_TCP_pose": V6D,
    "actual_TCP_speed": V6D,
    "actual_TCP_force": V6D,
    "target_TCP_pose": V6D,
    "target_TCP_speed": V6D,
    "joint_temperatures": V6D,
    "actual_joint_voltage": V6D,
    # VECTOR6D, version-gated
    "ft_raw_wrench": V6D,
    "payload_inertia": V6D,
    "actual_current_as_torque": V6D,
    # VECTOR6D, "others"
    "tcp_offset": V6D,
    "actual_current_window": V6D,
    "actual_TCP_acceleration": V6D,
    # DOUBLE
    "actual_execution_time": D,
    "speed_scaling": D,
    "target_speed_fraction": D,
    "actual_momentum": D,
    "actual_main_voltage": D,
    "actual_robot_voltage": D,
    "actual_robot_current": D,
    "standard_analog_input0": D,
    "standard_analog_input1": D,
    "standard_analog_output0": D,
    "standard_analog_output1": D,
    "io_current": D,
    "payload": D,
    "tool_output_current": D,
    "tool_temperature": D,
    "tcp_force_scalar": D,
    # VECTOR3D
    "actual_tool_accelerometer": V3D,
    "payload_cog": V3D,
    "elbow_position": V3D,
    "elbow_velocity": V3D,
    # INT32, VECTOR6INT32
    "robot_mode": I32,
    "safety_mode": I32,
    "safety_status": I32,
    "tool_output_voltage": I32,
    "joint_mode": V6I32,
    # UINT64
    "actual_digital_input_bits": U64,
    "actual_digital_output_bits": U64,
    # UINT32
    "runtime_state": U32,
    "robot_status_bits": U32,
    "safety_status_bits": U32,
    "analog_io_types": U32,
    "tool_mode": U32,
    "script_control_line": U32,
    "output_bit_registers0_to_31": U32,
    "output_bit_registers32_to_63": U32,
    # UINT8
    "tool_output_mode": U8,
    "tool_digital_output0_mode": U8,
    "tool_digital_output1_mode": U8,
    # registers
    **{f"output_bit_register_{i}": B for i in range(64, 128)},
    **{f"output_int_register_{i}": I32 for i in range(48)},
    **{f"output_double_register_{i}": D for i in range(48)},
    # input read-back
    "input_bit_registers0_to_31": U32,
    "input_bit_registers32_to_63": U32,
    **{f"input_bit_register_{i}": B for i in range(64, 128)},
    **{f"input_int_register_{i}": I32 for i in range(48)},
    **{f"input_double_register_{i}": D for i in range(48)},
}

# Outputs in the table that §1.5 does not list, with their type in URCL's
# g_type_list (src/rtde/data_package.cpp), which §1.5 takes its types from.
URCL_ONLY_OUTPUTS: dict[str, DataType] = {
    "euromap67_input_bits": U32,
    "euromap67_output_bits": U32,
    "euromap67_24V_voltage": D,
    "euromap67_24V_current": D,
    "tool_analog_input_types": U32,
    "tool_analog_input0": D,
    "tool_analog_input1": D,
    "joint_position_deviation_ratio": D,
    "collision_detection_ratio": D,
    "time_scale_source": I32,
}

NEWEST: Version = (5, 23, 0)
PS_X: Version = (10, 7, 0)


@pytest.mark.parametrize("name", sorted(DOCUMENTED_INPUTS))
def test_documented_input_has_documented_type(name: str) -> None:
    assert INPUTS[name].type is DOCUMENTED_INPUTS[name]
    assert input_type(name, NEWEST) is DOCUMENTED_INPUTS[name]


@pytest.mark.parametrize("name", sorted(DOCUMENTED_OUTPUTS))
def test_documented_output_has_documented_type(name: str) -> None:
    assert OUTPUTS[name].type is DOCUMENTED_OUTPUTS[name]
    assert output_type(name, NEWEST) is DOCUMENTED_OUTPUTS[name]
    assert output_type(name, PS_X) is DOCUMENTED_OUTPUTS[name]


def test_register_counts() -> None:
    for kind, table in (("input", INPUTS), ("output", OUTPUTS)):
        ints = [n for n in table if n.startswith(f"{kind}_int_register_")]
        doubles = [n for n in table if n.startswith(f"{kind}_double_register_")]
        bits = [n for n in table if n.startswith(f"{kind}_bit_register_")]
        assert len(ints) == len(doubles) == 48
        assert sorted(int(n.rsplit("_", 1)[1]) for n in bits) == list(range(64, 128))


def test_tables_hold_nothing_undocumented() -> None:
    assert set(INPUTS) == set(DOCUMENTED_INPUTS)
    assert set(OUTPUTS) == set(DOCUMENTED_OUTPUTS) | set(URCL_ONLY_OUTPUTS)
    for name, dtype in URCL_ONLY_OUTPUTS.items():
        assert OUTPUTS[name].type is dtype


def test_table_keys_are_the_variable_names() -> None:
    for table in (INPUTS, OUTPUTS):
        for name, variable in table.items():
            assert variable.name == name


def test_analog_output_names_differ_between_inputs_and_outputs() -> None:
    # UR's inconsistency, kept verbatim.
    assert "standard_analog_output_0" in INPUTS
    assert "standard_analog_output_0" not in OUTPUTS
    assert "standard_analog_output0" in OUTPUTS
    assert "standard_analog_output0" not in INPUTS


def test_outputs_are_not_inputs() -> None:
    assert input_type("actual_q", NEWEST) is None
    assert input_type("output_int_register_0", NEWEST) is None
    assert output_type("speed_slider_mask", NEWEST) is None
    assert output_type("no_such_thing", NEWEST) is None
    assert input_type("no_such_thing", NEWEST) is None


def test_no_variable_uses_vector6uint32() -> None:
    # The type exists in the guide, but nothing in the table has it.
    assert all(v.type is not DataType.VECTOR6UINT32 for v in OUTPUTS.values())


# ------------------------------------------------------------ version gating
@pytest.mark.parametrize(
    ("name", "absent", "present"),
    [
        ("ft_raw_wrench", (5, 8, 0), (5, 9, 0)),
        ("ft_raw_wrench", (5, 8, 99), (5, 22, 0)),
        ("payload", (5, 5, 0), (5, 5, 1)),
        ("payload_cog", (5, 5, 0), (5, 5, 1)),
        ("payload", (3, 10, 0), (3, 11, 0)),
        ("payload_inertia", (5, 10, 0), (5, 11, 0)),
        ("payload_inertia", (3, 14, 0), (3, 15, 0)),
        ("actual_current_as_torque", (5, 22, 0), (5, 23, 0)),
        ("actual_TCP_acceleration", (5, 22, 0), (5, 23, 0)),
        ("safety_status", (5, 3, 0), (5, 4, 0)),
        ("safety_status", (3, 9, 0), (3, 10, 0)),
        ("output_int_register_24", (5, 2, 0), (5, 3, 0)),
        ("output_double_register_47", (3, 8, 0), (3, 9, 0)),
        ("output_bit_register_64", (5, 2, 9), (5, 3, 0)),
        ("input_bit_register_127", (3, 8, 0), (3, 9, 0)),
    ],
)
def test_output_version_gate(name: str, absent: Version, present: Version) -> None:
    assert output_type(name, absent) is None
    assert output_type(name, present) is OUTPUTS[name].type


@pytest.mark.parametrize(
    ("name", "absent", "present"),
    [
        ("input_int_register_24", (5, 2, 0), (5, 3, 0)),
        ("input_double_register_30", (3, 8, 0), (3, 9, 0)),
        ("input_bit_register_64", (5, 2, 0), (5, 3, 0)),
    ],
)
def test_input_version_gate(name: str, absent: Version, present: Version) -> None:
    assert input_type(name, absent) is None
    assert input_type(name, present) is INPUTS[name].type


@pytest.mark.parametrize(
    "name", ["ft_raw_wrench", "actual_current_as_torque", "actual_TCP_acceleration"]
)
@pytest.mark.parametrize("version", [(3, 0, 0), (3, 15, 0), (3, 99, 0)])
def test_e_series_only_outputs_are_unknown_on_cb3(name: str, version: Version) -> None:
    assert output_type(name, version) is None


@pytest.mark.parametrize("version", [(3, 0, 0), (5, 0, 0), (10, 0, 0)])
def test_ungated_outputs_exist_everywhere(version: Version) -> None:
    for name in ("timestamp", "actual_q", "output_int_register_0", "tcp_offset"):
        assert output_type(name, version) is OUTPUTS[name].type


def test_polyscope_x_knows_everything() -> None:
    for name in OUTPUTS:
        assert output_type(name, (10, 0, 0)) is not None
    for name in INPUTS:
        assert input_type(name, (10, 0, 0)) is not None


def test_variable_available() -> None:
    both = Variable("x", DataType.DOUBLE, (5, 5, 1), (3, 11, 0))
    assert both.available((3, 11, 0))
    assert not both.available((3, 10, 9))
    assert both.available((5, 5, 1))
    assert not both.available((5, 5, 0))
    assert both.available((10, 0, 0))
    e_only = Variable("y", DataType.DOUBLE, (5, 9, 0), None)
    assert not e_only.available((3, 15, 0))
    assert e_only.available((5, 9, 0))
    cb3_only_gate = Variable("z", DataType.DOUBLE, None, (3, 10, 0))
    assert cb3_only_gate.available((5, 0, 0))
    assert not cb3_only_gate.available((3, 9, 0))
    always = Variable("w", DataType.DOUBLE)
    assert always.available((1, 0, 0))


# ------------------------------------------------------------ SDU receive recipe
SDU_DEFAULT = [
    "timestamp",
    "target_q",
    "target_qd",
    "target_qdd",
    "target_current",
    "target_moment",
    "actual_q",
    "actual_qd",
    "actual_current",
    "joint_control_output",
    "actual_TCP_pose",
    "actual_TCP_speed",
    "actual_TCP_force",
    "target_TCP_pose",
    "target_TCP_speed",
    "actual_digital_input_bits",
    "joint_temperatures",
    "actual_execution_time",
    "robot_mode",
    "joint_mode",
    "safety_mode",
    "actual_tool_accelerometer",
    "speed_scaling",
    "target_speed_fraction",
    "actual_momentum",
    "actual_main_voltage",
    "actual_robot_voltage",
    "actual_robot_current",
    "actual_joint_voltage",
    "actual_digital_output_bits",
    "runtime_state",
    "standard_analog_input0",
    "standard_analog_input1",
    "standard_analog_output0",
    "standard_analog_output1",
    "robot_status_bits",
    "safety_status_bits",
]


def sdu_receive_recipe(version: Version, *, upper_range: bool = False) -> list[str]:
    """ur_rtde 1.6.5's default RTDEReceiveInterface recipe (reference §3.2)."""
    major, minor, bugfix = version
    names = list(SDU_DEFAULT)
    if major == 5 and minor >= 23:
        names.append("actual_current_as_torque")
    if major == 5 and minor >= 9:
        names.append("ft_raw_wrench")
    if (
        (major == 3 and minor >= 11)
        or (major == 5 and minor == 5 and bugfix >= 1)
        or (major == 5 and minor >= 6)
    ):
        names += ["payload", "payload_cog"]
    if (major == 3 and minor >= 15) or (major == 5 and minor >= 11):
        names.append("payload_inertia")
    offset = 24 if upper_range else 0
    registers = [
        f"output_int_register_{2 + offset}",
        *(f"output_int_register_{i + offset}" for i in range(12, 20)),
        *(f"output_double_register_{i + offset}" for i in range(12, 20)),
    ]
    if upper_range:
        if (major == 3 and minor >= 9) or (major == 5 and minor >= 3):
            names += registers
    elif major >= 3 and minor >= 4:  # ur_rtde's own test, sic
        names += registers
    return names


def test_sdu_recipe_for_5_11_lists_the_5_11_additions() -> None:
    names = sdu_receive_recipe((5, 11, 1))
    assert names[len(SDU_DEFAULT) :][:4] == [
        "ft_raw_wrench",
        "payload",
        "payload_cog",
        "payload_inertia",
    ]
    assert len(names) == len(SDU_DEFAULT) + 4 + 17


@pytest.mark.parametrize(
    "version",
    [
        (3, 4, 0),
        (3, 9, 0),
        (3, 11, 0),
        (3, 15, 0),
        (5, 4, 0),
        (5, 5, 1),
        (5, 8, 0),
        (5, 9, 0),
        (5, 11, 1),
        (5, 22, 0),
        (5, 23, 0),
    ],
)
@pytest.mark.parametrize("upper_range", [False, True])
def test_sdu_recipe_is_all_known(version: Version, upper_range: bool) -> None:
    names = sdu_receive_recipe(version, upper_range=upper_range)
    unknown = [n for n in names if output_type(n, version) is None]
    assert unknown == []


def test_sdu_recipe_5_11_is_1180_bytes_on_the_wire(pair_v2: ConnectionPair) -> None:
    version = (5, 11, 1)
    names = sdu_receive_recipe(version)
    types = tuple(output_type(n, version) for n in names)
    assert None not in types
    recipe = Recipe(1, tuple(names), types)  # type: ignore[arg-type]
    # Header (3) + recipe id (1) + fields.
    assert 3 + 1 + recipe.size == 1180
    # By hand: 37 default fields = 948 bytes, ft_raw_wrench 48, payload 8,
    # payload_cog 24, payload_inertia 48, 9 int registers 36, 8 doubles 64.
    assert recipe.size == 948 + 48 + 8 + 24 + 48 + 36 + 64

    wired = pair_v2.setup_outputs(names)
    pair_v2.start()
    values = tuple((0,) * t.width if t.width else 0 for t in wired.types)
    data = pair_v2.server.send(DataPackage(1, values))
    assert len(data) == 1180
    assert int.from_bytes(data[:2], "big") == 1180
    [event] = pair_v2.deliver(Role.CLIENT, data)
    assert isinstance(event, DataPackage)
    assert event.names == tuple(names)


def test_sdu_recipe_on_5_8_has_no_ft_raw_wrench() -> None:
    assert "ft_raw_wrench" not in sdu_receive_recipe((5, 8, 0))
    assert output_type("ft_raw_wrench", (5, 8, 0)) is None
