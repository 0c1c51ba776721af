"""Step timing of the controller core (``-m bench``; excluded by default).

Run: ``.venv/bin/python -m pytest tests/bench -m bench -s -p
no:cacheprovider``. One cycle is :meth:`ControlStep.compute`: FK, all
capsule-obstacle distances and the strategy (one critical pair with its
Jacobian, two DLS inversions, saturation). One obstacle sits inside the
influence radius of the wrist so the avoidance term is always computed; the
others are scattered in the workspace. Two cases: a fresh obstacle tuple
every cycle (a new feed message each time, built outside the timed region as
the zenoh callback would: the builder must read every ``Obstacle``), and the
same tuple again (the loop between two feed messages: the builder reuses its
table). Figures are medians and p99 of per-cycle wall time; the VM is noisy,
so compare within one run.
"""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from controller.loop import ControlStep
from controller.model import RobotModel
from controller.strategies.clik_repulsive import ClikRepulsive, ClikRepulsiveParams
from controller.strategies.params import Mode
from protocol.wire.obstacles import Obstacle, Shape
from protocol.world.robots import UR5E
from tests.support.references import task_reference
from tests.unit.controller.controller_cases import DT, HOME, home_pose, sphere

CYCLES = 3000
WARMUP = 200


def _obstacles(count: int, shape: Shape, seed: int) -> list[Obstacle]:
    p0, _ = home_pose()
    rng = np.random.default_rng(seed)
    out = [sphere(p0 + np.array([0.0, 0.15, -0.03]), 0.05, 0, [0.0, -0.2, 0.0])]
    for i in range(1, count):
        position = tuple(float(v) for v in rng.uniform([-1, -1, 0], [1, 1, 1]))
        velocity = tuple(float(v) for v in rng.uniform(-0.3, 0.3, 3))
        size = {
            Shape.SPHERE: (0.05,),
            Shape.CAPSULE: (0.04, 0.1),
            Shape.BOX: (0.05,) * 3,
        }
        out.append(
            Obstacle(i, shape, position, size=size[shape], velocity=velocity)  # type: ignore[arg-type]
        )
    return out[:count]


def _time_steps(
    mode: Mode, count: int, shape: Shape, *, fresh: bool = True
) -> tuple[float, float, float]:
    model = RobotModel.from_description(UR5E)
    step = ControlStep(model, ClikRepulsive(model, ClikRepulsiveParams(mode=mode)))
    p0, r0 = home_pose()
    reference = task_reference(p0 + 0.01, [0.1, 0.0, 0.0], r0)
    base = _obstacles(count, shape, seed=count)
    same = tuple(base)
    samples = np.empty(CYCLES)
    activation = 0.0
    for k in range(CYCLES):
        q = HOME + 0.01 * np.sin(k * 0.01)
        obstacles = tuple(base) if fresh else same
        start = time.perf_counter_ns()
        result = step.compute(q, obstacles, reference, DT)
        samples[k] = time.perf_counter_ns() - start
        activation = result.a_v
    timed = samples[WARMUP:] / 1e3
    return float(np.median(timed)), float(np.percentile(timed, 99)), activation


@pytest.mark.bench
@pytest.mark.parametrize("mode", [Mode.SIX_DOF, Mode.FIXED_ORIENTATION])
def test_step_timing_spheres(mode: Mode) -> None:
    gc.collect()
    lines = [
        f"clik_repulsive mode {mode.value}, spheres, {CYCLES} cycles [µs]"
        " (fresh tuple | same tuple):"
    ]
    for count in (0, 1, 8, 50, 100):
        median, p99, activation = _time_steps(mode, count, Shape.SPHERE)
        again, again_p99, _ = _time_steps(mode, count, Shape.SPHERE, fresh=False)
        lines.append(
            f"  {count:3d} obstacles: median {median:6.1f}  p99 {p99:6.1f}"
            f"  | median {again:6.1f}  p99 {again_p99:6.1f}  (a_v {activation:.2f})"
        )
        assert median < 2000.0  # a gross regression, not a budget
    print("\n" + "\n".join(lines))


@pytest.mark.bench
@pytest.mark.parametrize("shape", [Shape.CAPSULE, Shape.BOX])
def test_step_timing_other_shapes(shape: Shape) -> None:
    gc.collect()
    lines = [
        f"clik_repulsive mode I, {shape.value} obstacles (one sphere in range) [µs]:"
    ]
    for count in (1, 8):
        median, p99, _ = _time_steps(Mode.SIX_DOF, count, shape)
        lines.append(f"  {count:3d} obstacles: median {median:6.1f}  p99 {p99:6.1f}")
    print("\n" + "\n".join(lines))
