"""The controller on a 7-joint arm: pinocchio model and RTDE link recipes."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import robot_emulator.kinematics as emulator
from controller.model import RobotModel
from controller.rtde_link import STATE_FIELDS, RobotState, RtdeLink, state_fields
from protocol.rtde import ControlPackageSetupInputs, ControlPackageSetupOutputs
from protocol.rtde import command_channel as cc
from protocol.rtde.messages import encode_message
from protocol.world.robots import IIWA7

MODEL = RobotModel.from_description(IIWA7)
joints = arrays(np.float64, (7,), elements=st.floats(-2.0, 2.0))

# The UR5e recipes' setup packages as they went on the wire before the
# joint-count extension existed (protocol v2): a UR client sees the same bytes.
UR5E_OUTPUT_SETUP = bytes.fromhex(
    "011a4f407f40000000000074696d657374616d702c61637475616c5f712c61637475616c5f"
    "71642c61637475616c5f5443505f706f73652c726f626f745f6d6f64652c73616665747"
    "95f6d6f64652c72756e74696d655f73746174652c6f75747075745f696e745f7265676973"
    "7465725f32342c6f75747075745f696e745f72656769737465725f32352c6f75747075745"
    "f696e745f72656769737465725f32362c6f75747075745f696e745f72656769737465725f"
    "32372c6f75747075745f696e745f72656769737465725f32382c6f75747075745f696e745"
    "f72656769737465725f32392c6f75747075745f646f75626c655f72656769737465725f32"
    "342c6f75747075745f646f75626c655f72656769737465725f3235"
)
UR5E_INPUT_SETUP = bytes.fromhex(
    "00f349696e7075745f696e745f72656769737465725f32342c696e7075745f696e745f7265"
    "6769737465725f32352c696e7075745f696e745f72656769737465725f32362c696e70757"
    "45f646f75626c655f72656769737465725f32342c696e7075745f646f75626c655f726567"
    "69737465725f32352c696e7075745f646f75626c655f72656769737465725f32362c696e7"
    "075745f646f75626c655f72656769737465725f32372c696e7075745f646f75626c655f72"
    "656769737465725f32382c696e7075745f646f75626c655f72656769737465725f32392c6"
    "96e7075745f646f75626c655f72656769737465725f3330"
)


def _setup_bytes(link: RtdeLink) -> tuple[bytes, bytes]:
    outputs = ControlPackageSetupOutputs(link.state_fields, 500.0)
    inputs = ControlPackageSetupInputs(link.command_inputs)
    return (
        encode_message(outputs, version=2, from_server=False),
        encode_message(inputs, version=2, from_server=False),
    )


def test_ur5e_recipes_are_byte_identical_to_before() -> None:
    output_setup, input_setup = _setup_bytes(RtdeLink("127.0.0.1", 1))
    assert output_setup == UR5E_OUTPUT_SETUP
    assert input_setup == UR5E_INPUT_SETUP
    assert state_fields(6) == STATE_FIELDS
    assert RtdeLink("127.0.0.1", 1, dof=6).command_inputs == cc.COMMAND_INPUTS


def test_iiwa_recipes_extend_the_ur5e_ones() -> None:
    link = RtdeLink("127.0.0.1", 1, dof=7)
    assert link.state_fields[: len(STATE_FIELDS) - 1] == STATE_FIELDS[:-1]
    assert set(link.state_fields) - set(STATE_FIELDS) == {
        "output_double_register_36",
        "output_double_register_42",
    }
    assert link.command_inputs == cc.command_inputs(7)
    with pytest.raises(ValueError, match="1 to 12 joints"):
        RtdeLink("127.0.0.1", 1, dof=13)


def test_state_assembles_seven_joints() -> None:
    q = tuple(0.1 * i for i in range(7))
    qd = tuple(-0.01 * i for i in range(7))
    values = {
        "actual_q": q[:6],
        "actual_qd": qd[:6],
        "output_double_register_36": q[6],
        "output_double_register_42": qd[6],
    }
    state = RobotState(0, 0, values, 7)
    assert state.q == q
    assert state.qd == qd
    six = RobotState(0, 0, values)
    assert six.q == q[:6]
    assert six.qd == qd[:6]


def test_a_command_must_have_one_velocity_per_joint() -> None:
    link = RtdeLink("127.0.0.1", 1, dof=7)
    with pytest.raises(ValueError, match="7 joint velocities, got 6"):
        link.send_command(1, (0.0,) * 6, 1.0)


@settings(max_examples=40, deadline=None)
@given(joints)
def test_pinocchio_model_matches_the_emulator(q: np.ndarray) -> None:
    MODEL.update(q)
    np.testing.assert_allclose(
        MODEL.tcp_transform(), emulator.tcp_transform(IIWA7, q), atol=1e-9
    )
    np.testing.assert_allclose(
        MODEL.tcp_jacobian(), emulator.geometric_jacobian(IIWA7, q), atol=1e-9
    )
    for link, frame in enumerate(emulator.link_transforms(IIWA7, q)):
        np.testing.assert_allclose(MODEL.link_transform(link), frame, atol=1e-9)
    segments = MODEL.capsule_segments()
    for k, (p0, p1, radius) in enumerate(emulator.capsule_segments_in_base(IIWA7, q)):
        np.testing.assert_allclose(segments.p0[k], p0, atol=1e-9)
        np.testing.assert_allclose(segments.p1[k], p1, atol=1e-9)
        assert segments.radius[k] == radius


def test_model_has_seven_joints_and_the_limits() -> None:
    assert MODEL.n == 7
    assert MODEL.model.nq == MODEL.model.nv == 7
    np.testing.assert_array_equal(MODEL.q_max, IIWA7.q_max)
    np.testing.assert_array_equal(MODEL.qd_max, IIWA7.qd_max)
