r"""The controller's pure per-cycle step: kinematics, distances, strategy.

Theory of operation
-------------------
One call of :meth:`ControlStep.compute` is one control cycle, with nothing
outside its arguments: it updates the model to the measured ``q`` (one FK
pass, :meth:`~controller.model.RobotModel.update`), measures every capsule
against every obstacle (:class:`~controller.geometry.SceneBuilder`, no
Jacobians), and asks the strategy for the joint velocity; the strategy builds
Jacobians only for the pairs it uses. The scene carries the arm's own pairs
(:attr:`~controller.geometry.DistanceScene.self_pairs`), measured on first
read: the strategies that avoid self-collision and the safety layer share one
self pair set, selected once at the start configuration (:meth:`prepare`).
There is no clock, no I/O and no state carried between cycles other than
reusable buffers and that set, so the same object runs
the networked loop (``controller.app``) and the in-process simulation
(:mod:`controller.simulate`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy.typing as npt

from controller.geometry import DistanceScene, SceneBuilder
from controller.model import RobotModel
from controller.self_collision import SelfCollision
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
        self_collision: The arm's self pair set; None selects it from the
            model at :meth:`prepare` (or the first cycle), at that ``q``.
    """

    def __init__(
        self,
        model: RobotModel,
        strategy: AvoidanceStrategy,
        self_collision: SelfCollision | None = None,
    ) -> None:
        self.model = model
        self.strategy = strategy
        self._own = self_collision
        self._builder = SceneBuilder(model, self_collision)
        self._scene: DistanceScene | None = None
        self._kin: KinematicState | None = None

    @property
    def self_collision(self) -> SelfCollision:
        """The arm's self pair set, selected at the model's ``q`` on first use."""
        own = self._own
        if own is None:
            own = SelfCollision.for_model(self.model, q_start=self.model.q)
            self._own = own
            self._builder.self_collision = own
        return own

    def prepare(self) -> None:
        """Select the self pairs now, before the first cycle (model at the start ``q``).

        Tens of milliseconds (sampled configurations), kept out of the
        real-time path.
        """
        _ = self.self_collision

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
        lead_s: float = 0.0,
    ) -> StepResult:
        """Run one cycle.

        Args:
            q: Measured joint positions [rad], shape (n,).
            obstacles: Obstacles in the robot base frame (protocol schema).
            reference: The planned TCP pose and twist for this cycle.
            dt: Control period [s].
            lead_s: The obstacles' age [s]: they are measured moved on at
                their velocities by this much (:class:`SceneBuilder`).

        Returns:
            The strategy's joint velocity command [rad/s] and diagnostics.
        """
        model = self.model
        model.update(q)
        if self._own is None:
            _ = self.self_collision  # selected at the first q (no prepare)
        kin = KinematicState.from_model(model)
        self._kin = kin
        scene = self._builder(obstacles, lead_s)
        self._scene = scene
        return self.strategy.step(kin, reference, scene, dt)
