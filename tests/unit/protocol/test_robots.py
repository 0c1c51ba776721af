"""Unit tests for the robot descriptions in ``protocol.world.robots``."""

from __future__ import annotations

import ast
import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

import pytest

import protocol.world.robots
from protocol.world.robots import (
    DESCRIPTIONS,
    UR5E,
    Capsule,
    RobotDescription,
    get_description,
)


def _ur5e_fields(**changes: Any) -> dict[str, Any]:
    """The UR5e's constructor arguments with some replaced."""
    fields = {f.name: getattr(UR5E, f.name) for f in dataclasses.fields(UR5E)}
    fields.update(changes)
    return fields


# ------------------------------------------------------------------ UR5e data
def test_ur5e_dh_matches_ur_publication() -> None:
    assert UR5E.dof == 6
    assert UR5E.dh_a == (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
    assert UR5E.dh_d == (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
    half_pi = math.pi / 2
    assert UR5E.dh_alpha == (half_pi, 0.0, 0.0, half_pi, -half_pi, 0.0)


def test_ur5e_limits() -> None:
    assert UR5E.q_min == (-2 * math.pi,) * 6
    assert UR5E.q_max == (2 * math.pi,) * 6
    assert UR5E.qd_max == (math.pi,) * 6  # 180 deg/s
    assert UR5E.qdd_max == (40.0,) * 6  # ur_rtde UR_JOINT_ACCELERATION_MAX
    assert 0.0 < UR5E.program_stop_deceleration <= min(UR5E.qdd_max)


def test_ur5e_home_is_ready_pose() -> None:
    half_pi = math.pi / 2
    assert UR5E.home_q == (0.0, -half_pi, half_pi, -half_pi, -half_pi, 0.0)
    assert all(
        lo < q < hi
        for lo, q, hi in zip(UR5E.q_min, UR5E.home_q, UR5E.q_max, strict=True)
    )


def test_ur5e_joint_names_are_ur_names() -> None:
    assert UR5E.joint_names == (
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    )


def test_ur5e_capsules_cover_every_link() -> None:
    names = {c.name for c in UR5E.capsules}
    assert {
        "base",
        "shoulder",
        "upper_arm",
        "forearm",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    } <= names
    assert {c.link for c in UR5E.capsules} >= {0, 1, 2, 3, 4}
    for capsule in UR5E.capsules:
        assert 0 <= capsule.link <= UR5E.dof
        assert 0.03 <= capsule.radius <= 0.1  # a few cm, as the housings
    # No capsule dips below the mounting plane at q = 0 (the base is fixed).
    base = next(c for c in UR5E.capsules if c.link == 0)
    assert min(base.p0[2], base.p1[2]) - base.radius >= 0.0


def _length(capsule: Capsule) -> float:
    return math.dist(capsule.p0, capsule.p1)


def test_ur5e_tube_capsules_span_the_dh_links() -> None:
    by_name = {c.name: c for c in UR5E.capsules}
    assert _length(by_name["upper_arm"]) == pytest.approx(-UR5E.dh_a[1])
    assert _length(by_name["forearm"]) == pytest.approx(-UR5E.dh_a[2])
    assert _length(by_name["wrist_2"]) == pytest.approx(UR5E.dh_d[4])
    assert by_name["wrist_1"].p1[2] == pytest.approx(UR5E.dh_d[3])


def test_ur5e_elbow_frame_is_after_joint_2() -> None:
    assert UR5E.elbow_frame == 2


# ------------------------------------------------------------------ lookup
@pytest.mark.parametrize("name", ["ur5e", "UR5e", " UR5E "])
def test_get_description_by_name(name: str) -> None:
    assert get_description(name) is UR5E


def test_get_description_unknown_lists_known_names() -> None:
    with pytest.raises(KeyError, match=r"'ur10e'.*known robots: iiwa7, ur5e"):
        get_description("ur10e")


def test_descriptions_registry_is_read_only() -> None:
    assert DESCRIPTIONS["ur5e"] is UR5E
    with pytest.raises(TypeError):
        DESCRIPTIONS["x"] = UR5E  # type: ignore[index]


# ------------------------------------------------------------------ data types
def test_descriptions_are_frozen_and_hashable() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        UR5E.dof = 7  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        UR5E.capsules[0].radius = 1.0  # type: ignore[misc]
    assert hash(UR5E) == hash(RobotDescription(**_ur5e_fields()))
    assert not hasattr(UR5E, "__dict__")  # slotted


def test_sequences_are_normalised_to_float_tuples() -> None:
    description = RobotDescription(
        **_ur5e_fields(dh_a=[0, -0.425, -0.3922, 0, 0, 0], q_min=[-6] * 6)
    )
    assert description.dh_a == UR5E.dh_a
    assert description.q_min == (-6.0,) * 6
    assert all(isinstance(v, float) for v in description.q_min)
    capsule = Capsule(1, [0, 0, 0], [0, 0, 1], 1, "c")  # type: ignore[arg-type]
    assert capsule.p0 == (0.0, 0.0, 0.0)
    assert isinstance(capsule.radius, float)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"dh_a": (0.0,) * 5}, "dh_a has 5 entries"),
        ({"qd_max": (1.0,) * 7}, "qd_max has 7 entries"),
        ({"joint_names": ("a",) * 6}, "joint_names"),
        ({"q_min": (7.0,) * 6}, "limits not ordered"),
        ({"qd_max": (0.0,) * 6}, "qd_max must be > 0"),
        ({"qdd_max": (-1.0,) * 6}, "qdd_max must be > 0"),
        ({"home_q": (7.0,) * 6}, "home_q"),
        ({"dh_d": (math.nan,) * 6}, "finite"),
        ({"q_max": (math.inf,) * 6}, "finite"),
        ({"dof": 0}, "dof"),
        ({"name": ""}, "name"),
        ({"elbow_frame": 7}, "elbow_frame"),
        ({"program_stop_deceleration": 0.0}, "program_stop_deceleration"),
        (
            {"capsules": (Capsule(7, (0, 0, 0), (0, 0, 1), 0.1, "c"),)},
            "frame 7",
        ),
        (
            {
                "capsules": (
                    Capsule(1, (0, 0, 0), (0, 0, 1), 0.1, "c"),
                    Capsule(2, (0, 0, 0), (0, 0, 1), 0.1, "c"),
                )
            },
            "duplicate capsule name",
        ),
    ],
)
def test_description_validation(changes: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RobotDescription(**_ur5e_fields(**changes))


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((1, (0, 0, 0), (0, 0, 1), 0.0, "c"), "radius"),
        ((1, (0, 0, 0), (0, 0, 1), -0.1, "c"), "radius"),
        ((1, (0, 0, 0), (0, 0, 1), math.nan, "c"), "radius"),
        ((-1, (0, 0, 0), (0, 0, 1), 0.1, "c"), "link"),
        ((1, (0, 0), (0, 0, 1), 0.1, "c"), "three"),
        ((1, (0, 0, math.inf), (0, 0, 1), 0.1, "c"), "finite"),
        ((1, (0, 0, 0), (0, 0, 1), 0.1, ""), "name"),
    ],
)
def test_capsule_validation(args: tuple[Any, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Capsule(*args)


# ------------------------------------------------------------------ purity
def test_protocol_robots_imports_only_the_stdlib() -> None:
    package = Path(protocol.world.robots.__file__).parent
    imported: set[str] = set()
    for path in package.glob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                imported.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                assert node.module is not None
                imported.add(node.module.split(".")[0])
    assert imported, "no imports found: the scan is broken"
    foreign = {m for m in imported if m not in sys.stdlib_module_names} - {"protocol"}
    assert not foreign, f"protocol.world.robots imports non-stdlib modules: {foreign}"
