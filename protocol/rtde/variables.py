"""The RTDE variable table: every input and output name and its type.

Types follow UR's client library (``URCL src/rtde/data_package.cpp g_type_list``),
cross-checked with the RTDE guide's tables and with ur_rtde's own decoder
(``SDU src/robot_state.cpp``), which decodes by its own table and so requires the
types to match exactly (docs/protocol.md, "Variables").

Names are UR's, verbatim, including the inconsistency that analog outputs are
``standard_analog_output0`` as outputs and ``standard_analog_output_0`` as
inputs. A few outputs appeared in later software versions; :func:`output_type`
reports them as unknown for older versions, as the real controller does, so that
version-dependent client recipes (ur_rtde's) can be tested.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from protocol.rtde.datatypes import DataType

__all__ = [
    "INPUTS",
    "OUTPUTS",
    "Variable",
    "input_type",
    "output_type",
]

Version = tuple[int, int, int]

_D = DataType


@dataclass(frozen=True, slots=True)
class Variable:
    """One RTDE variable.

    Attributes:
        name: UR's name.
        type: Its data type.
        since_e_series: First e-Series (PolyScope 5) version that has it, or None.
        since_cb3: First CB3 (PolyScope 3) version that has it, or None: then
            every CB3 version has it, unless ``since_e_series`` is set, which
            makes it e-Series only (``ft_raw_wrench``).
    """

    name: str
    type: DataType
    since_e_series: Version | None = None
    since_cb3: Version | None = None

    def available(self, version: Version) -> bool:
        """Whether a controller of ``version`` (major, minor, bugfix) knows it."""
        major = version[0]
        if major < 5:  # noqa: PLR2004 (CB3 and older)
            if self.since_cb3 is None:
                return self.since_e_series is None
            return version >= self.since_cb3
        if major < 10:  # noqa: PLR2004 (e-Series, PolyScope 5)
            return self.since_e_series is None or version >= self.since_e_series
        return True  # PolyScope X knows every name here


def _table(*variables: Variable) -> dict[str, Variable]:
    table = {v.name: v for v in variables}
    assert len(table) == len(variables), "duplicate variable name"
    return table


# Registers 24..47 and bit registers 64..127 are the external-client range,
# added in 3.9 / 5.3 (RTDE guide, "Register ranges").
_UPPER_E: Final = (5, 3, 0)
_UPPER_CB3: Final = (3, 9, 0)


def _registers(prefix: str, dtype: DataType) -> list[Variable]:
    return [
        Variable(f"{prefix}_{i}", dtype, _UPPER_E, _UPPER_CB3)
        if i >= 24  # noqa: PLR2004
        else Variable(f"{prefix}_{i}", dtype)
        for i in range(48)
    ]


def _bits(prefix: str) -> list[Variable]:
    return [
        Variable(f"{prefix}_{i}", _D.BOOL, _UPPER_E, _UPPER_CB3) for i in range(64, 128)
    ]


_INPUT_REGISTERS: Final = [
    Variable("input_bit_registers0_to_31", _D.UINT32),
    Variable("input_bit_registers32_to_63", _D.UINT32),
    *_bits("input_bit_register"),
    *_registers("input_int_register", _D.INT32),
    *_registers("input_double_register", _D.DOUBLE),
]

INPUTS: Final[dict[str, Variable]] = _table(
    Variable("speed_slider_mask", _D.UINT32),
    Variable("speed_slider_fraction", _D.DOUBLE),
    Variable("standard_digital_output_mask", _D.UINT8),
    Variable("standard_digital_output", _D.UINT8),
    Variable("configurable_digital_output_mask", _D.UINT8),
    Variable("configurable_digital_output", _D.UINT8),
    Variable("tool_digital_output_mask", _D.UINT8),
    Variable("tool_digital_output", _D.UINT8),
    Variable("standard_analog_output_mask", _D.UINT8),
    Variable("standard_analog_output_type", _D.UINT8),
    Variable("standard_analog_output_0", _D.DOUBLE),
    Variable("standard_analog_output_1", _D.DOUBLE),
    Variable("external_force_torque", _D.VECTOR6D),
    *_INPUT_REGISTERS,
)
"""Every variable a client may write, by name."""

OUTPUTS: Final[dict[str, Variable]] = _table(
    Variable("timestamp", _D.DOUBLE),
    Variable("target_q", _D.VECTOR6D),
    Variable("target_qd", _D.VECTOR6D),
    Variable("target_qdd", _D.VECTOR6D),
    Variable("target_current", _D.VECTOR6D),
    Variable("target_moment", _D.VECTOR6D),
    Variable("actual_q", _D.VECTOR6D),
    Variable("actual_qd", _D.VECTOR6D),
    Variable("actual_current", _D.VECTOR6D),
    Variable("actual_current_window", _D.VECTOR6D),
    Variable("actual_current_as_torque", _D.VECTOR6D, (5, 23, 0), None),
    Variable("joint_control_output", _D.VECTOR6D),
    Variable("actual_TCP_pose", _D.VECTOR6D),
    Variable("actual_TCP_speed", _D.VECTOR6D),
    Variable("actual_TCP_force", _D.VECTOR6D),
    Variable("target_TCP_pose", _D.VECTOR6D),
    Variable("target_TCP_speed", _D.VECTOR6D),
    Variable("actual_digital_input_bits", _D.UINT64),
    Variable("joint_temperatures", _D.VECTOR6D),
    Variable("actual_execution_time", _D.DOUBLE),
    Variable("robot_mode", _D.INT32),
    Variable("joint_mode", _D.VECTOR6INT32),
    Variable("safety_mode", _D.INT32),
    Variable("safety_status", _D.INT32, (5, 4, 0), (3, 10, 0)),
    Variable("actual_tool_accelerometer", _D.VECTOR3D),
    Variable("speed_scaling", _D.DOUBLE),
    Variable("target_speed_fraction", _D.DOUBLE),
    Variable("actual_momentum", _D.DOUBLE),
    Variable("actual_main_voltage", _D.DOUBLE),
    Variable("actual_robot_voltage", _D.DOUBLE),
    Variable("actual_robot_current", _D.DOUBLE),
    Variable("actual_joint_voltage", _D.VECTOR6D),
    Variable("actual_digital_output_bits", _D.UINT64),
    Variable("runtime_state", _D.UINT32),
    Variable("elbow_position", _D.VECTOR3D),
    Variable("elbow_velocity", _D.VECTOR3D),
    Variable("robot_status_bits", _D.UINT32),
    Variable("safety_status_bits", _D.UINT32),
    Variable("analog_io_types", _D.UINT32),
    Variable("standard_analog_input0", _D.DOUBLE),
    Variable("standard_analog_input1", _D.DOUBLE),
    Variable("standard_analog_output0", _D.DOUBLE),
    Variable("standard_analog_output1", _D.DOUBLE),
    Variable("io_current", _D.DOUBLE),
    Variable("euromap67_input_bits", _D.UINT32),
    Variable("euromap67_output_bits", _D.UINT32),
    Variable("euromap67_24V_voltage", _D.DOUBLE),
    Variable("euromap67_24V_current", _D.DOUBLE),
    Variable("tool_mode", _D.UINT32),
    Variable("tool_analog_input_types", _D.UINT32),
    Variable("tool_analog_input0", _D.DOUBLE),
    Variable("tool_analog_input1", _D.DOUBLE),
    Variable("tool_output_voltage", _D.INT32),
    Variable("tool_output_current", _D.DOUBLE),
    Variable("tool_temperature", _D.DOUBLE),
    Variable("tcp_force_scalar", _D.DOUBLE),
    Variable("tool_output_mode", _D.UINT8),
    Variable("tool_digital_output0_mode", _D.UINT8),
    Variable("tool_digital_output1_mode", _D.UINT8),
    Variable("payload", _D.DOUBLE, (5, 5, 1), (3, 11, 0)),
    Variable("payload_cog", _D.VECTOR3D, (5, 5, 1), (3, 11, 0)),
    Variable("payload_inertia", _D.VECTOR6D, (5, 11, 0), (3, 15, 0)),
    Variable("script_control_line", _D.UINT32),
    Variable("ft_raw_wrench", _D.VECTOR6D, (5, 9, 0), None),
    Variable("joint_position_deviation_ratio", _D.DOUBLE),
    Variable("collision_detection_ratio", _D.DOUBLE),
    Variable("time_scale_source", _D.INT32),
    Variable("tcp_offset", _D.VECTOR6D),
    # Documented without a version; 5.23 is unverified (docs/protocol.md, "Variables").
    Variable("actual_TCP_acceleration", _D.VECTOR6D, (5, 23, 0), None),
    Variable("output_bit_registers0_to_31", _D.UINT32),
    Variable("output_bit_registers32_to_63", _D.UINT32),
    *_bits("output_bit_register"),
    *_registers("output_int_register", _D.INT32),
    *_registers("output_double_register", _D.DOUBLE),
    # Input registers may be read back as outputs (RTDE guide, outputs table).
    *_INPUT_REGISTERS,
)
"""Every variable a client may subscribe to, by name."""


def output_type(name: str, version: Version) -> DataType | None:
    """The type of output ``name`` on a controller of ``version``, or None."""
    variable = OUTPUTS.get(name)
    if variable is None or not variable.available(version):
        return None
    return variable.type


def input_type(name: str, version: Version) -> DataType | None:
    """The type of input ``name`` on a controller of ``version``, or None."""
    variable = INPUTS.get(name)
    if variable is None or not variable.available(version):
        return None
    return variable.type
