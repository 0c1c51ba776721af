"""The KUKA LBR iiwa 7 R800 description: published data, FK, capsules."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from protocol.world.robots import DESCRIPTIONS, IIWA7, RobotDescription, get_description
from robot_emulator.kinematics import (
    capsule_segments_in_base,
    geometric_jacobian,
    link_transforms,
    tcp_transform,
)

DEG = math.pi / 180.0
FLANGE_HEIGHT = 0.340 + 0.400 + 0.400 + 0.126


def _fields(**changes: Any) -> dict[str, Any]:
    fields = {f.name: getattr(IIWA7, f.name) for f in dataclasses.fields(IIWA7)}
    fields.update(changes)
    return fields


def test_registered_as_iiwa7() -> None:
    assert get_description("iiwa7") is IIWA7
    assert get_description(" IIWA7 ") is IIWA7
    assert DESCRIPTIONS["iiwa7"] is IIWA7
    assert IIWA7.dof == 7
    assert len(IIWA7.joint_names) == 7


def test_dh_table_is_the_published_one() -> None:
    assert IIWA7.dh_a == (0.0,) * 7
    assert IIWA7.dh_d == (0.340, 0.0, 0.400, 0.0, 0.400, 0.0, 0.126)
    h = math.pi / 2
    assert IIWA7.dh_alpha == (-h, h, h, -h, -h, h, 0.0)


def test_limits_are_kukas() -> None:
    ranges = (170, 120, 170, 120, 170, 120, 175)
    speeds = (98, 98, 100, 130, 140, 180, 180)
    for i in range(7):
        assert IIWA7.q_max[i] == pytest.approx(ranges[i] * DEG)
        assert IIWA7.q_min[i] == pytest.approx(-ranges[i] * DEG)
        assert IIWA7.qd_max[i] == pytest.approx(speeds[i] * DEG)
    # Drake's iiwa 7 acceleration model (KUKA publishes none).
    assert IIWA7.qdd_max == (8.65, 5.44, 5.69, 11.01, 11.78, 13.76, 13.17)
    assert 0.0 < IIWA7.program_stop_deceleration <= min(IIWA7.qdd_max)
    assert all(
        lo < q < hi
        for lo, q, hi in zip(IIWA7.q_min, IIWA7.home_q, IIWA7.q_max, strict=True)
    )


def test_fk_all_zeros_is_straight_up() -> None:
    tcp = tcp_transform(IIWA7, np.zeros(7))
    np.testing.assert_allclose(tcp[:3, 3], [0.0, 0.0, FLANGE_HEIGHT], atol=1e-12)
    np.testing.assert_allclose(tcp[:3, :3], np.eye(3), atol=1e-12)
    heights = [frame[2, 3] for frame in link_transforms(IIWA7, np.zeros(7))]
    np.testing.assert_allclose(
        heights, [0.0, 0.34, 0.34, 0.74, 0.74, 1.14, 1.14, FLANGE_HEIGHT], atol=1e-12
    )


def test_joint_axes_at_zero_are_kukas() -> None:
    """+z, +y, +z, -y, +z, +y, +z: the axis directions of KUKA's model (Drake)."""
    jac = geometric_jacobian(IIWA7, np.zeros(7))
    expected = [(0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0)]
    expected.append((0, 0, 1))
    np.testing.assert_allclose(jac[3:].T, expected, atol=1e-12)


def test_fk_known_configurations() -> None:
    # A4 at +90 deg turns the forearm about -y: +z goes to -x.
    q = np.zeros(7)
    q[3] = 90.0 * DEG
    p = tcp_transform(IIWA7, q)[:3, 3]
    np.testing.assert_allclose(p, [-(0.400 + 0.126), 0.0, 0.740], atol=1e-12)
    # A2 at +90 deg tips the whole arm about +y: +z goes to +x.
    q = np.zeros(7)
    q[1] = 90.0 * DEG
    p = tcp_transform(IIWA7, q)[:3, 3]
    np.testing.assert_allclose(p, [0.926, 0.0, 0.340], atol=1e-12)
    # The home pose: A2 30, A4 -90, A6 60 deg: flange straight down.
    tcp = tcp_transform(IIWA7, np.array(IIWA7.home_q))
    s30, c30 = math.sin(30 * DEG), math.cos(30 * DEG)
    x = 0.4 * s30 + 0.4 * c30
    z = 0.34 + 0.4 * c30 - 0.4 * s30 - 0.126
    np.testing.assert_allclose(tcp[:3, 3], [x, 0.0, z], atol=1e-12)
    np.testing.assert_allclose(tcp[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    # A1, A3, A5, A7 roll about the straight arm: the flange stays put.
    q = np.array([0.3, 0.0, -0.7, 0.0, 1.1, 0.0, 2.0])
    p = tcp_transform(IIWA7, q)[:3, 3]
    np.testing.assert_allclose(p, [0.0, 0.0, FLANGE_HEIGHT], atol=1e-12)


def test_capsules_are_attached_to_the_right_links() -> None:
    links = {c.name: c.link for c in IIWA7.capsules}
    assert links == {
        "base": 0,
        "link_1": 1,
        "shoulder": 1,
        "link_2": 2,
        "link_3": 3,
        "elbow": 3,
        "link_4": 4,
        "link_5": 5,
        "wrist": 5,
        "link_6": 6,
        "flange": 7,
    }
    # At q = 0 the link capsules stack up the base axis without gaps.
    segments = dict(
        zip(
            (c.name for c in IIWA7.capsules),
            capsule_segments_in_base(IIWA7, np.zeros(7)),
            strict=True,
        )
    )
    chain = ["base", "link_1", "link_2", "link_3", "link_4", "link_5", "link_6"]
    for name in chain:
        p0, p1, _ = segments[name]
        np.testing.assert_allclose([p0[:2], p1[:2]], np.zeros((2, 2)), atol=1e-12)
        assert p0[2] <= p1[2]
    tops = [segments[n][1][2] for n in chain[:-1]]
    bottoms = [segments[n][0][2] for n in chain[1:]]
    np.testing.assert_allclose(tops, bottoms, atol=1e-12)
    p0, p1, radius = segments["flange"]
    assert p1[2] + radius > FLANGE_HEIGHT  # covers the flange face
    assert p0[2] == pytest.approx(1.22)
    # The pivot housings lie along A2 (+y), A4 (-y) and A6 (+y) at q = 0.
    for name, height in (("shoulder", 0.34), ("elbow", 0.74), ("wrist", 1.14)):
        p0, p1, _ = segments[name]
        assert p0[2] == pytest.approx(height)
        assert p1[2] == pytest.approx(height)
        assert abs(p1[1] - p0[1]) > 0.05


def test_capsule_moves_with_its_link() -> None:
    """Turning joint k moves the capsules of frames > k only."""
    q = np.array(IIWA7.home_q)
    before = capsule_segments_in_base(IIWA7, q)
    for k in range(7):
        moved = q.copy()
        moved[k] += 0.3
        after = capsule_segments_in_base(IIWA7, moved)
        for capsule, (a0, a1, _), (b0, b1, _) in zip(
            IIWA7.capsules, before, after, strict=True
        ):
            changed = not (np.allclose(a0, b0) and np.allclose(a1, b1))
            if capsule.link <= k:
                assert not changed, (k, capsule.name)


def test_radii_are_documented_values() -> None:
    radii = {c.name: c.radius for c in IIWA7.capsules}
    assert radii.pop("base") == 0.11
    assert radii.pop("flange") == 0.055
    assert set(radii.values()) == {0.075}


def test_validation_holds_for_the_iiwa() -> None:
    RobotDescription(**_fields())
    with pytest.raises(ValueError, match="home_q"):
        RobotDescription(**_fields(home_q=(0.0, 2.2, 0.0, 0.0, 0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="expected dof = 7"):
        RobotDescription(**_fields(qd_max=(1.0,) * 6))
    with pytest.raises(ValueError, match=r"frames run 0\.\.7"):
        capsule = dataclasses.replace(IIWA7.capsules[0], link=8)
        RobotDescription(**_fields(capsules=(capsule,)))
