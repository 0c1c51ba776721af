"""The debug/status stream: what the live view draws, published off the hot path.

A :class:`DebugStream` publishes a :class:`protocol.wire.debug.DebugFrame` on
:func:`protocol.wire.keys.arm_debug_key` at ``debug_rate_hz`` (20 Hz by default,
at most 30 Hz), from the cycle's slack: :meth:`DebugStream.after_send` is called
after the command went out, so the robot never waits for it. It costs nothing
while no one listens: zenoh's matching status is read first (a cached flag
that zenoh updates on its own thread), and without a matched subscriber the
frame is not built. With a view attached, a frame costs ~100 µs once per
``1/debug_rate_hz`` (docs/performance.md, "The live view's cost").

So that a view can reach the stream, the controller's zenoh session also
listens on ``debug_listen`` (loopback endpoints; peers linked only through the
feed would hear nothing: docs/architecture.md, "Zenoh: what the code relies on").
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Sequence
from typing import Any, Final, NamedTuple

import numpy as np
import zenoh

from controller.model import RobotModel
from controller.policy import CycleDecision, CyclePolicy
from controller.runlog import CycleLog
from protocol.wire.debug import MAX_PAIRS, DebugFrame, encode_debug
from protocol.world.scenario import Scenario

__all__ = ["CycleInputs", "DebugStream"]

log = logging.getLogger("controller.debug")

_WINDOW: Final = 500
"""Cycles the status figures cover (1 s at 500 Hz)."""
_PLAN_EVERY_S: Final = 1.0
"""How often a frame carries the reference path [s]."""
_PLAN_POINTS: Final = 60
"""Points of the reference path a frame carries. A frame stays under ~3 KB with
them: with 200 points (6.8 KB) the second such frame's ``put`` took 6-8 ms in
every run with zenoh 1.10 on this VM, at 60 (2.9 KB) no put took over 0.1 ms."""
_STATUS_EVERY: Final = 4
"""Frames between two computations of the window's figures (5 Hz at 20 Hz)."""


class CycleInputs(NamedTuple):
    """What one frame is built from (see :meth:`DebugStream.after_send`)."""

    t: float
    cycles: int
    model: RobotModel
    policy: CyclePolicy
    decision: CycleDecision
    run_log: CycleLog
    misses: int
    duration_s: float
    reference: Any


def _vec3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


class DebugStream:
    """Publishes debug frames at a low rate while a subscriber is matched.

    Args:
        session: The controller's zenoh session.
        key: :func:`protocol.wire.keys.arm_debug_key` of this arm.
        arm: The arm's name.
        rate_hz: Frames per second (0 < rate <= 30).
        base: The base frame's pose in the world ``(x, y, z, qx, qy, qz, qw)``.
        d_safe: The safety distance shown as a shell [m].
        d_influence: The influence distance shown as a shell [m].
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        arm: str,
        rate_hz: float,
        base: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        d_safe: float = 0.02,
        d_influence: float = 0.15,
    ) -> None:
        self.key = key
        self.arm = arm
        self.period_ns = int(1e9 / rate_hz)
        self.base = tuple(float(v) for v in base)
        self.d_safe = d_safe
        self.d_influence = d_influence
        self._publisher = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.DROP
        )
        self._next_ns = 0
        self._next_plan_ns = 0
        self._plan: tuple[tuple[float, float, float], ...] = ()
        self.published = 0
        """Frames sent."""
        self.errors = 0
        """Frames that could not be built or sent (logged once)."""
        self._status_cache: dict[str, float | bool | None] | None = None
        self._clearance_rows = 0
        self._clearance_min = math.inf
        self.build_us: list[float] = []
        """Build + put time of the last frames [µs] (at most 1000 kept)."""

    def set_plan(self, scenario: Scenario, start: Any) -> None:
        """Sample the task's reference path once, for the view's planned path.

        Args:
            scenario: The run's scenario.
            start: The TCP's start position, base frame [m] (3 numbers).
        """
        duration = scenario.duration_s
        points = []
        for i in range(_PLAN_POINTS + 1):
            ref = scenario.task.reference(duration * i / _PLAN_POINTS, _vec3(start))
            points.append(_vec3(ref.position))
        self._plan = tuple(points)

    @property
    def matched(self) -> bool:
        """Whether a subscriber (a view) is listening."""
        # The stubs say bool; zenoh 1.10 returns a (truthy) MatchingStatus.
        status: Any = self._publisher.matching_status
        return bool(status.matching)

    def after_send(
        self,
        now_ns: int,
        *,
        t: float,
        cycles: int,
        model: RobotModel,
        policy: CyclePolicy,
        decision: CycleDecision,
        run_log: CycleLog,
        misses: int,
        duration_s: float,
        reference: Any,
    ) -> None:
        """Publish a frame when one is due and someone listens (after the send).

        Args:
            now_ns: ``time.monotonic_ns()``.
            t: Scenario time [s].
            cycles: Cycles so far.
            model: The model, updated at this cycle's measured ``q``.
            policy: The cycle policy (its strategy's last distance scene).
            decision: This cycle's decision.
            run_log: The run's per-cycle log (for the status window).
            misses: Deadline misses so far.
            duration_s: The run's length [s].
            reference: The task's TCP reference position [m].
        """
        if now_ns < self._next_ns:
            return
        self._next_ns = now_ns + self.period_ns
        if not self.matched:
            return
        start = time.perf_counter_ns()
        try:
            cycle = CycleInputs(
                t,
                cycles,
                model,
                policy,
                decision,
                run_log,
                misses,
                duration_s,
                reference,
            )
            frame = self._frame(now_ns, cycle)
            self._publisher.put(encode_debug(frame))
        except Exception:
            if not self.errors:
                log.exception("debug stream: a frame could not be sent (counted)")
            self.errors += 1
            return
        self.published += 1
        if len(self.build_us) < 1000:  # noqa: PLR2004
            self.build_us.append((time.perf_counter_ns() - start) / 1e3)

    def summary(self) -> dict[str, Any]:
        """For summary.json: frames sent, errors, the build cost."""
        cost = np.asarray(self.build_us)
        return {
            "key": self.key,
            "frames": self.published,
            "errors": self.errors,
            "build_us_p50": float(np.median(cost)) if cost.size else None,
            "build_us_max": float(cost.max()) if cost.size else None,
        }

    def close(self) -> None:
        """Undeclare the publisher."""
        with contextlib.suppress(zenoh.ZError):
            self._publisher.undeclare()  # type: ignore[no-untyped-call]

    # ------------------------------------------------------------ internals
    def _frame(self, now_ns: int, c: CycleInputs) -> DebugFrame:
        model = c.model
        seg = model.capsule_segments()
        capsules = tuple(
            (_vec3(a), _vec3(b), float(r))
            for a, b, r in zip(
                seg.p0.tolist(), seg.p1.tolist(), seg.radius.tolist(), strict=True
            )
        )
        plan: tuple[tuple[float, float, float], ...] = ()
        if now_ns >= self._next_plan_ns:
            self._next_plan_ns = now_ns + int(_PLAN_EVERY_S * 1e9)
            plan = self._plan
        return DebugFrame(
            arm=self.arm,
            seq=c.cycles,
            stamp_ns=time.time_ns(),
            t=c.t,
            q=tuple(float(v) for v in model.q),
            capsules=capsules,
            tcp=_vec3(model.tcp_position()),
            reference=_vec3(c.reference),
            pairs=self._pairs(c.policy),
            d_safe=self.d_safe,
            d_influence=self.d_influence,
            base=self.base,
            plan=plan,
            status=self._latest_status(c),
        )

    def _pairs(
        self, policy: CyclePolicy
    ) -> tuple[
        tuple[tuple[float, float, float], tuple[float, float, float], float, int], ...
    ]:
        scene = policy.step.last_scene
        if scene is None or not len(scene):
            return ()
        d = scene.d
        near = np.flatnonzero(d < self.d_influence)
        if not near.size:
            return ()
        near = near[np.argsort(d[near], kind="stable")[:MAX_PAIRS]]
        p_axis, normal = scene.points_and_normals(near)
        obstacle, capsule = np.divmod(near, len(scene.segments.radius))
        radius = scene.segments.radius[capsule]
        # normal points from the obstacle to the link: the link's surface point
        # is r inside the axis point, the obstacle's a further d along -normal.
        p_robot = p_axis - normal * radius[:, None]
        p_obstacle = p_robot - normal * d[near][:, None]
        ids = scene.obstacle_ids[obstacle]
        return tuple(
            (_vec3(pr), _vec3(po), float(dist), int(oid))
            for pr, po, dist, oid in zip(
                p_robot.tolist(),
                p_obstacle.tolist(),
                d[near].tolist(),
                ids.tolist(),
                strict=True,
            )
        )

    def _latest_status(self, c: CycleInputs) -> dict[str, float | bool | None]:
        """The window's figures every :data:`_STATUS_EVERY` frames, flags always."""
        if self._status_cache is None or not self.published % _STATUS_EVERY:
            self._status_cache = self._status(c)
        decision = c.decision
        status = dict(self._status_cache)
        status["stale"] = bool(decision.stale)
        status["blocked"] = bool(decision.blocked)
        status["d_min_m"] = _finite_or_none(decision.d_min)
        return status

    def _status(self, c: CycleInputs) -> dict[str, float | bool | None]:
        # Sorting 500 numbers costs ~5 µs; numpy's nan-aware percentiles cost
        # 40-100 µs each, so the window's statistics are taken by hand.
        decision, policy = c.decision, c.policy
        rows = c.run_log.rows
        recent = slice(max(0, rows - _WINDOW), rows)
        columns = c.run_log.columns
        period = _finite_sorted(columns["period_us"][recent])
        latency = _finite_sorted(columns["latency_us"][recent])
        compute = _finite_sorted(columns["compute_us"][recent])
        # The run's least clearance, kept up to date over the new rows only.
        fresh = columns["clearance"][self._clearance_rows : rows]
        fresh = fresh[np.isfinite(fresh)]
        if fresh.size:
            self._clearance_min = min(self._clearance_min, float(fresh.min()))
        self._clearance_rows = rows
        clearance = float(columns["clearance"][rows - 1]) if rows else math.nan
        filtered = columns["filtered"][recent]
        mean_period = float(period.mean()) if period.size else 0.0
        return {
            "hz": 1e6 / mean_period if mean_period > 0 else None,
            "latency_p99_us": _quantile(latency, 0.99),
            "compute_p50_us": _quantile(compute, 0.5),
            "d_min_m": _finite_or_none(decision.d_min),
            "clearance_m": _finite_or_none(clearance),
            "clearance_min_m": _finite_or_none(self._clearance_min),
            "stale": bool(decision.stale),
            "blocked": bool(decision.blocked),
            "filtered": float(filtered.mean()) if filtered.size else 0.0,
            "infeasible": float(policy.safety.infeasible_cycles)
            if policy.safety is not None
            else 0.0,
            "misses": float(c.misses),
            "cycles": float(c.cycles),
            "duration_s": c.duration_s,
        }


def _finite_sorted(values: np.ndarray[Any, Any]) -> np.ndarray[Any, Any]:
    out: np.ndarray[Any, Any] = np.sort(values[np.isfinite(values)])
    return out


def _quantile(ordered: np.ndarray[Any, Any], q: float) -> float | None:
    """The nearest-rank quantile of sorted values (None: no values)."""
    if not ordered.size:
        return None
    return float(ordered[min(ordered.size - 1, int(q * ordered.size))])


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None
