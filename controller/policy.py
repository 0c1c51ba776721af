r"""The per-cycle decision, one pure object for every way the controller runs.

Theory of operation
-------------------
:class:`CyclePolicy` turns one cycle's inputs (the measured state, the latest
obstacles and their age, the task reference) into the command that leaves for
the robot, with the mode and the diagnostics. The networked loop
(``controller.app``), the in-process simulation (:mod:`controller.simulate`)
and the ideal run (``controller.ideal``) all call it, so the rules below hold
the same way in each, and they are unit-tested without processes:

1. **Strategy.** :class:`~controller.loop.ControlStep` updates the model,
   measures the distances and asks the strategy for ``qd_strategy``. Fresh
   obstacles are measured where they are now: each moved on at its velocity
   by the data's age (``p + v * age``, no inflation), since a pose is up to
   a feed period and a network hop old when the cycle runs.
2. **Stale data** (older than ``stale_after_s``, or none yet). Without the
   safety layer the arm is stopped where it is (``STOP``: the robot
   decelerates), as the raw methods did. With the layer the task is given up
   (the desired command is rest) but the obstacles are not: each is
   extrapolated from its last pose and velocity to now,
   ``p + v * age``, and its size inflated by ``stale_speed_bound * age``
   (capped at ``stale_horizon_s``): the set covers every obstacle whose
   velocity has changed by at most ``stale_speed_bound`` since the last scene.
   The inflation's growth rate enters the dampers as an approach speed, so the
   arm comes to rest *away* from a moving obstacle, not in its path.
3. **Safety layer** (:mod:`controller.safety`, on by default): the desired
   command is replaced by the closest one that keeps every robot-obstacle and
   robot-self pair's velocity damper, the joint limits, the near-obstacle
   speed cap and the acceleration bound.
4. **Blocked** (:class:`BlockedMonitor`): when the command's progress along
   the task stays near zero for ``blocked_after_s`` while the task is not done,
   against an obstacle standing in the way or held back by the layer, the
   task is *blocked*: said once in words (an event), counted, timed. With
   the layer the arm then holds still (the desired command is rest) until the
   strategy's command, filtered, makes progress again for ``release_after_s``
   (hysteresis: no oscillation between pushing and giving way).
   A task whose reference has arrived (at rest) while the TCP, still off it,
   stops closing in (a creep or a limit cycle short of the goal, which the
   cycle-by-cycle ratio misses when it flickers) is reported *stalled*
   (:class:`ArrivalMonitor`): said in words, counted; the method goes on.
5. **Guard** (:class:`~controller.command_guard.CommandGuard`): the last,
   strategy-independent check (finite, speed, acceleration). A non-finite
   command becomes ``STOP``.

Everything the caller should log comes back as ``events`` (sentences), so the
policy itself does no I/O and reads no clock.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from controller import native
from controller.arrays import Matrix, Vector
from controller.command_guard import CommandGuard, GuardVerdict
from controller.loop import ControlStep
from controller.safety import PairRows, SafetyLayer, SafetyResult
from controller.self_collision import SelfCollision
from controller.strategies.base import StepResult, TaskReference
from protocol.wire.obstacles import Obstacle, Shape

__all__ = [
    "BlockedMonitor",
    "ChatterMeter",
    "CommandKind",
    "CycleDecision",
    "CyclePolicy",
    "PolicyParams",
    "extrapolate",
    "tcp_capped",
]


PROGRESS_GAIN: Final = 2.0
"""``k`` of the task's pull back onto its reference in the progress ratio
[1/s]: 10 mm behind asks for 20 mm/s."""
NO_TASK_SPEED: Final = 0.005
"""A task asking for less TCP speed than this asks for nothing [m/s]."""
SLOW_OBSTACLE: Final = 0.05
"""An obstacle slower than this stands in the way rather than passes [m/s]."""


_TIME_EPS_S: Final = 1e-9
"""Slack on durations summed from cycle lengths (0.1 s ten times is < 1 s)."""


class CommandKind(enum.Enum):
    """How the command is to be executed by the robot."""

    SPEEDJ = "speedj"
    """Track ``qd`` (the robot ramps at the command acceleration)."""
    STOP = "stop"
    """Decelerate to rest at the stop deceleration; ``qd`` is zero."""


@dataclass(frozen=True, slots=True)
class PolicyParams:
    """The rules of :class:`CyclePolicy`.

    Attributes:
        stale_after_s: Obstacle data older than this is stale [s].
        stale_speed_bound: Assumed bound on how much an obstacle's velocity
            can change while its data is stale [m/s]: the stale obstacles are
            inflated by it times the data's age.
        stale_horizon_s: The inflation stops growing at this age [s] (then
            it is ``stale_speed_bound * stale_horizon_s``); by then the arm has
            long been brought to rest.
        blocked_after_s: Progress below ``progress_threshold`` this long
            declares the task blocked [s].
        release_after_s: Blocked, the strategy's filtered command must make
            progress above ``release_threshold`` this long to resume [s].
        progress_threshold: Progress ratio under which the task is held
            (see :class:`BlockedMonitor`).
        release_threshold: Progress ratio over which a held task may resume.
        task_tolerance_m: A TCP within this of its reference has nothing left
            to do: never blocked [m].
        chatter_speed: A joint velocity reversal counts as chatter when the
            command is faster than this on both sides [rad/s].
        chatter_distance: ... and an obstacle is closer than this [m].
        arm_reach_m: Bound on any capsule point's distance from any joint
            axis [m]: how fast a self distance can shrink,
            ``2 * reach * sum |qd_j|``, so the self pairs are measured only
            when one may have come within the layer's influence distance.
        arrival_progress: Once the reference is at rest, the TCP's distance
            to it must shrink by at least this fraction (and by half the path
            travelled) every ``arrival_window_s``, or the arrival is *stalled*
            (:class:`ArrivalMonitor`). A converging law does far more: the
            strategies' task gains close 2-10x per second.
        arrival_window_s: That window [s]: short enough to be judged within
            the second of settling the scenarios give after the task.
        tcp_speed_cap: The strategy's command is scaled down whole so that
            the TCP moves no faster than this [m/s], before the safety layer
            (which may add an escape on top; it never slows one); None = no
            cap.
    """

    stale_after_s: float = 0.1
    stale_speed_bound: float = 0.25
    stale_horizon_s: float = 1.0
    blocked_after_s: float = 1.0
    release_after_s: float = 0.5
    progress_threshold: float = 0.1
    release_threshold: float = 0.5
    task_tolerance_m: float = 0.005
    chatter_speed: float = 0.05
    chatter_distance: float = 0.15
    arm_reach_m: float = 1.5
    arrival_progress: float = 0.2
    arrival_window_s: float = 0.5
    tcp_speed_cap: float | None = None

    def __post_init__(self) -> None:
        if self.tcp_speed_cap is not None and not (
            math.isfinite(self.tcp_speed_cap) and self.tcp_speed_cap > 0.0
        ):
            msg = f"tcp_speed_cap must be finite and > 0, got {self.tcp_speed_cap}"
            raise ValueError(msg)
        for name in (
            "stale_after_s",
            "stale_speed_bound",
            "stale_horizon_s",
            "blocked_after_s",
            "release_after_s",
            "task_tolerance_m",
            "chatter_speed",
            "chatter_distance",
            "arm_reach_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f"{name} must be finite and >= 0, got {value}"
                raise ValueError(msg)
        if not 0.0 <= self.progress_threshold < self.release_threshold <= 1.0:
            msg = (
                "need 0 <= progress_threshold < release_threshold <= 1, got "
                f"{self.progress_threshold}, {self.release_threshold}"
            )
            raise ValueError(msg)
        if not (math.isfinite(self.arrival_window_s) and self.arrival_window_s > 0.0):
            msg = (
                f"arrival_window_s must be finite and > 0, got {self.arrival_window_s}"
            )
            raise ValueError(msg)
        if not 0.0 <= self.arrival_progress < 1.0:
            msg = f"arrival_progress must be in [0, 1), got {self.arrival_progress}"
            raise ValueError(msg)


def extrapolate(
    obstacles: Sequence[Obstacle], age_s: float, speed_bound: float, horizon_s: float
) -> tuple[Obstacle, ...]:
    """The obstacles as they may be ``age_s`` after they were seen.

    Each centre moves on at its last velocity, ``p + v * age``; each size grows
    by ``speed_bound * min(age, horizon)`` (a sphere's and a capsule's radius,
    a box's half extents: a superset of the box swept by that sphere). The
    result contains the obstacle wherever it is now, provided its velocity has
    not changed by more than ``speed_bound`` since (and the age is within the
    horizon).

    Args:
        obstacles: The last obstacles received, base frame.
        age_s: Their age [s], >= 0.
        speed_bound: Bound on the change of velocity [m/s].
        horizon_s: Age after which the inflation stops growing [s].

    Returns:
        The extrapolated, inflated obstacles (same ids, shapes and velocities).
    """
    grow = speed_bound * min(max(age_s, 0.0), horizon_s)
    out = []
    for o in obstacles:
        vx, vy, vz = o.velocity
        px, py, pz = o.position
        position = (px + vx * age_s, py + vy * age_s, pz + vz * age_s)
        if o.shape is Shape.CAPSULE:
            size = (o.size[0] + grow, *o.size[1:])
        else:
            size = tuple(s + grow for s in o.size)
        out.append(replace(o, position=position, size=size))
    return tuple(out)


class BlockedMonitor:
    r"""Tells a task held at a standoff from one that is moving, with hysteresis.

    The *progress ratio* of a command ``qd`` is the TCP velocity it gives,
    ``v = J_p qd``, projected on the velocity the task asks for, the planned
    velocity plus a pull back onto the reference,
    ``v_task = v_d + k (p_d - p)`` (``k`` = :data:`PROGRESS_GAIN`):
    ``rho = (v . v_task) / |v_task|^2`` (1: full progress, 0: none, negative:
    pushed back; 1 when the task asks for less than :data:`NO_TASK_SPEED`).
    It is measured the same way for every strategy, from the task alone.

    A cycle is *stuck* (:meth:`CyclePolicy.cycle` decides) when the command's
    ratio is below ``progress_threshold`` and either the nearest obstacle
    stands (nearly) still or the layer takes away the progress the strategy
    asks for; a strategy dodging a moving obstacle is not stuck. Stuck for
    ``blocked_after_s`` while the TCP is farther than ``task_tolerance_m``
    from its reference makes the task *blocked*; the strategy's own command
    (filtered) above ``release_threshold`` for ``release_after_s`` releases
    it.

    Attributes:
        blocked: Whether the task is held now.
        episodes: Times the task became blocked.
        blocked_s: Time spent blocked [s].
    """

    def __init__(self, params: PolicyParams) -> None:
        self.params = params
        self.blocked = False
        self.episodes = 0
        self.blocked_s = 0.0
        self._below_s = 0.0
        self._above_s = 0.0

    @staticmethod
    def progress(
        tcp_jacobian: npt.NDArray[np.float64],
        qd: Vector,
        reference: TaskReference,
        p_tcp: Vector,
    ) -> float:
        """The progress ratio of ``qd`` toward ``reference`` from ``p_tcp`` [m].

        Args:
            tcp_jacobian: TCP Jacobian ``[J_p; J_r]``, base frame, (6, n).
            qd: The command [rad/s], (n,).
            reference: The task reference this cycle.
            p_tcp: The TCP position, base frame [m], (3,).
        """
        # One compiled pass (kernels.progress_ratio): numpy's calls on these
        # 3- and 6-vectors cost more than the arithmetic, 2-3 times a cycle.
        ratio = native.progress_ratio(
            tcp_jacobian, qd, reference.v_d, reference.p_d, p_tcp,
            PROGRESS_GAIN, NO_TASK_SPEED,
        )  # fmt: skip
        return float(ratio)

    def update(
        self, dt: float, error_m: float, stuck: bool, ratio: float
    ) -> str | None:
        """Account one cycle; returns ``"blocked"`` or ``"released"`` on a change.

        Args:
            dt: The cycle's length [s].
            error_m: TCP distance to its reference [m].
            stuck: This cycle makes no progress for a reason that may last
                (:meth:`CyclePolicy.cycle`: the layer holds back what the
                strategy wants, or the arm has settled off its reference).
            ratio: While blocked, the progress ratio of the strategy's own
                command (filtered by the layer when there is one): above
                ``release_threshold`` for ``release_after_s`` it resumes.
        """
        p = self.params
        if self.blocked:
            self.blocked_s += dt
            self._above_s = self._above_s + dt if ratio > p.release_threshold else 0.0
            released = self._above_s >= p.release_after_s - _TIME_EPS_S
            if released or error_m <= p.task_tolerance_m:
                self.blocked = False
                self._below_s = 0.0
                return "released"
            return None
        stuck = stuck and error_m > p.task_tolerance_m
        self._below_s = self._below_s + dt if stuck else 0.0
        if self._below_s >= p.blocked_after_s - _TIME_EPS_S:
            self.blocked = True
            self.episodes += 1
            self._above_s = 0.0
            return "blocked"
        return None


class ArrivalMonitor:
    """Whether the TCP still closes in on a reference that has arrived.

    The blocked test of :class:`BlockedMonitor` needs the progress ratio low
    in every cycle for ``blocked_after_s``: a method that creeps toward the
    goal, or swings about it, lifts the ratio now and then and is never
    blocked; it ends off the goal without a word. This monitor judges the
    net effect over a window instead. While the reference stands still (its
    planned speed under :data:`NO_TASK_SPEED`) and the arm is not giving way
    to a moving obstacle within ``chatter_distance`` (the caller's
    ``arrived``), it samples the TCP's distance to it and the TCP's path every
    tenth of ``arrival_window_s``.
    Over the last window the TCP *closes in* when the distance shrank by at
    least ``arrival_progress`` (a fraction) and by at least half the path it
    travelled (so a swing through and past the goal is not progress); the
    arrival is *stalled* when it did not while the distance is over
    ``task_tolerance_m``. It is a report, not a hold: the method goes on. A
    stall ends when the distance falls ``arrival_progress`` below the least
    of the window that declared it, or within the tolerance, or when the
    reference moves again.

    Attributes:
        stalled: Whether the arrival is stalled now.
        episodes: Times it became stalled.
        stalled_s: Time spent stalled [s].
    """

    _SAMPLES = 10
    """Samples per ``arrival_window_s``."""
    _PATH_SHARE = 0.5
    """Closing in: the distance shrank by at least this share of the path."""

    def __init__(self, params: PolicyParams) -> None:
        self.params = params
        self.stalled = False
        self.episodes = 0
        self.stalled_s = 0.0
        self._window: deque[tuple[float, float]] = deque(maxlen=self._SAMPLES + 1)
        """(distance [m], path travelled so far [m]) at each sample."""
        self._last_p: Vector | None = None
        self._path_m = 0.0
        self._since_sample_s = math.inf
        self._best_m = math.inf
        """The least distance of the window that declared the stall [m]."""

    def update(
        self, dt: float, error_m: float, arrived: bool, p_tcp: Vector | None = None
    ) -> str | None:
        """Account one cycle; returns ``"stalled"`` or ``"moving"`` on a change.

        Args:
            dt: The cycle's length [s].
            error_m: TCP distance to its reference [m].
            arrived: The reference stands still this cycle.
            p_tcp: The TCP position [m], base frame, (3,); None counts no path
                (the distance alone is judged).
        """
        p = self.params
        if self.stalled:
            self.stalled_s += dt
        if not arrived:
            self._window.clear()
            self._last_p = None
            self._since_sample_s = math.inf
            return self._end()
        self._since_sample_s += dt
        if self._since_sample_s < p.arrival_window_s / self._SAMPLES - _TIME_EPS_S:
            return None
        self._since_sample_s = 0.0
        if p_tcp is not None:
            if self._last_p is not None:
                self._path_m += float(np.linalg.norm(p_tcp - self._last_p))
            self._last_p = p_tcp.copy()
        self._window.append((error_m, self._path_m))
        if error_m <= p.task_tolerance_m:
            return self._end()  # there for now
        if self.stalled:
            if error_m <= (1.0 - p.arrival_progress) * self._best_m:
                return self._end()
            return None
        if len(self._window) <= self._SAMPLES:
            return None
        start_m, start_path_m = self._window[0]
        closed_m = start_m - error_m
        travelled_m = self._path_m - start_path_m
        if (
            closed_m >= p.arrival_progress * start_m
            and closed_m >= self._PATH_SHARE * travelled_m
        ):
            return None
        self.stalled = True
        self.episodes += 1
        self._best_m = min(e for e, _ in self._window)
        return "stalled"

    def _end(self) -> str | None:
        if self.stalled:
            self.stalled = False
            return "moving"
        return None


def task_outcome(
    goal_reached: bool, blocked_episodes: int, stalled_episodes: int
) -> str:
    """How a run's task ended, for ``summary.json`` and the last log line.

    ``reached``; else ``blocked`` or ``stalled`` when it was said while the
    run went on (:class:`BlockedMonitor`, :class:`ArrivalMonitor`; blocked
    wins); else ``short``: it ended off the goal with neither (still closing
    in when time ran out, or before its reference had arrived), and only
    the end says so.
    """
    if goal_reached:
        return "reached"
    if blocked_episodes:
        return "blocked"
    if stalled_episodes:
        return "stalled"
    return "short"


class ChatterMeter:
    """Joint velocity sign reversals near obstacles, per second spent near them.

    A reversal is a joint's command changing sign between two commands both
    faster than ``speed`` [rad/s] (in between it may pass through slower
    ones), while the smallest distance is under ``distance`` [m].

    Attributes:
        reversals: Reversals counted.
        near_s: Time spent near an obstacle [s].
    """

    def __init__(self, dof: int, speed: float, distance: float) -> None:
        self.speed = speed
        self.distance = distance
        self._sign = [0.0] * dof
        """Per joint the sign of its last fast command (0: none yet)."""
        self.reversals = 0
        self.near_s = 0.0

    def update(self, dt: float, qd: Vector, d_min: float) -> None:
        """Account one command [rad/s] at clearance ``d_min`` [m]."""
        near = d_min < self.distance
        if near:
            self.near_s += dt
        speed, signs = self.speed, self._sign
        # Scalar arithmetic on the n floats: a numpy call per step costs more.
        for j, v in enumerate(qd.tolist()):
            if abs(v) > speed:  # fast (a NaN never is)
                sign = 1.0 if v > 0.0 else -1.0
                if near and signs[j] != 0.0 and sign != signs[j]:
                    self.reversals += 1
                signs[j] = sign

    @property
    def per_second(self) -> float:
        """Reversals per second near obstacles (0 if never near)."""
        return self.reversals / self.near_s if self.near_s > 0.0 else 0.0


class CycleDecision(NamedTuple):
    """What to send this cycle, and why.

    Attributes:
        qd: The command [rad/s], shape (n,) (zeros for ``STOP``).
        kind: How the robot executes it.
        stale: The obstacle data was stale.
        blocked: The task is held (blocked).
        d_min: Smallest robot-obstacle distance the controller saw [m]
            (``nan`` when none was computed).
        activation: The strategy's activation ``a_v`` (``nan`` if stale
            without the layer).
        step: The strategy's result (None when it was not asked).
        safety: The layer's result (None without the layer).
        events: Sentences for the log: what changed this cycle.
    """

    qd: Vector
    kind: CommandKind
    stale: bool
    blocked: bool
    d_min: float
    activation: float
    step: StepResult | None
    safety: SafetyResult | None
    events: tuple[str, ...]


def tcp_capped(qd: Vector, jacobian: Matrix, cap: float) -> Vector:
    """``qd`` scaled down whole so the TCP's linear speed is at most ``cap``.

    Args:
        qd: A joint velocity [rad/s], shape (n,).
        jacobian: The TCP Jacobian in the base frame, linear rows first,
            shape (6, n).
        cap: Largest TCP speed [m/s], > 0.

    Returns:
        ``qd`` itself when within the cap (or not finite: the guard refuses
        it), else ``qd * cap / |J_v qd|``: the same direction, slower.
    """
    speed = float(np.linalg.norm(jacobian[:3] @ qd))
    if not speed > cap:
        return qd
    scaled: Vector = qd * (cap / speed)
    return scaled


class _Pending(NamedTuple):
    """What :meth:`CyclePolicy.account` needs of the cycle just decided."""

    q: npt.ArrayLike
    reference: TaskReference
    dt: float
    stale: bool
    result: StepResult
    desired: Vector
    command: Vector
    previous: Vector
    rows: PairRows | None
    safe: SafetyResult | None


def _critical(result: StepResult) -> str:
    """The obstacle the strategy judged critical, in words (for an event)."""
    nearest = result.critical_obstacle
    if nearest is None:
        return "no obstacle in range"
    return f"obstacle {nearest} at {result.d_min * 1e3:.0f} mm"


class CyclePolicy:
    """The controller's per-cycle rules (module docstring), one instance per run.

    Args:
        step: The kinematics-and-strategy step.
        guard: The command guard (its ``previous`` is the acceleration base).
        safety: The safety layer; None runs the raw method (``--safety off``).
        params: The rules' parameters.

    The layer's self pairs are the step's
    (:attr:`~controller.loop.ControlStep.self_collision`), the very set the
    strategies read in the scene.

    Attributes:
        stale_cycles: Cycles with stale obstacle data.
        stale_episodes: Times the data went stale.
        blocked: The blocked-task monitor (episodes, time).
        arrival: The stalled-arrival monitor (episodes, time).
        chatter: The chatter meter.
    """

    def __init__(
        self,
        step: ControlStep,
        guard: CommandGuard,
        safety: SafetyLayer | None,
        params: PolicyParams | None = None,
    ) -> None:
        self.step = step
        self.guard = guard
        self.safety = safety
        self.params = params if params is not None else PolicyParams()
        self._self_slack_m = -1.0
        """How far the nearest self pair is known to be outside the influence
        distance [m], shrunk every cycle by what the arm's motion may take off
        it; the self pairs are measured again when it runs out."""
        self._self_shrink_m = 0.0
        """This cycle's shrink of that slack [m]."""
        n = step.model.n
        self._zero = np.zeros(n)
        self.stale_cycles = 0
        self.stale_episodes = 0
        self._was_stale = False
        self._pending: _Pending | None = None
        self.blocked = BlockedMonitor(self.params)
        self.arrival = ArrivalMonitor(self.params)
        self.chatter = ChatterMeter(
            n, self.params.chatter_speed, self.params.chatter_distance
        )

    def _nearest_obstacle_speed(self) -> float:
        """Speed of the obstacle nearest the arm in the last scene [m/s] (0: none)."""
        scene = self.step.last_scene
        if scene is None or not len(scene):
            return 0.0
        # Pairs are obstacle-major: pair i is obstacle i // m.
        j = scene.argmin() // (len(scene) // scene.obstacle_ids.shape[0])
        return float(scene.obstacle_speed[j])

    def prepare(self) -> None:
        """The step's one-off set-up (the self pairs) now, not in a cycle."""
        self.step.prepare()

    def reset(self, qd_measured: npt.ArrayLike) -> None:
        """The next command ramps from the arm's measured velocity [rad/s].

        Call at the start and after the robot link came back.
        """
        self.guard.reset(qd_measured)

    def _self_pairs_due(self, d_influence: float, dt: float) -> SelfCollision | None:
        """The self pairs if one may be within ``d_influence`` this cycle, else None.

        After each measurement the least self distance's slack beyond
        ``d_influence`` is kept, and every cycle shrinks it by the most any
        two points of the arm can approach in one period (twice the reach
        times the sum of this cycle's largest joint speeds): while slack is
        left, no self pair can be in range and none is measured.
        """
        own = self.step.self_collision
        if not len(own.a):
            return None
        # This cycle's command differs from the last by at most qdd_max dt.
        reach = self.params.arm_reach_m
        self._self_shrink_m = 2.0 * reach * self.guard.speed_sum_bound() * dt
        self._self_slack_m -= self._self_shrink_m
        if self._self_slack_m > 0.0:
            return None
        return own

    def _measured_self(self, d_self: float, d_influence: float) -> None:
        """Keep the slack of the least self distance ``d_self`` just measured."""
        self._self_slack_m = d_self - d_influence - self._self_shrink_m

    def cycle(
        self,
        q: npt.ArrayLike,
        qd_measured: npt.ArrayLike,
        obstacles: Sequence[Obstacle],
        *,
        age_s: float | None,
        reference: TaskReference,
        dt: float,
    ) -> CycleDecision:
        """One cycle: :meth:`decide` its command, then :meth:`account` for it.

        Args:
            q: Measured joint positions [rad], shape (n,).
            qd_measured: Measured joint velocities [rad/s], shape (n,).
            obstacles: The latest obstacles (base frame), any arms' capsules
                included; empty when none were received.
            age_s: Age of that data [s]; None: nothing received yet.
            reference: The task reference for this cycle.
            dt: Control period [s].

        Returns:
            The decision (command, kind, diagnostics, events to log).
        """
        decision = self.decide(
            q, qd_measured, obstacles, age_s=age_s, reference=reference, dt=dt
        )
        return self.account(decision)

    def decide(
        self,
        q: npt.ArrayLike,
        qd_measured: npt.ArrayLike,
        obstacles: Sequence[Obstacle],
        *,
        age_s: float | None,
        reference: TaskReference,
        dt: float,
    ) -> CycleDecision:
        """The command of one cycle: rules 1-3 and 5 (module docstring).

        The networked loop sends it at once and calls :meth:`account` after:
        the blocked, stalled and chatter bookkeeping (rule 4) needs nothing
        the robot waits for. What it decides (holding a blocked task) acts
        from the next cycle on, as it did when it ran before the command.
        ``blocked`` and ``events`` of the result are completed by
        :meth:`account`. Arguments as :meth:`cycle`.
        """
        p = self.params
        events: list[str] = []
        self._pending = None
        stale = age_s is None or age_s > p.stale_after_s
        if stale:
            self.stale_cycles += 1
            if not self._was_stale:
                self.stale_episodes += 1
                events.append(
                    "obstacle data stale ("
                    + (
                        "none received"
                        if age_s is None
                        else f"age {age_s * 1e3:.0f} ms"
                    )
                    + "): "
                    + (
                        "bringing the arm to rest clear of the obstacles extrapolated"
                        if self.safety is not None and age_s is not None
                        else "slowing the arm to rest"
                    )
                )
        elif self._was_stale:
            events.append("obstacle data fresh again: resuming")
        self._was_stale = stale
        layer = self.safety
        if stale and (layer is None or age_s is None):
            # The raw methods' stale rule, and the rule with no data at all:
            # stop where the arm is (the robot decelerates).
            self.step.model.update(q)
            self.guard.reset(qd_measured)
            return CycleDecision(
                self._zero.copy(), CommandKind.STOP, True, self.blocked.blocked,
                math.nan, math.nan, None, None, tuple(events),
            )  # fmt: skip
        seen = obstacles
        lead_s = 0.0
        if stale and age_s is not None:
            seen = extrapolate(obstacles, age_s, p.stale_speed_bound, p.stale_horizon_s)
        elif age_s is not None and age_s > 0.0:
            # Fresh data are still up to a feed period and a hop old: measure
            # the obstacles where they are now (rule 1), not where they were.
            lead_s = age_s
        result = self.step.compute(q, seen, reference, dt, lead_s)
        desired: Vector = result.qd
        if p.tcp_speed_cap is not None:
            kin = self.step.last_kinematics
            assert kin is not None  # compute() just set it
            desired = tcp_capped(desired, kin.J, p.tcp_speed_cap)
        safe: SafetyResult | None = None
        previous = self.guard.previous
        rows: PairRows | None = None
        # A non-finite command goes straight to the guard, which refuses it
        # (STOP): the layer has nothing to filter.
        if layer is not None and all(map(math.isfinite, desired.tolist())):
            scene = self.step.last_scene
            assert scene is not None  # compute() just set it
            d_i = layer.d_influence
            # While stale, the inflated surfaces approach at the inflation's rate.
            inflating = stale and age_s is not None and age_s < p.stale_horizon_s
            own = self._self_pairs_due(d_i, dt)
            hold = stale or self.blocked.blocked
            # The rows and the filter in one compiled call (layer_rows, then
            # filter: the same numbers).
            safe, rows, d_self = layer.filter_scene(
                q,
                self._zero if hold else desired,
                previous,
                scene,
                own,
                drift_offset=-p.stale_speed_bound if inflating else 0.0,
            )
            if own is not None:
                self._measured_self(d_self, d_i)
            command = safe.qd
        else:
            command = desired
        sent, verdict = self.guard(command)
        kind = CommandKind.SPEEDJ
        if verdict is GuardVerdict.BLOCKED:
            count = self.guard.blocked
            events.append(f"non-finite command ({count} so far): sending STOP instead")
            kind = CommandKind.STOP
            self.guard.reset(qd_measured)
        qd_out = sent.copy()
        self._pending = _Pending(
            q, reference, dt, stale, result, desired, command, previous, rows, safe
        )
        return CycleDecision(
            qd_out, kind, stale, self.blocked.blocked, result.d_min, result.a_v,
            result, safe, tuple(events),
        )  # fmt: skip

    def account(self, decision: CycleDecision) -> CycleDecision:
        """Rule 4 for the cycle :meth:`decide` just returned, and the chatter.

        Returns:
            ``decision`` with ``blocked`` as it now stands and the events of
            both halves.
        """
        pending = self._pending
        self._pending = None
        if pending is None:
            return decision
        p = self.params
        layer = self.safety
        result = pending.result
        reference = pending.reference
        command, desired, safe, dt = (
            pending.command,
            pending.desired,
            pending.safe,
            pending.dt,
        )
        events: list[str] = []
        if not pending.stale:
            kin = self.step.last_kinematics
            assert kin is not None  # decide() computed the cycle
            p_tcp, jac = kin.p, kin.J
            # Blocked: would the strategy's own command make progress now?
            if layer is not None and pending.rows is not None and self.blocked.blocked:
                judged = layer.filter(
                    pending.q, desired, pending.previous, pending.rows, probe=True
                ).qd
            else:
                judged = command
            r_command = BlockedMonitor.progress(jac, command, reference, p_tcp)
            # Stuck, for a reason that may last: no progress while the
            # nearest obstacle stands (nearly) still, or while the layer takes
            # away the progress the strategy asks for. A strategy dodging a
            # moving obstacle moves away from its reference on purpose: that
            # passes with the obstacle and is not a blocked task.
            held = (
                safe is not None
                and safe.modified
                and BlockedMonitor.progress(jac, desired, reference, p_tcp)
                >= p.release_threshold
            )
            stuck = r_command < p.progress_threshold and (
                held or self._nearest_obstacle_speed() < SLOW_OBSTACLE
            )
            ratio = (
                r_command
                if judged is command
                else BlockedMonitor.progress(jac, judged, reference, p_tcp)
            )
            error = float(np.linalg.norm(reference.p_d - p_tcp))
            change = self.blocked.update(dt, error, stuck, ratio)
            if not self.blocked.blocked:  # a held arm is reported as blocked
                # Giving way to a moving obstacle within reach is on purpose
                # (as for the blocked test): the arrival is judged without one.
                dodging = (
                    result.d_min < p.chatter_distance
                    and self._nearest_obstacle_speed() >= SLOW_OBSTACLE
                )
                arrived = (
                    float(np.linalg.norm(reference.v_d)) < NO_TASK_SPEED and not dodging
                )
                arrival = self.arrival.update(dt, error, arrived, p_tcp)
                if arrival == "stalled":
                    events.append(
                        f"task stalled: the reference has arrived, but the TCP, "
                        f"{error * 1e3:.0f} mm from it, closed in by less than "
                        f"{p.arrival_progress:.0%} in {p.arrival_window_s:g} s "
                        f"({_critical(result)}); the method goes on"
                    )
                elif arrival == "moving":
                    total = self.arrival.stalled_s
                    events.append(
                        f"task closing in again ({error * 1e3:.0f} mm from the "
                        f"reference) after {total:.1f} s stalled in all"
                    )
            if change == "blocked":
                then = "holding still" if layer is not None else "the method goes on"
                events.append(
                    f"task blocked: no progress for {p.blocked_after_s:g} s, "
                    f"{error * 1e3:.0f} mm from the reference ({_critical(result)}); "
                    f"{then}"
                )
            elif change == "released":
                total = self.blocked.blocked_s
                events.append(f"task free again after {total:.1f} s blocked in all")
        self.chatter.update(dt, decision.qd, result.d_min)
        return decision._replace(
            blocked=self.blocked.blocked, events=decision.events + tuple(events)
        )
