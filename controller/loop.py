r"""The controller's pure per-cycle step: kinematics, distances, strategy.

Theory of operation
-------------------
One call of :meth:`ControlStep.compute` is one control cycle, with nothing
outside its arguments: it updates the model to the measured ``q`` (one FK
pass, :meth:`~controller.model.RobotModel.update`), measures every capsule
against every obstacle (:class:`~controller.geometry.SceneBuilder`, no
Jacobians), and asks the strategy for the joint velocity; the strategy builds
Jacobians only for the pairs it uses. There is no clock, no I/O and no state
carried between cycles other than reusable buffers, so the same object runs
the networked loop (``controller.app``) and the in-process simulation
(:mod:`controller.simulate`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy.typing as npt

from controller.geometry import DistanceScene, SceneBuilder
from controller.model import RobotModel
from controller.strategies.base import (
    AvoidanceStrategy,
    KinematicState,
    StepResult,
    TaskReference,
)
from protocol.wire.obstacles import Obstacle

__all__ = ["ControlStep"]


class ControlStep:
    """One control cycle: ``q`` and obstacles in, joint velocity out.

    Args:
        model: The robot model (updated in place each cycle).
        strategy: The avoidance strategy.
    """

    def __init__(self, model: RobotModel, strategy: AvoidanceStrategy) -> None:
        self.model = model
        self.strategy = strategy
        self._builder = SceneBuilder(model)
        self._scene: DistanceScene | None = None
        self._kin: KinematicState | None = None

    @property
    def last_scene(self) -> DistanceScene | None:
        """The distance pairs of the last :meth:`compute` (valid until the next)."""
        return self._scene

    @property
    def last_kinematics(self) -> KinematicState | None:
        """TCP pose and Jacobian of the last :meth:`compute` (valid until the next)."""
        return self._kin

    def compute(
        self,
        q: npt.ArrayLike,
        obstacles: Sequence[Obstacle],
        reference: TaskReference,
        dt: float,
    ) -> StepResult:
        """Run one cycle.

        Args:
            q: Measured joint positions [rad], shape (n,).
            obstacles: Obstacles in the robot base frame (protocol schema).
            reference: The planned TCP pose and twist for this cycle.
            dt: Control period [s].

        Returns:
            The strategy's joint velocity command [rad/s] and diagnostics.
        """
        model = self.model
        model.update(q)
        kin = KinematicState.from_model(model)
        self._kin = kin
        scene = self._builder(obstacles)
        self._scene = scene
        return self.strategy.step(kin, reference, scene, dt)
