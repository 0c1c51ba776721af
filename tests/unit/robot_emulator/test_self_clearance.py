"""The emulator's self-collision ground truth: which pairs, how far, episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.world.robots import UR5E, get_description
from robot_emulator.clearance import segment_segment_distances
from robot_emulator.kinematics import capsule_segments_in_base
from robot_emulator.self_clearance import (
    SelfClearanceMonitor,
    pairwise_segment_distances,
    self_collision_pairs,
)

NAMES = [c.name for c in UR5E.capsules]


def test_ur5e_pairs_exclude_neighbours_and_structurally_fixed_ones() -> None:
    pairs = {(NAMES[i], NAMES[j]) for i, j in self_collision_pairs(UR5E)}
    assert pairs == {
        ("base", "elbow"),
        ("base", "forearm"),
        ("base", "wrist_1"),
        ("base", "wrist_2"),
        ("base", "wrist_3"),
        ("shoulder", "forearm"),
        ("shoulder", "wrist_1"),
        ("shoulder", "wrist_2"),
        ("shoulder", "wrist_3"),
        ("upper_arm", "wrist_2"),
        ("upper_arm", "wrist_3"),
        ("elbow", "wrist_2"),
        ("elbow", "wrist_3"),
        ("forearm", "wrist_3"),
    }
    # base-upper_arm and wrist_1-wrist_3 keep a constant gap: never candidates.
    assert ("base", "upper_arm") not in pairs
    assert ("wrist_1", "wrist_3") not in pairs


segment = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(segment, segment, segment, segment)
def test_pairwise_distances_equal_the_all_pairs_routine(
    a: list[float], b: list[float], c: list[float], d: list[float]
) -> None:
    p0, p1, q0, q1 = (np.array([x]) for x in (a, b, c, d))
    expected = segment_segment_distances(p0, p1, q0, q1)[0, 0]
    assert pairwise_segment_distances(p0, p1, q0, q1)[0] == pytest.approx(
        expected, abs=1e-9
    )


def test_home_is_free_and_a_folded_wrist_is_a_self_contact() -> None:
    monitor = SelfClearanceMonitor(UR5E)
    home = monitor.update(capsule_segments_in_base(UR5E, UR5E.home_q), 0.0)
    assert home > 0.0
    # Elbow fully folded: the forearm and wrist lie back on the upper arm.
    folded = np.array(UR5E.home_q)
    folded[2] = math.pi * 0.97
    d = monitor.update(capsule_segments_in_base(UR5E, folded), 1.0)
    assert d < 0.0
    assert monitor.stats.contacts == 1
    assert monitor.stats.first_contact_s == 1.0
    assert monitor.stats.min_distance_m == d
    monitor.update(capsule_segments_in_base(UR5E, UR5E.home_q), 2.0)
    assert not monitor.in_contact
    monitor.update(capsule_segments_in_base(UR5E, folded), 3.0)
    assert monitor.stats.contacts == 2


def test_iiwa_pairs_drop_the_capsule_models_own_overlap() -> None:
    iiwa = get_description("iiwa7")
    names = [c.name for c in iiwa.capsules]
    pairs = {(names[i], names[j]) for i, j in self_collision_pairs(iiwa)}
    # link 5 and the flange overlap ~50 mm in every pose (around link 6).
    assert ("link_5", "flange") not in pairs
    assert ("link_3", "link_5") in pairs
    monitor = SelfClearanceMonitor(iiwa)
    assert monitor.update(capsule_segments_in_base(iiwa, np.zeros(7))) > 0.0
