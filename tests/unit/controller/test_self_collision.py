"""Self collision (controller.self_collision): pair selection, distances, Jacobians.

References are independent of the module: brute-force sampling of both axes
for distances, the emulator's forward kinematics (``robot_emulator``) for the
finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.geometry import StaleSceneError, compute_scene
from controller.model import RobotModel
from controller.self_collision import (
    PairReport,
    SelectionSettings,
    SelfCollision,
    Verdict,
    distance_gradient_rows,
    select_pairs,
    self_obstacle_id,
    self_partner,
)
from protocol.world.robots import UR5E
from robot_emulator.kinematics import capsule_segments_in_base, link_transforms
from tests.unit.controller.controller_cases import Array, sphere

Q0 = np.array([0.0, -1.9, 1.9, -1.57, -1.57, 0.0])  # the scenarios' q0

KEPT = {
    ("forearm", "base"),
    ("wrist_1", "base"),
    ("wrist_2", "base"),
    ("wrist_3", "base"),
    ("forearm", "shoulder"),
    ("wrist_1", "shoulder"),
    ("wrist_2", "shoulder"),
    ("wrist_3", "shoulder"),
    ("wrist_2", "upper_arm"),
    ("wrist_3", "upper_arm"),
    ("wrist_3", "forearm"),
}
ADJACENT = {
    ("shoulder", "base"),
    ("upper_arm", "shoulder"),
    ("elbow", "shoulder"),
    ("forearm", "upper_arm"),
    ("wrist_1", "upper_arm"),
    ("forearm", "elbow"),
    ("wrist_1", "elbow"),
    ("wrist_2", "forearm"),
    ("wrist_2", "wrist_1"),
    ("wrist_3", "wrist_2"),  # frame 5 carries no capsule
}
SAME_LINK = {("elbow", "upper_arm"), ("wrist_1", "forearm")}
INVARIANT = {("upper_arm", "base"), ("wrist_3", "wrist_1")}
NEVER_CLOSE = {("elbow", "base"), ("wrist_2", "elbow"), ("wrist_3", "elbow")}


def _by_verdict(
    reports: tuple[PairReport, ...],
) -> dict[Verdict, set[tuple[str, str]]]:
    out: dict[Verdict, set[tuple[str, str]]] = {}
    for r in reports:
        out.setdefault(r.verdict, set()).add((r.name_a, r.name_b))
    return out


# ------------------------------------------------------------ selection
def test_ur5e_pair_selection_is_the_expected_list() -> None:
    reports = select_pairs(UR5E)
    assert len(reports) == 28  # 8 capsules
    got = _by_verdict(reports)
    assert got[Verdict.KEPT] == KEPT
    assert got[Verdict.ADJACENT] == ADJACENT
    assert got[Verdict.SAME_LINK] == SAME_LINK
    assert got[Verdict.INVARIANT] == INVARIANT
    assert got[Verdict.NEVER_CLOSE] == NEVER_CLOSE
    assert set(got) == {
        Verdict.KEPT,
        Verdict.ADJACENT,
        Verdict.SAME_LINK,
        Verdict.INVARIANT,
        Verdict.NEVER_CLOSE,
    }
    # a is the capsule on the more distal link.
    for r in reports:
        assert UR5E.capsules[r.a].link >= UR5E.capsules[r.b].link


def test_selection_without_never_within_keeps_the_far_pairs() -> None:
    reports = select_pairs(UR5E, SelectionSettings(samples=400, never_within=None))
    kept = {(r.name_a, r.name_b) for r in reports if r.kept}
    assert kept == KEPT | NEVER_CLOSE


def test_invariant_pairs_really_keep_their_distance() -> None:
    # Independent check of the INVARIANT verdicts at configurations the
    # sampler did not draw: upper_arm/base stays at 0.138 - 0.08 - 0.055.
    rng = np.random.default_rng(7)
    names = [c.name for c in UR5E.capsules]
    for _ in range(20):
        segs = capsule_segments_in_base(UR5E, rng.uniform(-math.pi, math.pi, 6))
        for a_name, b_name in INVARIANT:
            a, b = names.index(a_name), names.index(b_name)
            d = _brute_force(segs[a], segs[b])
            if (a_name, b_name) == ("upper_arm", "base"):
                assert d == pytest.approx(0.138 - 0.08 - 0.055, abs=1e-4)
            else:
                assert d == pytest.approx(0.0097, abs=5e-4)


# ------------------------------------------------------------ start check
def test_start_check_drops_a_penetrating_pair() -> None:
    model = RobotModel.from_description(UR5E)
    # Wrist folded back onto the upper arm: wrist_3/upper_arm in contact.
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = rng.uniform(-math.pi, math.pi, 6)
        sc = SelfCollision.for_model(model, q_start=q)
        dropped = [r for r in sc.dropped if r.verdict is Verdict.START_PENETRATING]
        if dropped:
            break
    else:
        pytest.fail("no penetrating start found")
    segs = capsule_segments_in_base(UR5E, q)
    for r in dropped:
        assert _brute_force(segs[r.a], segs[r.b]) < 0.0
        assert (r.name_a, r.name_b) not in sc.pair_names
    assert len(sc.pair_names) == len(KEPT) - len(dropped)


def test_start_check_drops_a_close_pair_without_gradient_and_notes_a_far_one() -> None:
    model = RobotModel.from_description(UR5E)
    # At Q0 wrist_3/forearm sits at its largest distance (0.071 m): zero
    # gradient. Far (default start_within 0.05 m): kept with a note.
    sc = SelfCollision.for_model(model, q_start=Q0)
    assert ("wrist_3", "forearm") in sc.pair_names
    (report,) = [
        r for r in sc.reports if (r.name_a, r.name_b) == ("wrist_3", "forearm")
    ]
    assert "zero gradient" in report.note
    # Declared close: dropped.
    strict = SelfCollision.for_model(
        model, q_start=Q0, settings=SelectionSettings(start_within=0.1)
    )
    (report,) = [
        r for r in strict.reports if (r.name_a, r.name_b) == ("wrist_3", "forearm")
    ]
    assert report.verdict is Verdict.START_NO_GRADIENT
    assert ("wrist_3", "forearm") not in strict.pair_names
    assert "start" in report.describe()


def test_start_check_does_not_touch_the_live_model() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(Q0)
    generation = model.generation
    SelfCollision.for_model(model, q_start=Q0 + 0.3)
    assert model.generation == generation
    np.testing.assert_array_equal(model.q, Q0)


# ------------------------------------------------------------ distances
def _brute_force(
    seg_a: tuple[Array, Array, float], seg_b: tuple[Array, Array, float]
) -> float:
    """Surface distance by sampling both axes densely, then a local refinement."""
    (a0, a1, ra), (b0, b1, rb) = seg_a, seg_b
    s = np.linspace(0.0, 1.0, 301)
    pa = a0 + s[:, None] * (a1 - a0)
    pb = b0 + s[:, None] * (b1 - b0)
    dist = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    i, j = np.unravel_index(np.argmin(dist), dist.shape)
    best = float(dist[i, j])
    # Refine on a fine grid around the sampled minimum.
    fine_s = np.clip(s[i] + np.linspace(-0.005, 0.005, 201), 0.0, 1.0)
    fine_t = np.clip(s[j] + np.linspace(-0.005, 0.005, 201), 0.0, 1.0)
    qa = a0 + fine_s[:, None] * (a1 - a0)
    qb = b0 + fine_t[:, None] * (b1 - b0)
    best = min(best, float(np.linalg.norm(qa[:, None] - qb[None], axis=2).min()))
    return best - ra - rb


def test_distances_match_brute_force_sampling() -> None:
    model = RobotModel.from_description(UR5E)
    sc = SelfCollision.for_model(model, settings=SelectionSettings(never_within=None))
    rng = np.random.default_rng(11)
    for q in [Q0, *rng.uniform(-math.pi, math.pi, (12, 6))]:
        model.update(q)
        scene = sc.scene()
        segs = capsule_segments_in_base(UR5E, q)
        for i in range(len(scene)):
            a, b = int(scene.a[i]), int(scene.b[i])
            reference = _brute_force(segs[a], segs[b])
            assert scene.d[i] <= reference + 1e-9  # the exact minimum
            assert scene.d[i] == pytest.approx(reference, abs=2e-5)
            # Closest points lie on the two axes, the normal joins them.
            np.testing.assert_allclose(
                scene.p_a[i],
                segs[a][0] + scene.s[i] * (segs[a][1] - segs[a][0]),
                atol=1e-9,
            )
            np.testing.assert_allclose(
                scene.p_b[i],
                segs[b][0] + scene.t[i] * (segs[b][1] - segs[b][0]),
                atol=1e-9,
            )
            np.testing.assert_allclose(
                scene.normal[i] * scene.d_o[i], scene.p_a[i] - scene.p_b[i], atol=1e-9
            )
        assert scene.d_min == pytest.approx(float(scene.d.min()))


# ------------------------------------------------------------ Jacobians
def _fd_distance(
    sc: SelfCollision, model: RobotModel, q: Array, h: float = 1e-6
) -> Array:
    rows = []
    for j in range(model.n):
        dq = np.zeros(model.n)
        dq[j] = h
        model.update(q + dq)
        plus = sc.scene().d
        model.update(q - dq)
        minus = sc.scene().d
        rows.append((plus - minus) / (2 * h))
    model.update(q)
    return np.array(rows).T


def test_gradient_rows_match_finite_differences_of_the_distance() -> None:
    model = RobotModel.from_description(UR5E)
    sc = SelfCollision.for_model(model)
    rng = np.random.default_rng(5)
    for q in [Q0 + 0.2, *rng.uniform(-math.pi, math.pi, (6, 6))]:
        model.update(q)
        rows = sc.scene().gradient_rows()
        np.testing.assert_allclose(rows, _fd_distance(sc, model, q), atol=1e-6)


def test_pair_jacobian_is_the_relative_point_jacobian() -> None:
    # J_p = J_a - J_b: the witness points held in their links' DH frames,
    # moved with the emulator's FK (not the controller's model).
    model = RobotModel.from_description(UR5E)
    sc = SelfCollision.for_model(model)
    q = Q0 + np.array([0.2, -0.1, 0.2, -0.3, 0.1, 0.4])
    model.update(q)
    scene = sc.scene()
    frames = link_transforms(UR5E, q)
    for i in range(len(scene)):
        pair = scene[i]
        link_b = int(scene.link_b[i])
        local_a = frames[pair.link][:3, :3].T @ (
            scene.p_a[i] - frames[pair.link][:3, 3]
        )
        local_b = frames[link_b][:3, :3].T @ (scene.p_b[i] - frames[link_b][:3, 3])
        numeric = np.zeros((3, 6))
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = 1e-6
            fp, fm = link_transforms(UR5E, q + dq), link_transforms(UR5E, q - dq)

            def moved(f: list[Array], link: int, local: Array) -> Array:
                out: Array = f[link][:3, :3] @ local + f[link][:3, 3]
                return out

            numeric[:, j] = (
                moved(fp, pair.link, local_a)
                - moved(fp, link_b, local_b)
                - moved(fm, pair.link, local_a)
                + moved(fm, link_b, local_b)
            ) / 2e-6
        np.testing.assert_allclose(pair.J_p, numeric, atol=1e-7)
        # Gradient row = normal^T J_p.
        np.testing.assert_allclose(
            pair.normal @ pair.J_p, scene.gradient_rows([i])[0], atol=1e-12
        )


def test_distance_pair_fields_follow_the_obstacle_convention() -> None:
    model = RobotModel.from_description(UR5E)
    sc = SelfCollision.for_model(model)
    model.update(Q0 + 0.1)
    scene = sc.scene()
    for i, pair in enumerate(scene):
        b = int(scene.b[i])
        assert pair.obstacle_id == self_obstacle_id(b) == -2 - b
        assert self_partner(pair) == b
        assert pair.obstacle_index == -1
        assert pair.capsule == model.capsule_names[int(scene.a[i])]
        np.testing.assert_array_equal(pair.obstacle_velocity, np.zeros(3))
        # p_obstacle on capsule b's surface; the gap to p_robot is d + r_a.
        r_a = UR5E.capsules[int(scene.a[i])].radius
        assert np.linalg.norm(pair.p_robot - pair.p_obstacle) == pytest.approx(
            pair.d + r_a, abs=1e-9
        )
    # Obstacle pairs are not self pairs.
    obstacle_pair = compute_scene(model, [sphere([0.3, 0.3, 0.3])])[0]
    assert self_partner(obstacle_pair) is None
    with pytest.raises(IndexError):
        scene[len(scene)]
    model.update(Q0)
    with pytest.raises(StaleSceneError):
        scene.pair(0)
    with pytest.raises(StaleSceneError):
        scene.gradient_rows()


def test_gradient_rows_of_obstacle_pairs_match_the_point_jacobians() -> None:
    model = RobotModel.from_description(UR5E)
    model.update(Q0 + 0.1)
    scene = compute_scene(model, [sphere(model.tcp_position() + 0.1)])
    pairs = list(scene)
    rows = distance_gradient_rows(
        model,
        np.array([p.link for p in pairs]),
        np.array([p.p_robot for p in pairs]),
        np.array([p.normal for p in pairs]),
    )
    for row, pair in zip(rows, pairs, strict=True):
        np.testing.assert_allclose(row, pair.normal @ pair.J_p, atol=1e-12)


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="samples"):
        SelectionSettings(samples=0)
    with pytest.raises(ValueError, match="invariance_tol"):
        SelectionSettings(invariance_tol=-1.0)
    with pytest.raises(ValueError, match="never_within"):
        SelectionSettings(never_within=math.nan)
