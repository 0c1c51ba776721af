"""What the live view draws, on a viser server: arms, obstacles, pairs, paths, status.

:class:`ViewScene` turns decoded messages into viser scene nodes and keeps one
handle per thing, updated in place (a pose or a colour) rather than rebuilt,
so a frame sends a few small websocket messages:

* **arms** (from :class:`protocol.wire.debug.DebugFrame`): each link capsule
  as a cylinder and two spheres, in the frame's ``base`` pose; the controller's
  belief (at the measured joints) in steel blue. Where an emulator publishes
  its true capsules (a cell: :func:`protocol.wire.keys.arm_truth_key`) they are
  drawn as a grey wireframe beside the belief.
* **obstacles** (from the feed's :class:`protocol.wire.obstacles.Scene`): spheres,
  capsules and boxes in orange, an arrow for each one's velocity (0.5 s of
  motion), and two translucent shells around each, the safety distance
  ``d_safe`` (red) and the influence distance ``d_influence`` (yellow), both
  from the controller's frames.
* **pairs**: a line from each active pair's closest point on the link to its
  closest point on the obstacle, red inside ``d_safe``, orange inside the
  influence distance, with the distance written at the link end.
* **paths**: the task's planned TCP path (blue), the TCP's actual path (green,
  the last :data:`TRAIL_POINTS` frames) and the reference point now.
* **status** (a panel): per arm, loop rate, latency p99, compute p50, the
  controller's least distance, the ground-truth clearance now and its least,
  stale, blocked, the layer's share of changed cycles, infeasible cycles and
  deadline misses.

The frames are the world frame of the feed's scene (a single arm: its base).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import viser

from protocol.wire.debug import DebugFrame
from protocol.wire.obstacles import Obstacle, Scene, Shape

__all__ = ["TRAIL_POINTS", "ViewScene", "status_markdown"]

TRAIL_POINTS: Final = 600
"""Frames of actual TCP path kept (30 s at 20 Hz)."""
ARROW_HORIZON_S: Final = 0.5
"""A velocity arrow is where the obstacle will be in this time [s]."""

_TINY_M: Final = 1e-9
_RESIZE_M: Final = 1e-4
"""A capsule whose length or radius changed more than this is rebuilt [m]."""
_MOVING_M_S: Final = 1e-3
"""Obstacles slower than this get no velocity arrow [m/s]."""

_BELIEF: Final = (70, 130, 180)
_TRUTH: Final = (160, 160, 160)
_OBSTACLE: Final = (255, 140, 0)
_SAFE: Final = (220, 30, 30)
_INFLUENCE: Final = (240, 200, 40)
_PLAN: Final = (40, 90, 220)
_TRAIL: Final = (30, 170, 60)
_NEAR: Final = (255, 120, 0)

Vec3 = tuple[float, float, float]


def _wxyz_z_to(axis: np.ndarray[Any, Any]) -> tuple[float, float, float, float]:
    """The rotation taking local z onto ``axis`` (unit), as ``(w, x, y, z)``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, axis))
    if c < -1.0 + 1e-9:
        return (0.0, 1.0, 0.0, 0.0)  # half a turn about x
    v = np.cross(z, axis)
    w = 1.0 + c
    n = math.sqrt(w * w + float(np.dot(v, v)))
    return (w / n, float(v[0]) / n, float(v[1]) / n, float(v[2]) / n)


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, ...]:
    """Hamilton product of ``(w, x, y, z)`` quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _rotate(wxyz: Sequence[float], v: Sequence[float]) -> np.ndarray[Any, Any]:
    w, x, y, z = wxyz
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    out: np.ndarray[Any, Any] = r @ np.asarray(v, dtype=np.float64)
    return out


@dataclass
class _Capsule:
    """A capsule's three nodes (cylinder, two end spheres) and its size."""

    length: float
    radius: float
    nodes: list[Any]

    def place(self, a: np.ndarray[Any, Any], b: np.ndarray[Any, Any]) -> None:
        axis = b - a
        length = float(np.linalg.norm(axis))
        wxyz = _wxyz_z_to(axis / length) if length > _TINY_M else (1.0, 0.0, 0.0, 0.0)
        cylinder, end_a, end_b = self.nodes
        cylinder.position = tuple(0.5 * (a + b))
        cylinder.wxyz = wxyz
        end_a.position = tuple(a)
        end_b.position = tuple(b)

    def remove(self) -> None:
        for node in self.nodes:
            node.remove()


@dataclass
class _Arm:
    capsules: list[_Capsule] = field(default_factory=list)
    truth: list[_Capsule] = field(default_factory=list)
    trail: list[Vec3] = field(default_factory=list)
    last: DebugFrame | None = None
    nodes: dict[str, Any] = field(default_factory=dict)


_STATUS_ROWS: Final = (
    ("t [s]", "t", 1.0, "{:.1f}"),
    ("loop [Hz]", "hz", 1.0, "{:.0f}"),
    ("latency p99 [µs]", "latency_p99_us", 1.0, "{:.0f}"),
    ("compute p50 [µs]", "compute_p50_us", 1.0, "{:.0f}"),
    ("d_min [mm]", "d_min_m", 1e3, "{:.0f}"),
    ("clearance [mm]", "clearance_m", 1e3, "{:.0f}"),
    ("least clearance [mm]", "clearance_min_m", 1e3, "{:.0f}"),
    ("stale", "stale", 1.0, ""),
    ("blocked", "blocked", 1.0, ""),
    ("layer changed [%]", "filtered", 100.0, "{:.0f}"),
    ("infeasible cycles", "infeasible", 1.0, "{:.0f}"),
    ("deadline misses", "misses", 1.0, "{:.0f}"),
)
"""The status panel's rows: label, status key, scale, format."""


def _cell(value: float | bool | None, scale: float, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "**YES**" if value else "no"
    return fmt.format(value * scale)


def status_markdown(frames: Sequence[DebugFrame], feed: str) -> str:
    """The status panel's text: one column per arm, one row per figure."""
    head = "| | " + " | ".join(f.arm for f in frames) + " |"
    rule = "|---|" + "---|" * len(frames)
    rows = [head, rule]
    for label, key, scale, fmt in _STATUS_ROWS:
        values = [
            _cell(f.t if key == "t" else f.status.get(key), scale, fmt) for f in frames
        ]
        rows.append(f"| {label} | " + " | ".join(values) + " |")
    return f"**swerve** · feed: {feed}\n\n" + "\n".join(rows)


class ViewScene:
    """The scene graph of one live view.

    Args:
        server: The viser server to draw on.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.scene = server.scene
        self.scene.set_up_direction("+z")
        server.gui.configure_theme(
            control_width="medium", show_logo=False, show_share_button=False
        )
        # A UR5e's workspace from the front-right, a little above the base.
        server.initial_camera.position = (1.4, -1.2, 1.0)
        server.initial_camera.look_at = (0.0, 0.0, 0.35)
        self.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1)
        self._arms: dict[str, _Arm] = {}
        self._obstacles: dict[int, tuple[Obstacle, list[Any]]] = {}
        self._arrows: Any = None
        self._feed = "waiting for the obstacle feed"
        self._status = server.gui.add_markdown("waiting for a controller's frames")
        self.d_safe = 0.02
        self.d_influence = 0.15
        self.frames = 0
        """Debug frames drawn."""
        self.scenes = 0
        """Obstacle scenes drawn."""

    # ------------------------------------------------------------ arms
    def _capsule(
        self, name: str, radius: float, length: float, color: Vec3, wireframe: bool
    ) -> _Capsule:
        opacity = None if not wireframe else 0.6
        nodes = [
            self.scene.add_cylinder(
                f"{name}/body",
                radius=radius,
                height=max(length, 1e-6),
                color=color,
                wireframe=wireframe,
                opacity=opacity,
            ),
            self.scene.add_icosphere(
                f"{name}/a",
                radius=radius,
                color=color,
                wireframe=wireframe,
                opacity=opacity,
                subdivisions=2,
            ),
            self.scene.add_icosphere(
                f"{name}/b",
                radius=radius,
                color=color,
                wireframe=wireframe,
                opacity=opacity,
                subdivisions=2,
            ),
        ]
        return _Capsule(length, radius, nodes)

    def _place_capsules(
        self,
        prefix: str,
        held: list[_Capsule],
        capsules: Sequence[tuple[Vec3, Vec3, float]],
        color: Vec3,
        wireframe: bool,
    ) -> None:
        for i, (a, b, r) in enumerate(capsules):
            pa, pb = np.asarray(a), np.asarray(b)
            length = float(np.linalg.norm(pb - pa))
            if i < len(held) and (
                abs(held[i].length - length) > _RESIZE_M
                or abs(held[i].radius - r) > _RESIZE_M
            ):
                held[i].remove()
                held[i] = self._capsule(f"{prefix}/{i}", r, length, color, wireframe)
            elif i >= len(held):
                held.append(self._capsule(f"{prefix}/{i}", r, length, color, wireframe))
            held[i].place(pa, pb)
        while len(held) > len(capsules):
            held.pop().remove()

    def show_frame(self, frame: DebugFrame) -> None:
        """Draw one controller's frame (its arm, pairs, paths)."""
        arm = self._arms.setdefault(frame.arm, _Arm())
        self.d_safe, self.d_influence = frame.d_safe, frame.d_influence
        root = f"/arms/{frame.arm}"
        if "base" not in arm.nodes:
            arm.nodes["base"] = self.scene.add_frame(
                root, axes_length=0.1, axes_radius=0.004
            )
        x, y, z, qx, qy, qz, qw = frame.base
        arm.nodes["base"].position = (x, y, z)
        arm.nodes["base"].wxyz = (qw, qx, qy, qz)
        self._place_capsules(
            f"{root}/belief", arm.capsules, frame.capsules, _BELIEF, wireframe=False
        )
        self._pairs(root, arm, frame)
        self._paths(root, arm, frame)
        arm.last = frame
        self.frames += 1

    def show_truth(self, arm_name: str, scene: Scene) -> None:
        """Draw an emulator's true capsules (world frame) beside the belief."""
        arm = self._arms.setdefault(arm_name, _Arm())
        capsules = []
        for o in scene.obstacles:
            if o.shape is Shape.CAPSULE:
                axis = _rotate((o.orientation[3], *o.orientation[:3]), (0, 0, 1))
                half = o.size[1] * axis
                c = np.asarray(o.position)
                a, b = c - half, c + half
                capsules.append(
                    (
                        (float(a[0]), float(a[1]), float(a[2])),
                        (float(b[0]), float(b[1]), float(b[2])),
                        o.size[0],
                    )
                )
            elif o.shape is Shape.SPHERE:
                capsules.append((o.position, o.position, o.size[0]))
        self._place_capsules(
            f"/truth/{arm_name}", arm.truth, capsules, _TRUTH, wireframe=True
        )

    def _pairs(self, root: str, arm: _Arm, frame: DebugFrame) -> None:
        for label in arm.nodes.pop("labels", []):
            label.remove()
        old = arm.nodes.pop("pairs", None)
        if old is not None:
            old.remove()
        if not frame.pairs:
            return
        points = np.array([[p[0], p[1]] for p in frame.pairs], dtype=np.float64)
        colors = np.array(
            [
                [_SAFE, _SAFE] if d < frame.d_safe else [_NEAR, _NEAR]
                for _, _, d, _ in frame.pairs
            ],
            dtype=np.uint8,
        )
        arm.nodes["pairs"] = self.scene.add_line_segments(
            f"{root}/pairs", points, colors, thickness=0.006
        )
        arm.nodes["labels"] = [
            self.scene.add_label(f"{root}/pairs/d{i}", f"{d * 1e3:.0f} mm", position=pr)
            for i, (pr, _, d, _) in enumerate(frame.pairs[:4])
        ]

    def _paths(self, root: str, arm: _Arm, frame: DebugFrame) -> None:
        if frame.plan and "plan" not in arm.nodes and len(frame.plan) > 1:
            plan = np.asarray(frame.plan, dtype=np.float64)
            arm.nodes["plan"] = self.scene.add_line_segments(
                f"{root}/plan",
                np.stack([plan[:-1], plan[1:]], axis=1),
                _PLAN,
                thickness=0.004,
            )
        arm.trail.append(frame.tcp)
        del arm.trail[:-TRAIL_POINTS]
        if len(arm.trail) > 1:
            trail = np.asarray(arm.trail, dtype=np.float64)
            old = arm.nodes.pop("trail", None)
            if old is not None:
                old.remove()
            arm.nodes["trail"] = self.scene.add_line_segments(
                f"{root}/trail",
                np.stack([trail[:-1], trail[1:]], axis=1),
                _TRAIL,
                thickness=0.004,
            )
        if "ref" not in arm.nodes:
            arm.nodes["ref"] = self.scene.add_icosphere(
                f"{root}/ref", radius=0.012, color=_PLAN, subdivisions=2
            )
        arm.nodes["ref"].position = frame.reference

    # ------------------------------------------------------------ obstacles
    def _obstacle_nodes(self, o: Obstacle) -> list[Any]:
        name = f"/obstacles/{o.id}"
        nodes: list[Any] = []
        for suffix, grow, color, opacity in (
            ("body", 0.0, _OBSTACLE, None),
            ("safe", self.d_safe, _SAFE, 0.25),
            ("influence", self.d_influence, _INFLUENCE, 0.12),
        ):
            part = f"{name}/{suffix}"
            if o.shape is Shape.SPHERE:
                nodes.append(
                    self.scene.add_icosphere(
                        part, radius=o.size[0] + grow, color=color, opacity=opacity
                    )
                )
            elif o.shape is Shape.BOX:
                hx, hy, hz = o.size
                nodes.append(
                    self.scene.add_box(
                        part,
                        dimensions=(2 * (hx + grow), 2 * (hy + grow), 2 * (hz + grow)),
                        color=color,
                        opacity=opacity,
                    )
                )
            else:
                r, half = o.size[0] + grow, o.size[1]
                nodes.append(
                    self.scene.add_cylinder(
                        part, radius=r, height=2 * half, color=color, opacity=opacity
                    )
                )
                for end, z in (("a", -half), ("b", half)):
                    nodes.append(
                        self.scene.add_icosphere(
                            f"{part}/{end}",
                            radius=r,
                            color=color,
                            opacity=opacity,
                            position=(0.0, 0.0, z),
                            subdivisions=2,
                        )
                    )
        return nodes

    def show_obstacles(self, scene: Scene) -> None:
        """Draw the feed's scene: obstacles, shells, velocity arrows."""
        seen = set()
        for o in scene.obstacles:
            seen.add(o.id)
            held = self._obstacles.get(o.id)
            if held is None or held[0].shape is not o.shape or held[0].size != o.size:
                if held is not None:
                    for node in held[1]:
                        node.remove()
                held = (o, self._obstacle_nodes(o))
            self._obstacles[o.id] = (o, held[1])
            qx, qy, qz, qw = o.orientation
            for node in held[1]:
                if node.name.endswith(("/a", "/b")):
                    continue  # capsule ends ride on their cylinder
                node.position = o.position
                node.wxyz = (qw, qx, qy, qz)
        for oid in [k for k in self._obstacles if k not in seen]:
            for node in self._obstacles.pop(oid)[1]:
                node.remove()
        if self._arrows is not None:
            self._arrows.remove()
            self._arrows = None
        moving = [o for o in scene.obstacles if o.speed > _MOVING_M_S]
        if moving:
            points = np.array(
                [
                    [
                        o.position,
                        np.asarray(o.position)
                        + ARROW_HORIZON_S * np.asarray(o.velocity),
                    ]
                    for o in moving
                ],
                dtype=np.float64,
            )
            self._arrows = self.scene.add_arrows(
                "/obstacles/velocity",
                points,
                _OBSTACLE,
                shaft_radius=0.005,
                head_radius=0.012,
                head_length=0.03,
            )
        self._feed = f"{scene.source or 'feed'}, {len(scene.obstacles)} obstacles"
        self.scenes += 1

    # ------------------------------------------------------------ status
    def show_status(self) -> None:
        """Refresh the status panel from the newest frame of every arm."""
        frames = [a.last for a in self._arms.values() if a.last is not None]
        if frames:
            self._status.content = status_markdown(frames, self._feed)
