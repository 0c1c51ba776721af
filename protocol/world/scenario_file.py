r"""Reading scenario and cell TOML files: one validating reader for both.

The models (:mod:`protocol.world.scenario`, :mod:`protocol.world.cell`) are pure
data and maths; this module turns the files users write into them, and refuses what is
wrong with an error that names the file and the dotted key
(``case2.toml: obstacles[1].speed: must be > 0, got 0``). The format is
documented for users in ``protocol/world/scenarios/FORMAT.md``; the shipped files
live beside it (cells in ``protocol/world/scenarios/cells/``) and load by bare name.

Pure (stdlib only: no numpy or clocks; the only I/O is reading the files),
like the rest of :mod:`protocol`.
"""

from __future__ import annotations

import difflib
import enum
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any, Final, TypeVar

from protocol.wire.obstacles import (
    MAX_COORDINATE_M,
    SIZE_FIELDS,
    Quaternion,
    Shape,
    Vec3,
)
from protocol.world.cell import (
    MAX_ANGLE_DEG,
    MAX_ARM_NAME_LENGTH,
    MAX_ARMS,
    MAX_CAPSULES_PER_ARM,
    BasePose,
    Cell,
    CellArm,
)
from protocol.world.robots import get_description
from protocol.world.scenario import (
    DEFAULT_FEED_RATE_HZ,
    FEED_RATE_MAX_HZ,
    FEED_RATE_MIN_HZ,
    MAX_DURATION_S,
    MAX_NAME_LENGTH,
    Motion,
    MotionKind,
    ObstacleSpec,
    PeriodicMotion,
    Profile,
    Scenario,
    StaticMotion,
    Task,
    TaskKind,
    WaypointMotion,
)

__all__ = [
    "CellError",
    "ScenarioError",
    "list_scenarios",
    "load_cell",
    "load_scenario",
    "parse_cell",
    "parse_scenario",
]

_SHIPPED_PACKAGE: Final = "protocol.world"
_SCENARIO_DIR: Final = "scenarios"
_CELL_DIR: Final = "scenarios/cells"
_SUFFIX: Final = ".toml"
_QUATERNION_TOLERANCE: Final = 1e-3
"""Quaternions within this of unit norm are normalised; others are refused."""
_IDENTITY: Final[Quaternion] = (0.0, 0.0, 0.0, 1.0)
_MAX_ID: Final = 2**31
_START: Final = "start"
_ARM_NAME: Final = re.compile(r"[A-Za-z0-9_-]+")
_E = TypeVar("_E", bound=enum.StrEnum)


class ScenarioError(ValueError):
    """A scenario that cannot be loaded, naming the file and the dotted key.

    Attributes:
        source: The file (path, or ``<string>`` for text) at fault.
        key: The dotted key at fault (``obstacles[1].speed``), or ``None``
            when the file as a whole is (unreadable, not TOML, unknown name).
        reason: What is wrong.
    """

    def __init__(self, source: str, key: str | None, reason: str) -> None:
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {reason}")
        self.source = source
        self.key = key
        self.reason = reason


class CellError(ScenarioError):
    """A cell file that cannot be loaded, naming the file and the dotted key.

    A :class:`ScenarioError` (a cell is a scenario of several arms), with the
    same ``source``, ``key`` (e.g. ``arms[1].base_position``) and ``reason``.
    """


# ------------------------------------------------------------------ files
def _looks_like_path(text: str) -> bool:
    return text.endswith(_SUFFIX) or "/" in text or "\\" in text


def _shipped_dir(subdir: str) -> Traversable:
    """The directory of the shipped files ``protocol/<subdir>``."""
    return resources.files(_SHIPPED_PACKAGE).joinpath(subdir)


def _decode(data: bytes, source: str, error: type[ScenarioError]) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(source, None, f"not UTF-8 text: {exc}") from None


def _read_path(path: Path, error: type[ScenarioError]) -> str:
    """The UTF-8 text of ``path``, or ``error`` naming it."""
    source = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(source, None, f"cannot read: {exc}") from None
    return _decode(data, source, error)


def _parse_toml(text: str, source: str, error: type[ScenarioError]) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(source, None, f"not valid TOML: {exc}") from None


# ------------------------------------------------------------------ scenarios
def list_scenarios() -> list[str]:
    """Names of the shipped scenarios (load them by name), sorted."""
    names = [
        entry.name[: -len(_SUFFIX)]
        for entry in _shipped_dir(_SCENARIO_DIR).iterdir()
        if entry.name.endswith(_SUFFIX) and entry.is_file()
    ]
    return sorted(names)


def load_scenario(name_or_path: str) -> Scenario:
    """Load a scenario by shipped name (``"case2"``) or from a file path.

    Args:
        name_or_path: A bare name from :func:`list_scenarios`, or the path of
            a TOML file (anything ending in ``.toml`` or holding a ``/``).

    Returns:
        The validated scenario; ``source_path`` says where it came from.

    Raises:
        ScenarioError: The name is unknown, the file cannot be read, is not
            TOML, or a value is invalid (the error names the dotted key).
    """
    if _looks_like_path(name_or_path):
        path = Path(name_or_path)
        source = str(path)
        stem = path.stem
        text = _read_path(path, ScenarioError)
    else:
        entry = _shipped_dir(_SCENARIO_DIR).joinpath(name_or_path + _SUFFIX)
        if not entry.is_file():
            known = ", ".join(list_scenarios())
            raise ScenarioError(
                name_or_path,
                None,
                f"no shipped scenario of that name (shipped: {known}); "
                "give a path to load your own file",
            )
        source = str(entry)
        stem = name_or_path
        text = _decode(entry.read_bytes(), source, ScenarioError)
    return parse_scenario(text, source=source, default_name=stem, source_path=source)


def parse_scenario(
    text: str,
    *,
    source: str = "<string>",
    default_name: str = "scenario",
    source_path: str | None = None,
) -> Scenario:
    """Parse and validate scenario TOML text.

    Args:
        text: The TOML document (format: ``protocol/world/scenarios/FORMAT.md``).
        source: What to call the text in errors (a path).
        default_name: The name when the document sets none.
        source_path: Stored as :attr:`Scenario.source_path`.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: The text is not TOML or a value is invalid.
    """
    document = _parse_toml(text, source, ScenarioError)
    return _ScenarioReader(source).scenario(document, default_name, source_path)


# ------------------------------------------------------------------ cells
def load_cell(name_or_path: str) -> Cell:
    """Load a cell by shipped name (``"two_arm_cell"``) or from a file path.

    Args:
        name_or_path: A bare name of a file in ``protocol/world/scenarios/cells/``,
            or the path of a TOML file (anything ending in ``.toml`` or holding a
            ``/``).

    Returns:
        The validated cell; arm scenarios given as relative paths are read
        relative to the cell file.

    Raises:
        CellError: The name is unknown, a file cannot be read, is not TOML, or
            a value is invalid (the error names the dotted key).
    """
    if _looks_like_path(name_or_path):
        path = Path(name_or_path)
    else:
        path = Path(str(_shipped_dir(_CELL_DIR))) / (name_or_path + _SUFFIX)
        if not path.is_file():
            raise CellError(
                name_or_path,
                None,
                "no shipped cell of that name; give a path to load your own file",
            )
    source = str(path)
    return parse_cell(
        _read_path(path, CellError),
        source=source,
        default_name=path.stem,
        source_path=source,
        base_dir=path.parent,
    )


def parse_cell(
    text: str,
    *,
    source: str = "<string>",
    default_name: str = "cell",
    source_path: str | None = None,
    base_dir: Path | None = None,
) -> Cell:
    """Parse and validate cell TOML text.

    Args:
        text: The TOML document (format: ``protocol/world/scenarios/FORMAT.md``).
        source: What to call the text in errors (a path).
        default_name: The name when the document sets none.
        source_path: Stored as :attr:`Cell.source_path`.
        base_dir: Where relative arm scenario paths are read from; None = the
            working directory.

    Returns:
        The validated cell.

    Raises:
        CellError: The text is not TOML or a value is invalid.
    """
    document = _parse_toml(text, source, CellError)
    return _CellReader(source, base_dir).cell(document, default_name, source_path)


# ------------------------------------------------------------------ readers
class _Reader:
    """Validating accessors that name the file and dotted key on failure.

    Subclasses set :attr:`error`, the exception their failures raise.
    """

    error: type[ScenarioError] = ScenarioError

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str | None, reason: str) -> ScenarioError:
        return self.error(self.source, key, reason)

    def keys(self, table: Mapping[str, Any], allowed: Sequence[str], at: str) -> None:
        for key in table:
            if key not in allowed:
                hint = difflib.get_close_matches(key, allowed, n=1)
                suggestion = f"; did you mean {hint[0]!r}?" if hint else ""
                known = ", ".join(allowed)
                raise self.fail(
                    f"{at}{key}", f"unknown key (known here: {known}){suggestion}"
                )

    def required(self, table: Mapping[str, Any], key: str, at: str) -> Any:
        if key not in table:
            raise self.fail(f"{at}{key}", "missing")
        return table[key]

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {value!r}")
        return value


_TOP_KEYS: Final = (
    "name",
    "description",
    "robot",
    "q0",
    "duration_s",
    "feed_rate_hz",
    "feed_freeze",
    "task",
    "obstacles",
)
_LINE_KEYS: Final = ("kind", "start", "end", "offset", "duration_s", "profile")
_HOLD_KEYS: Final = ("kind", "position")
_OBSTACLE_KEYS: Final = ("id", "shape", "orientation", "motion")
_MOTION_KEYS: Final[dict[MotionKind, tuple[str, ...]]] = {
    MotionKind.STATIC: ("position",),
    MotionKind.WAYPOINTS: ("points", "speed", "loop", "ping_pong", "start_time_s"),
    MotionKind.PERIODIC: ("centre", "amplitude", "period_s", "phase"),
}


class _ScenarioReader(_Reader):
    """The accessors and the document structure of a scenario file."""

    def number(
        self,
        value: Any,
        key: str,
        *,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"must be a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {value!r}")
        if low is not None and (x <= low if low_open else x < low):
            relation = ">" if low_open else ">="
            raise self.fail(key, f"must be {relation} {low:g}, got {x:g}")
        if high is not None and x > high:
            raise self.fail(key, f"must be <= {high:g}, got {x:g}")
        return x

    def integer(self, value: Any, key: str, low: int, high: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if not low <= value < high:
            raise self.fail(key, f"must be in [{low}, {high}), got {value}")
        return value

    def boolean(self, value: Any, key: str) -> bool:
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def numbers(self, value: Any, key: str, n: int | None = None) -> list[float]:
        if not isinstance(value, list):
            raise self.fail(key, f"must be an array of numbers, got {value!r}")
        if n is not None and len(value) != n:
            raise self.fail(key, f"must have {n} numbers, got {len(value)}")
        return [self.number(x, f"{key}[{i}]") for i, x in enumerate(value)]

    def point(self, value: Any, key: str) -> Vec3:
        """A position [m] within the schema's coordinate range."""
        x, y, z = self.numbers(value, key, 3)
        for i, c in enumerate((x, y, z)):
            if abs(c) > MAX_COORDINATE_M:
                raise self.fail(f"{key}[{i}]", f"beyond {MAX_COORDINATE_M:g} m: {c:g}")
        return (x, y, z)

    def point_or_start(self, value: Any, key: str) -> Vec3 | None:
        if value == _START:
            return None
        if isinstance(value, str):
            raise self.fail(key, f'must be "start" or [x, y, z], got {value!r}')
        return self.point(value, key)

    def quaternion(self, value: Any, key: str) -> Quaternion:
        qx, qy, qz, qw = self.numbers(value, key, 4)
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if abs(norm - 1.0) > _QUATERNION_TOLERANCE:
            raise self.fail(
                key, f"must be a unit quaternion [x, y, z, w], norm is {norm:.6g}"
            )
        return (qx / norm, qy / norm, qz / norm, qw / norm)

    def enum_value(self, kind: type[_E], value: Any, key: str) -> _E:
        try:
            return kind(value)
        except ValueError:
            known = ", ".join(f'"{m.value}"' for m in kind)
            raise self.fail(key, f"must be one of {known}, got {value!r}") from None

    # ---------------------------------------------------------- document
    def scenario(
        self,
        doc: Mapping[str, Any],
        default_name: str,
        source_path: str | None,
    ) -> Scenario:
        self.keys(doc, _TOP_KEYS, "")
        name = self.string(doc.get("name", default_name), "name")
        if not 0 < len(name) <= MAX_NAME_LENGTH:
            raise self.fail("name", f"must be 1 to {MAX_NAME_LENGTH} characters")
        description = self.string(doc.get("description", ""), "description")
        robot = self.string(doc.get("robot", "ur5e"), "robot")
        try:
            robot_description = get_description(robot)
        except KeyError as exc:
            raise self.fail("robot", str(exc.args[0])) from None
        q0_values = self.numbers(self.required(doc, "q0", ""), "q0")
        dof = robot_description.dof
        if len(q0_values) != dof:
            raise self.fail("q0", f"has {len(q0_values)} joints, the {robot} has {dof}")
        for i, q in enumerate(q0_values):
            low, high = robot_description.q_min[i], robot_description.q_max[i]
            if not low <= q <= high:
                raise self.fail(
                    f"q0[{i}]", f"{q:g} rad is outside the limits [{low:g}, {high:g}]"
                )
        duration_s = self.number(
            self.required(doc, "duration_s", ""),
            "duration_s",
            low=0.0,
            low_open=True,
            high=MAX_DURATION_S,
        )
        rate = self.number(
            doc.get("feed_rate_hz", DEFAULT_FEED_RATE_HZ),
            "feed_rate_hz",
            low=FEED_RATE_MIN_HZ,
            high=FEED_RATE_MAX_HZ,
        )
        freeze: tuple[float, float] | None = None
        if "feed_freeze" in doc:
            at_s, for_s = self.numbers(doc["feed_freeze"], "feed_freeze", 2)
            if not (0.0 <= at_s < duration_s and 0.0 < for_s <= MAX_DURATION_S):
                raise self.fail(
                    "feed_freeze",
                    f"[at_s, for_s] needs 0 <= at_s < duration_s ({duration_s:g}) "
                    f"and for_s > 0, got [{at_s:g}, {for_s:g}]",
                )
            freeze = (at_s, for_s)
        task_doc = doc.get("task", {"kind": TaskKind.HOLD.value})
        if not isinstance(task_doc, dict):
            raise self.fail("task", "must be a table ([task])")
        task = self.task(task_doc, duration_s)
        obstacles_doc = doc.get("obstacles", [])
        if not isinstance(obstacles_doc, list):
            raise self.fail("obstacles", "must be an array of tables ([[obstacles]])")
        obstacles = tuple(
            self.obstacle(item, f"obstacles[{i}]")
            for i, item in enumerate(obstacles_doc)
        )
        seen: dict[int, int] = {}
        for i, spec in enumerate(obstacles):
            if spec.id in seen:
                raise self.fail(
                    f"obstacles[{i}].id",
                    f"id {spec.id} is already used by obstacles[{seen[spec.id]}]",
                )
            seen[spec.id] = i
        return Scenario(
            name=name,
            description=description,
            robot=robot_description.name,
            q0=tuple(q0_values),
            duration_s=duration_s,
            task=task,
            obstacles=obstacles,
            feed_rate_hz=rate,
            feed_freeze=freeze,
            source_path=source_path,
        )

    def task(self, doc: Mapping[str, Any], scenario_duration_s: float) -> Task:
        kind = self.enum_value(
            TaskKind, self.required(doc, "kind", "task."), "task.kind"
        )
        if kind is TaskKind.HOLD:
            self.keys(doc, _HOLD_KEYS, "task.")
            position = self.point_or_start(doc.get("position", _START), "task.position")
            return Task(TaskKind.HOLD, scenario_duration_s, start=position)
        self.keys(doc, _LINE_KEYS, "task.")
        start = self.point_or_start(doc.get("start", _START), "task.start")
        if ("end" in doc) == ("offset" in doc):
            raise self.fail("task.end", "give exactly one of end and offset")
        end = self.point(doc["end"], "task.end") if "end" in doc else None
        offset = self.point(doc["offset"], "task.offset") if "offset" in doc else None
        if offset is not None and math.sqrt(sum(c * c for c in offset)) == 0.0:
            raise self.fail("task.offset", 'a line of zero length; use kind = "hold"')
        if end is not None and start is not None and end == start:
            raise self.fail("task.end", 'a line of zero length; use kind = "hold"')
        duration_s = self.number(
            doc.get("duration_s", scenario_duration_s),
            "task.duration_s",
            low=0.0,
            low_open=True,
            high=MAX_DURATION_S,
        )
        profile = self.enum_value(
            Profile, doc.get("profile", Profile.QUINTIC.value), "task.profile"
        )
        return Task(TaskKind.LINE, duration_s, start, end, offset, profile)

    def obstacle(self, doc: Any, at: str) -> ObstacleSpec:
        if not isinstance(doc, dict):
            raise self.fail(at, "must be a table ([[obstacles]])")
        prefix = f"{at}."
        oid = self.integer(self.required(doc, "id", prefix), f"{at}.id", 0, _MAX_ID)
        shape = self.enum_value(
            Shape, self.required(doc, "shape", prefix), f"{at}.shape"
        )
        motion_kind = self.enum_value(
            MotionKind, self.required(doc, "motion", prefix), f"{at}.motion"
        )
        size_keys = SIZE_FIELDS[shape]
        self.keys(doc, _OBSTACLE_KEYS + size_keys + _MOTION_KEYS[motion_kind], prefix)
        size = tuple(
            self.number(
                self.required(doc, key, prefix),
                f"{at}.{key}",
                low=0.0,
                low_open=True,
                high=MAX_COORDINATE_M,
            )
            for key in size_keys
        )
        orientation = (
            self.quaternion(doc["orientation"], f"{at}.orientation")
            if "orientation" in doc
            else _IDENTITY
        )
        motion = self.motion(motion_kind, doc, at)
        return ObstacleSpec(oid, shape, size, orientation, motion)

    def motion(self, kind: MotionKind, doc: Mapping[str, Any], at: str) -> Motion:
        prefix = f"{at}."
        if kind is MotionKind.STATIC:
            position = self.point(
                self.required(doc, "position", prefix), f"{at}.position"
            )
            return StaticMotion(position)
        if kind is MotionKind.WAYPOINTS:
            return self.waypoints(doc, at)
        centre = self.point(self.required(doc, "centre", prefix), f"{at}.centre")
        amplitude = self.point(
            self.required(doc, "amplitude", prefix), f"{at}.amplitude"
        )
        period_s = self.number(
            self.required(doc, "period_s", prefix),
            f"{at}.period_s",
            low=0.0,
            low_open=True,
            high=MAX_DURATION_S,
        )
        phase_value = doc.get("phase", 0.0)
        phase: Vec3
        if isinstance(phase_value, list):
            p = self.numbers(phase_value, f"{at}.phase", 3)
            phase = (p[0], p[1], p[2])
        else:
            p0 = self.number(phase_value, f"{at}.phase")
            phase = (p0, p0, p0)
        for i in range(3):
            extreme = abs(centre[i]) + abs(amplitude[i])
            if extreme > MAX_COORDINATE_M:
                raise self.fail(
                    f"{at}.amplitude[{i}]",
                    f"centre + amplitude reaches {extreme:g} m, beyond "
                    f"{MAX_COORDINATE_M:g} m",
                )
        motion = PeriodicMotion(centre, amplitude, period_s, phase)
        if motion.max_speed > MAX_COORDINATE_M:
            raise self.fail(
                f"{at}.period_s",
                f"the obstacle would reach {motion.max_speed:g} m/s, beyond "
                f"{MAX_COORDINATE_M:g} m/s",
            )
        return motion

    def waypoints(self, doc: Mapping[str, Any], at: str) -> WaypointMotion:
        prefix = f"{at}."
        raw = self.required(doc, "points", prefix)
        if not isinstance(raw, list) or len(raw) < 2:  # noqa: PLR2004
            raise self.fail(
                f"{at}.points", "must be an array of at least two [x, y, z] points"
            )
        points = tuple(self.point(p, f"{at}.points[{i}]") for i, p in enumerate(raw))
        for i in range(1, len(points)):
            if points[i] == points[i - 1]:
                raise self.fail(
                    f"{at}.points[{i}]", "repeats the point before it (zero-length)"
                )
        speed = self.number(
            self.required(doc, "speed", prefix),
            f"{at}.speed",
            low=0.0,
            low_open=True,
            high=MAX_COORDINATE_M,
        )
        loop = self.boolean(doc.get("loop", False), f"{at}.loop")
        ping_pong = self.boolean(doc.get("ping_pong", False), f"{at}.ping_pong")
        if loop and ping_pong:
            raise self.fail(f"{at}.ping_pong", "loop and ping_pong exclude each other")
        start_time_s = self.number(
            doc.get("start_time_s", 0.0),
            f"{at}.start_time_s",
            low=0.0,
            high=MAX_DURATION_S,
        )
        return WaypointMotion(points, speed, loop, ping_pong, start_time_s)


_CELL_KEYS: Final = ("name", "description", "arms")
_ARM_KEYS: Final = ("name", "scenario", "base_position", "base_rpy_deg")


class _CellReader(_Reader):
    """The document structure of a cell file; arm scenarios load as files."""

    error = CellError

    def __init__(self, source: str, base_dir: Path | None) -> None:
        super().__init__(source)
        self.base_dir = base_dir

    def name(self, value: Any, key: str) -> str:
        text = self.string(value, key)
        if not (0 < len(text) <= MAX_ARM_NAME_LENGTH and _ARM_NAME.fullmatch(text)):
            raise self.fail(
                key,
                f"must be 1 to {MAX_ARM_NAME_LENGTH} letters, digits, '_' or '-' "
                f"(a zenoh key chunk), got {text!r}",
            )
        return text

    def vector(self, value: Any, key: str, limit: float, unit: str) -> Vec3:
        if not isinstance(value, list) or len(value) != 3:  # noqa: PLR2004
            raise self.fail(key, f"must be an array of 3 numbers, got {value!r}")
        out = []
        for i, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise self.fail(f"{key}[{i}]", f"must be a number, got {x!r}")
            f = float(x)
            if not math.isfinite(f) or abs(f) > limit:
                raise self.fail(
                    f"{key}[{i}]", f"must be finite and within ±{limit:g} {unit}"
                )
            out.append(f)
        return (out[0], out[1], out[2])

    def scenario(self, value: Any, key: str) -> Scenario:
        ref = self.string(value, key)
        if _looks_like_path(ref):
            path = Path(ref)
            if not path.is_absolute() and self.base_dir is not None:
                path = self.base_dir / path
            ref = str(path)
        try:
            scenario = load_scenario(ref)
        except ScenarioError as exc:
            raise self.fail(key, str(exc)) from None
        if scenario.obstacles:
            raise self.fail(
                key,
                f"scenario {scenario.name} has {len(scenario.obstacles)} obstacles; "
                "a cell's arm scenarios must have none (the other arms are the "
                "obstacles; shared world obstacles are not supported yet)",
            )
        return scenario

    def cell(
        self, doc: Mapping[str, Any], default_name: str, source_path: str | None
    ) -> Cell:
        self.keys(doc, _CELL_KEYS, "")
        name = self.name(doc.get("name", default_name), "name")
        description = self.string(doc.get("description", ""), "description")
        arms_doc = self.required(doc, "arms", "")
        if not isinstance(arms_doc, list) or not arms_doc:
            raise self.fail("arms", "must be an array of one or more tables ([[arms]])")
        if len(arms_doc) > MAX_ARMS:
            raise self.fail("arms", f"{len(arms_doc)} arms exceed {MAX_ARMS}")
        arms: list[CellArm] = []
        for i, item in enumerate(arms_doc):
            at = f"arms[{i}]"
            if not isinstance(item, dict):
                raise self.fail(at, "must be a table ([[arms]])")
            self.keys(item, _ARM_KEYS, f"{at}.")
            arm_name = self.name(self.required(item, "name", f"{at}."), f"{at}.name")
            for other in arms:
                if other.name == arm_name:
                    raise self.fail(
                        f"{at}.name",
                        f"{arm_name!r} is already used by arms[{other.index}]",
                    )
            scenario = self.scenario(
                self.required(item, "scenario", f"{at}."), f"{at}.scenario"
            )
            position = self.vector(
                item.get("base_position", [0.0, 0.0, 0.0]),
                f"{at}.base_position",
                MAX_COORDINATE_M,
                "m",
            )
            rpy = self.vector(
                item.get("base_rpy_deg", [0.0, 0.0, 0.0]),
                f"{at}.base_rpy_deg",
                MAX_ANGLE_DEG,
                "deg",
            )
            capsules = len(get_description(scenario.robot).capsules)
            if capsules > MAX_CAPSULES_PER_ARM:  # pragma: no cover (no such robot)
                raise self.fail(f"{at}.scenario", f"{capsules} capsules is too many")
            arms.append(CellArm(arm_name, i, scenario, BasePose(position, rpy)))
        return Cell(name, description, tuple(arms), source_path)
