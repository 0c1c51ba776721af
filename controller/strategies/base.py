r"""The interface every avoidance strategy implements, and the data it exchanges.

A strategy is one small object behind :class:`AvoidanceStrategy` (a
:class:`typing.Protocol`): per control cycle it maps the robot's kinematic
state, the task reference and the distance pairs to a joint velocity. It holds
no clock and does no I/O; ``dt`` is passed in for strategies that need it.

* :class:`KinematicState`: ``q`` and what the model computed from it (TCP
  position ``p``, rotation ``R``, Jacobian ``J``), plus the model itself so a
  strategy can ask for more (point Jacobians) lazily.
* :class:`TaskReference`: the planned TCP pose and twist at this instant
  (``p_d``, ``R_d``, ``v_d``, ``w_d``; the ``x_dot`` of the paper's eq. 7 is
  ``[v_d; w_d]``).
* The scene: a :class:`~controller.geometry.DistanceScene`, whose arrays give
  every robot-obstacle distance cheaply, whose items build a pair with its
  Jacobian on demand, and which carries the arm's own pairs
  (:attr:`~controller.geometry.DistanceScene.self_pairs`) for the strategies
  that avoid self-collision.
* :class:`StepResult`: the command ``qd`` and diagnostics.

Frames: everything is in the robot base frame; units SI.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from controller.arrays import Matrix, Vector
from controller.geometry import DistanceScene
from controller.model import RobotModel
from controller.strategies.params import Mode

__all__ = [
    "AvoidanceStrategy",
    "KinematicState",
    "StepResult",
    "StrategyParams",
    "TaskReference",
]


class KinematicState(NamedTuple):
    """The robot at one instant, as the strategy sees it.

    Attributes:
        q: Joint positions [rad], shape (n,).
        p: TCP position ``P`` in the base frame [m], shape (3,).
        R: TCP rotation ``[i j k]`` in the base frame, shape (3, 3).
        J: TCP geometric Jacobian (eq. 1), ``[J_p; J_r]``, base frame,
            shape (6, n).
        model: The model, updated to ``q``: for point Jacobians and limits.
    """

    q: Vector
    p: Vector
    R: Matrix
    J: Matrix
    model: RobotModel

    @classmethod
    def from_model(cls, model: RobotModel) -> KinematicState:
        """The state of a model that was just updated.

        Args:
            model: The model after ``model.update(q)``.

        Returns:
            Its ``q``, TCP pose and TCP Jacobian, and the model.
        """
        return cls(
            q=model.q,
            p=model.tcp_position(),
            R=model.tcp_rotation(),
            J=model.tcp_jacobian(),
            model=model,
        )


class TaskReference(NamedTuple):
    """The planned TCP motion at one instant (the paper's subscript ``d``).

    Attributes:
        p_d: Desired TCP position ``P_d`` in the base frame [m], shape (3,).
        R_d: Desired TCP rotation ``[i_d j_d k_d]`` in the base frame, (3, 3).
        v_d: Planned TCP linear velocity [m/s], base frame, shape (3,).
        w_d: Planned TCP angular velocity [rad/s], base frame, shape (3,).
    """

    p_d: Vector
    R_d: Matrix
    v_d: Vector
    w_d: Vector

    @property
    def x_dot(self) -> Vector:
        """The planned twist ``x_dot = [v_d; w_d]`` of eq. 7, shape (6,)."""
        return np.concatenate([self.v_d, self.w_d])


class StepResult(NamedTuple):
    """One control cycle's output: the command and why it is what it is.

    Attributes:
        qd: Joint velocity command [rad/s], shape (n,), within the limits.
        qd_nominal: What the strategy would command with no obstacle in
            range [rad/s], shape (n,) (equal to ``qd`` then).
        d_min: Smallest surface distance over all pairs [m]; ``inf`` without
            obstacles.
        critical_capsule: Capsule of the pair the strategy reacted to (or
            would react to first); ``None`` without obstacles.
        critical_obstacle: Feed id of that pair's obstacle, or ``None``.
        a_v: Activation factor applied, in [0, 1] (0: no avoidance term).
        r: Influence radius of the critical pair [m]; ``nan`` if none.
        damping: Damping factor ``lambda`` of the task inversion (eq. 2).
        saturation: Factor the joint velocity was scaled by to respect the
            joint speed limit, in (0, 1] (1: not saturated).
        e: Task error ``[e_p; e_r]`` (eq. 8, convergent sign) [m, rad],
            shape (6,).
    """

    qd: Vector
    qd_nominal: Vector
    d_min: float = math.inf
    critical_capsule: str | None = None
    critical_obstacle: int | None = None
    a_v: float = 0.0
    r: float = math.nan
    damping: float = 0.0
    saturation: float = 1.0
    e: Vector | None = None


class StrategyParams(Protocol):
    """What every strategy's frozen ``<Name>Params`` dataclass offers."""

    @property
    def mode(self) -> Mode:
        """The avoidance mode in force (the deployment's ``controller.mode``)."""
        ...


class AvoidanceStrategy(Protocol):
    """A reactive avoidance method: state, task and distances in, ``qd`` out.

    Implementations live one per module in :mod:`controller.strategies` and
    are listed in its ``REGISTRY``. Each keeps its parameters in a frozen
    ``<Name>Params`` dataclass in its own module (its ``Params``), loaded from
    the table ``[controller.strategy.<name>]`` by the one configuration loader
    (``docs/configuration.md``); the strategy is built for one model from that
    instance, and does any set-up (limits, capsule tables) there, outside the
    real-time path: a 7th strategy is one module and its registry line.
    """

    name: ClassVar[str]
    """Registry key and the name of the TOML table ``[controller.strategy.<name>]``."""
    Params: ClassVar[type[Any]]
    """The strategy's parameter dataclass, whose fields are that table's keys."""

    def __init__(self, model: RobotModel, params: Any = None) -> None:
        """Build for ``model`` from an instance of ``Params`` (None: its defaults).

        Every step's ``kin.model`` is this model, updated to ``kin.q``.
        """
        ...

    @property
    def params(self) -> StrategyParams:
        """The parameters in force."""
        ...

    def step(
        self,
        kin: KinematicState,
        task: TaskReference,
        scene: DistanceScene,
        dt: float,
    ) -> StepResult:
        """Compute one cycle's joint velocity.

        Args:
            kin: The robot's state (the model is updated to ``kin.q``).
            task: The planned TCP pose and twist for this instant.
            scene: Every robot-obstacle pair at ``kin.q``, and the self pairs.
            dt: Control period [s].

        Returns:
            The command and its diagnostics.
        """
        ...
