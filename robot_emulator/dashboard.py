r"""The pure logic of UR's Dashboard Server (TCP 29999): one line in, one line out.

Sources:
    * docs/protocol.md, "Dashboard server" (commands clients actually use) and
      "ur-rtde: control interface" (what SDU ur_rtde's
      ``RTDEControlInterface`` reads at startup).
    * URCL ``src/ur/dashboard_client_implementation_g5.cpp``: the response
      regexes in ``g_command_list`` and the follow-up polls (``power on`` waits
      for ``Robotmode: (IDLE|RUNNING)``, ``load`` waits for
      ``STOPPED <file name>``, ``isProgramSaved`` is parsed with
      ``(false|true) (.*\.urp)``).
    * URCL ``include/ur_client_library/ur/datatypes.h`` for the robot-mode,
      safety-mode and safety-status names.

Theory of operation
-------------------
The I/O layer sends :meth:`DashboardSession.welcome` on accept, then feeds each
received line to :meth:`DashboardSession.handle_line` and writes the reply it
returns. Every reply is exactly one line ending in ``"\n"`` (never ``"\r"``:
ur_rtde checks ``get serial number`` with ``isNumber`` and would fail on it).
After ``quit`` the session is :attr:`~DashboardSession.closed` and the I/O layer
closes the socket. The session holds no clock and no robot state of its own:
everything it reports comes from a :class:`DashboardBackend`, and everything a
command changes is delegated to it, including any timing rule (for example
"no unlock within 5 s of a protective stop", which needs a clock).

Commands are matched case-insensitively (UR's Dashboard Server manual: commands
are case-insensitive) after stripping leading and trailing whitespace, which
also removes the ``"\r"`` of a CRLF client; runs of inner whitespace count as
one space. Arguments (``load``, ``popup``, ``addToLog``) keep their case.

Unverified wording (decided here, not seen from a real controller):
    * the unknown-command reply ``could not understand: '<cmd>'``;
    * ``No program loaded`` and ``File not found: <x>`` (UR's manual lists them;
      the exact spelling was not checked against a live robot);
    * ``isProgramSaved`` answering ``false <unnamed>`` when nothing is loaded,
      and ``true <file name>`` otherwise (the emulator never edits programs);
    * ``programState`` naming the loaded program by its file name (URCL polls
      for ``STOPPED <file name>`` after ``load``), ``<unnamed>`` when none;
    * ``version`` answering the full ``5.11.1.108318``: URCL's regex
      ``(\d\.\d\.\d\.\d)`` would only match single-digit fields, which no
      e-Series build has, so URCL's pattern is taken as a URCL bug;
    * ``load installation <x>`` and other commands this module does not serve
      answer ``could not understand`` rather than pretending to succeed.
"""

from __future__ import annotations

import enum
import posixpath
import re
from collections.abc import Callable
from functools import partial
from typing import Final, Protocol

from protocol.rtde.emulator_dashboard import (
    EMULATOR_PREFIX,
    IDENTIFY_COMMAND,
    IDENTITY_REPLY,
)
from protocol.rtde.robot_status import SAFETY_STATUS_LAST, RobotMode, SafetyMode

__all__ = [
    "NO_PROGRAM_NAME",
    "ROBOT_MODE_NAMES",
    "SAFETY_MODE_NAMES",
    "SAFETY_STATUS_NAMES",
    "WELCOME",
    "DashboardBackend",
    "DashboardSession",
    "EmulatorEvent",
]

WELCOME: Final = "Connected: Universal Robots Dashboard Server\n"
"""The line the server sends on accept (URCL and SDU both read one line first)."""

NO_PROGRAM_NAME: Final = "<unnamed>"
"""How ``programState`` and ``isProgramSaved`` name a missing program."""

ROBOT_MODE_NAMES: Final[dict[int, str]] = {m.value: m.name for m in RobotMode}
"""UR's ``robot_mode`` enum (URCL ``datatypes.h RobotMode``)."""

SAFETY_STATUS_NAMES: Final[dict[int, str]] = {
    m.value: m.name for m in SafetyMode if m <= SAFETY_STATUS_LAST
}
"""UR's ``safety_status`` enum, 5.4+ (URCL ``datatypes.h SafetyStatus``)."""

SAFETY_MODE_NAMES: Final[dict[int, str]] = {m.value: m.name for m in SafetyMode}
"""UR's ``safety_mode`` enum (URCL ``datatypes.h SafetyMode``; 21 is unused)."""

# Commands ``emulator <event>`` (protocol.rtde.emulator_dashboard) exist on the
# emulator only (a real Dashboard Server answers ``could not understand``): they
# raise what a real cell raises and the emulator cannot see, so that each robot
# stop has a test; ``emulator identify`` tells the emulator from a real arm.


class EmulatorEvent(enum.StrEnum):
    """What ``emulator <event>`` makes happen (emulator-only)."""

    PROTECTIVE_STOP = "protective stop"
    """The arm's safety system stops it (as on a force limit or a collision)."""
    SAFEGUARD_STOP = "safeguard stop"
    """A safeguard input opens (light curtain, door)."""
    SAFEGUARD_RESET = "safeguard reset"
    """The safeguard input closes again."""
    EMERGENCY_STOP = "emergency stop"
    """The emergency-stop button is pressed."""
    EMERGENCY_RELEASE = "emergency release"
    """The emergency-stop button is released."""
    LOCAL_CONTROL = "local control"
    """The pendant switches to Local control (the script port refuses programs)."""
    REMOTE_CONTROL = "remote control"
    """The pendant switches back to Remote control."""


_UNLOCK_REFUSED: Final = (
    "Cannot unlock protective stop until 5s after occurrence. "
    "Always inspect cause of protective stop before unlocking"
)

_LINE_BREAKS: Final = re.compile(r"[\r\n]")
_COMMAND_WITH_ARGUMENT: Final = re.compile(r"(?P<head>\S+)(?:\s+(?P<arg>.*))?")


class DashboardBackend(Protocol):
    """The robot a :class:`DashboardSession` reports on and acts upon.

    The emulator's app implements it. Plain attributes satisfy the read-only
    properties. Methods are called synchronously while a reply is composed;
    each one only has to *start* the change (a real robot answers
    ``Powering on`` at once and reaches ``IDLE`` later; clients poll
    ``robotmode``).
    """

    @property
    def polyscope_version(self) -> tuple[int, int, int, int]:
        """Major, minor, bugfix, build, e.g. ``(5, 11, 1, 108318)``."""
        ...

    @property
    def polyscope_build_date(self) -> str:
        """Build date as PolyScope prints it, e.g. ``"Mar 22 2021"``."""
        ...

    @property
    def serial_number(self) -> str:
        """Digits only (ur_rtde checks ``isNumber``, URCL expects ``20…``)."""
        ...

    @property
    def robot_model(self) -> str:
        """E.g. ``"UR5e"`` (URCL expects ``UR…``)."""
        ...

    @property
    def robot_mode(self) -> int:
        """A key of :data:`ROBOT_MODE_NAMES` (3 POWER_OFF, 5 IDLE, 7 RUNNING…)."""
        ...

    @property
    def safety_mode(self) -> int:
        """A key of :data:`SAFETY_MODE_NAMES` (1 NORMAL, 3 PROTECTIVE_STOP…)."""
        ...

    @property
    def safety_status(self) -> int:
        """A key of :data:`SAFETY_STATUS_NAMES`."""
        ...

    @property
    def program_running(self) -> bool:
        """A program is executing (False while it is paused)."""
        ...

    @property
    def program_paused(self) -> bool:
        """A program is paused."""
        ...

    @property
    def loaded_program(self) -> str | None:
        """Path of the loaded program, e.g. ``"/programs/x.urp"``; None if none."""
        ...

    @property
    def remote_control(self) -> bool:
        """The pendant is in remote-control mode."""
        ...

    @property
    def operational_mode(self) -> str:
        """``"NONE"``, ``"MANUAL"`` or ``"AUTOMATIC"``."""
        ...

    def power_on(self) -> None:
        """Start powering the arm on (robot mode 3 → 5)."""
        ...

    def power_off(self) -> None:
        """Start powering the arm off (→ robot mode 3)."""
        ...

    def brake_release(self) -> None:
        """Start releasing the brakes (→ robot mode 7, powering on first if off)."""
        ...

    def play(self) -> bool:
        """Start or resume the loaded program; False if it cannot run."""
        ...

    def stop(self) -> None:
        """Stop the running program, if any."""
        ...

    def pause(self) -> bool:
        """Pause the running program; False if none is running."""
        ...

    def unlock_protective_stop(self) -> bool:
        """Release a protective stop; False if refused.

        A real controller refuses within 5 s of the stop (UR's reply text says
        so); the backend owns the clock, so it applies that rule.
        """
        ...

    def load_program(self, name: str) -> bool:
        """Load the program file ``name``; False if it does not exist."""
        ...

    def log(self, message: str) -> None:
        """Add ``message`` to the robot's log (``addToLog``)."""
        ...

    def show_popup(self, text: str) -> None:
        """Show a popup with ``text`` on the pendant (``popup``)."""
        ...

    def close_popup(self) -> None:
        """Close the popup opened by ``popup``."""
        ...

    def close_safety_popup(self) -> None:
        """Close a safety popup."""
        ...

    def restart_safety(self) -> None:
        """Restart the safety system (the arm ends up in POWER_OFF)."""
        ...

    def shutdown(self) -> None:
        """Shut the controller down (``shutdown``)."""
        ...

    def emulator_trigger(self, event: EmulatorEvent) -> None:
        """Make ``event`` happen (``emulator <event>``; the emulator only)."""
        ...


def _enum_name(table: dict[int, str], value: int, what: str) -> str:
    try:
        return table[value]
    except KeyError:
        raise ValueError(f"backend reported an unknown {what} {value!r}") from None


def _bool(value: bool) -> str:
    return "true" if value else "false"


def _do(action: Callable[[], None], reply: str) -> str:
    action()
    return reply


class DashboardSession:
    """One client connection to the Dashboard Server, without the socket.

    Args:
        backend: The robot to report on and act upon.

    Attributes:
        closed: True once the client sent ``quit``; the I/O layer should then
            close the connection and call nothing more.
    """

    def __init__(self, backend: DashboardBackend) -> None:
        self._backend = backend
        self.closed = False
        b = backend
        # Commands without an argument, as lower case with single spaces.
        self._simple: dict[str, Callable[[], str]] = {
            "robotmode": self._robot_mode,
            "safetymode": self._safety_mode,
            "safetystatus": self._safety_status,
            "programstate": self._program_state,
            "running": lambda: "Program running: " + _bool(b.program_running),
            "get loaded program": self._loaded_program,
            "play": self._play,
            "stop": self._stop,
            "pause": self._pause,
            "power on": partial(_do, b.power_on, "Powering on"),
            "power off": partial(_do, b.power_off, "Powering off"),
            "brake release": partial(_do, b.brake_release, "Brake releasing"),
            "unlock protective stop": self._unlock_protective_stop,
            "close safety popup": partial(
                _do, b.close_safety_popup, "closing safety popup"
            ),
            "close popup": partial(_do, b.close_popup, "closing popup"),
            "is in remote control": lambda: _bool(b.remote_control),
            "polyscopeversion": self._polyscope_version,
            "version": self._version,
            "get serial number": lambda: b.serial_number,
            "get robot model": lambda: b.robot_model,
            "get operational mode": lambda: b.operational_mode,
            "isprogramsaved": self._is_program_saved,
            "quit": self._quit,
            "shutdown": partial(_do, b.shutdown, "Shutting down"),
            "restart safety": partial(_do, b.restart_safety, "Restarting safety"),
        }
        self._simple[IDENTIFY_COMMAND] = lambda: IDENTITY_REPLY
        for event in EmulatorEvent:
            self._simple[f"{EMULATOR_PREFIX} {event}"] = partial(
                _do, partial(b.emulator_trigger, event), f"Emulator: {event}"
            )

    def welcome(self) -> str:
        """The line to send as soon as the client connects."""
        return WELCOME

    def handle_line(self, line: str) -> str:
        r"""Answer one command line.

        Args:
            line: One line as received, with or without its ``"\n"`` or
                ``"\r\n"`` terminator.

        Returns:
            The full reply line, ending in ``"\n"``.

        Raises:
            RuntimeError: The session is already closed.
            ValueError: The backend reported a value that is outside UR's enums
                or cannot be put on one line (a bug of the backend, never
                caused by what the client sent).
        """
        if self.closed:
            raise RuntimeError("dashboard session is closed")
        # Whatever the client sends, the reply stays one line: a stray CR or
        # LF inside the line counts as a space (and is echoed as one).
        text = _LINE_BREAKS.sub(" ", line).strip()
        reply = self._dispatch(text)
        if "\n" in reply or "\r" in reply:
            raise ValueError(f"reply would span lines: {reply!r}")
        return reply + "\n"

    # ------------------------------------------------------------ helpers
    def _dispatch(self, text: str) -> str:
        simple = self._simple.get(" ".join(text.split()).lower())
        if simple is not None:
            return simple()
        match = _COMMAND_WITH_ARGUMENT.fullmatch(text)
        if match is not None:
            head = match["head"].lower()
            arg = match["arg"] or ""
            if head == "load" and arg and arg.split()[0].lower() != "installation":
                return self._load(arg)
            if head == "popup":
                self._backend.show_popup(arg)
                return "showing popup"
            if head == "addtolog":
                self._backend.log(arg)
                return "Added log message"
        return f"could not understand: '{text}'"

    def _robot_mode(self) -> str:
        mode = self._backend.robot_mode
        return "Robotmode: " + _enum_name(ROBOT_MODE_NAMES, mode, "robot mode")

    def _safety_mode(self) -> str:
        mode = self._backend.safety_mode
        return "Safetymode: " + _enum_name(SAFETY_MODE_NAMES, mode, "safety mode")

    def _safety_status(self) -> str:
        status = self._backend.safety_status
        name = _enum_name(SAFETY_STATUS_NAMES, status, "safety status")
        return "Safetystatus: " + name

    def _play(self) -> str:
        return "Starting program" if self._backend.play() else "Failed to execute: play"

    def _pause(self) -> str:
        if self._backend.pause():
            return "Pausing program"
        return "Failed to execute: pause"

    def _unlock_protective_stop(self) -> str:
        # The 5 s rule is UR's (the refusal text states it); the backend has the
        # clock and the time of the stop, so it decides.
        if self._backend.unlock_protective_stop():
            return "Protective stop releasing"
        return _UNLOCK_REFUSED

    def _polyscope_version(self) -> str:
        return f"URSoftware {self._version()} ({self._backend.polyscope_build_date})"

    def _version(self) -> str:
        return ".".join(str(part) for part in self._backend.polyscope_version)

    def _program_file_name(self) -> str:
        path = self._backend.loaded_program
        return posixpath.basename(path) if path else NO_PROGRAM_NAME

    def _program_state(self) -> str:
        b = self._backend
        if b.program_paused:
            state = "PAUSED"
        elif b.program_running:
            state = "PLAYING"
        else:
            state = "STOPPED"
        return f"{state} {self._program_file_name()}"

    def _loaded_program(self) -> str:
        path = self._backend.loaded_program
        return f"Loaded program: {path}" if path else "No program loaded"

    def _load(self, name: str) -> str:
        if self._backend.load_program(name):
            return f"Loading program: {name}"
        return f"File not found: {name}"

    def _stop(self) -> str:
        # SDU's DashboardClient::stop throws unless the reply is exactly
        # "Stopped", and ur_rtde calls it before re-uploading its script, so a
        # stop with nothing running still answers "Stopped".
        self._backend.stop()
        return "Stopped"

    def _is_program_saved(self) -> str:
        saved = bool(self._backend.loaded_program)
        return f"{_bool(saved)} {self._program_file_name()}"

    def _quit(self) -> str:
        self.closed = True
        return "Disconnected"
