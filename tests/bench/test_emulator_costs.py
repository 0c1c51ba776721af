"""What the emulator's 500 Hz tick costs (``-m bench``; excluded by default).

Run: ``.venv/bin/python -m pytest tests/bench -m bench -s -p no:cacheprovider``.
Medians of ``timeit`` repeats; the figures are printed, and the bounds only
catch a regression by an order of magnitude (the VM is noisy: compare figures
within one run, docs/performance.md).
"""

from __future__ import annotations

import timeit
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np
import pytest

from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from robot_emulator.clearance import ClearanceMonitor
from robot_emulator.kinematics import Kinematics
from tests.unit.robot_emulator.test_clearance import (
    HOME,
    home_segments,
    random_quaternion,
)

pytestmark = pytest.mark.bench


def test_update_is_cheap_enough_for_500_hz() -> None:
    kinematics = Kinematics(UR5E)
    q = np.array(UR5E.home_q) + 0.1
    qd = np.full(6, 0.3)
    runs = timeit.repeat(lambda: kinematics.update(q, qd), number=2000, repeat=7)
    median_us = sorted(runs)[3] / 2000 * 1e6
    print(f"\nKinematics.update: {median_us:.1f} us")
    # An order of magnitude under the 2 ms tick (~20-60 us when measured).
    assert median_us < 200.0


def _obstacles(
    n: int, shapes: Sequence[Shape], seed: int = 0, *, apart: bool = False
) -> tuple[Obstacle, ...]:
    """``n`` obstacles cycling through ``shapes``, within 0.8 m of the base, or
    (``apart``) 0.9-1.3 m from it, clear of the arm at home (no contact)."""
    rng = np.random.default_rng(seed)
    sizes = {
        Shape.SPHERE: (0.05,),
        Shape.CAPSULE: (0.04, 0.1),
        Shape.BOX: (0.05, 0.06, 0.07),
    }
    out = []
    for i in range(n):
        if apart:
            direction = rng.normal(size=3)
            direction[2] = abs(direction[2])
            centre = direction / np.linalg.norm(direction) * rng.uniform(0.9, 1.3)
        else:
            centre = rng.uniform(-0.8, 0.8, 3)
        shape = shapes[i % len(shapes)]
        position = (float(centre[0]), float(centre[1]), float(centre[2]))
        out.append(Obstacle(i, shape, position, random_quaternion(rng), sizes[shape]))
    return tuple(out)


def _median_us(fn: Any, number: int = 2000) -> float:
    runs = sorted(timeit.repeat(fn, number=number, repeat=7))
    return runs[3] / number * 1e6


def test_update_cost() -> None:
    """Median µs per :meth:`ClearanceMonitor.update`, 8 UR5e capsules."""
    segments = home_segments()
    kinematics = Kinematics(UR5E)
    fk = _median_us(lambda: kinematics.capsule_segments_in_base(HOME))
    lines = [f"capsule_segments_in_base: {fk:.1f} us"]
    table: dict[tuple[str, int], tuple[float, float]] = {}
    for label, shapes in (
        ("sphere", (Shape.SPHERE,)),
        ("capsule", (Shape.CAPSULE,)),
        ("sphere+capsule", (Shape.SPHERE, Shape.CAPSULE)),
        ("box", (Shape.BOX,)),
        ("mixed", (Shape.SPHERE, Shape.CAPSULE, Shape.BOX)),
    ):
        for n in (1, 8, 50):
            monitor = ClearanceMonitor(UR5E)
            obstacles = _obstacles(n, shapes, apart=True)
            assert monitor.update(segments, obstacles).min_distance_m > 0.0
            # New tuple objects every call, as a scenario hands in every tick.
            copies = iter([tuple(list(obstacles)) for _ in range(2000 * 7)])
            same = _median_us(partial(monitor.update, segments, obstacles))
            fresh = _median_us(lambda m=monitor, c=copies: m.update(segments, next(c)))
            table[label, n] = (same, fresh)
            lines.append(
                f"{label:15s} n={n:2d}: same scene {same:6.1f} us, "
                f"new scene {fresh:6.1f} us"
            )
    touching = _obstacles(8, (Shape.BOX,))  # 2 of them penetrate the arm
    monitor = ClearanceMonitor(UR5E)
    assert monitor.update(segments, touching).contact
    inside = _median_us(partial(monitor.update, segments, touching))
    lines.append(f"box n= 8, 2 in contact: same scene {inside:6.1f} us")
    print("\n" + "\n".join(lines))
    # 8 spheres and capsules, new scene: 40-150 us when measured; a tenth of
    # the tick is the bound that matters to the emulator.
    assert table["sphere+capsule", 8][1] < 200.0
