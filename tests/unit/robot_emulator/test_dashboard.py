"""The pure Dashboard Server logic (docs/protocol.md, "Dashboard server")."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import pytest

from robot_emulator.dashboard import (
    ROBOT_MODE_NAMES,
    SAFETY_MODE_NAMES,
    SAFETY_STATUS_NAMES,
    DashboardBackend,
    DashboardSession,
    EmulatorEvent,
)

UNLOCK_REFUSED = (
    "Cannot unlock protective stop until 5s after occurrence. "
    "Always inspect cause of protective stop before unlocking\n"
)


@dataclass
class FakeBackend:
    """A DashboardBackend made of plain attributes that records every call."""

    polyscope_version: tuple[int, int, int, int] = (5, 11, 1, 108318)
    polyscope_build_date: str = "Mar 22 2021"
    serial_number: str = "20205500001"
    robot_model: str = "UR5e"
    robot_mode: int = 7
    safety_mode: int = 1
    safety_status: int = 1
    program_running: bool = False
    program_paused: bool = False
    loaded_program: str | None = None
    remote_control: bool = True
    operational_mode: str = "NONE"
    play_ok: bool = True
    pause_ok: bool = True
    unlock_ok: bool = True
    existing_programs: frozenset[str] = frozenset({"/programs/demo.urp"})
    calls: list[tuple[str, ...]] = field(default_factory=list)

    def power_on(self) -> None:
        self.calls.append(("power_on",))

    def power_off(self) -> None:
        self.calls.append(("power_off",))

    def brake_release(self) -> None:
        self.calls.append(("brake_release",))

    def play(self) -> bool:
        self.calls.append(("play",))
        return self.play_ok

    def stop(self) -> None:
        self.calls.append(("stop",))

    def pause(self) -> bool:
        self.calls.append(("pause",))
        return self.pause_ok

    def unlock_protective_stop(self) -> bool:
        self.calls.append(("unlock_protective_stop",))
        return self.unlock_ok

    def load_program(self, name: str) -> bool:
        self.calls.append(("load_program", name))
        if name in self.existing_programs:
            self.loaded_program = name
            return True
        return False

    def log(self, message: str) -> None:
        self.calls.append(("log", message))

    def show_popup(self, text: str) -> None:
        self.calls.append(("show_popup", text))

    def close_popup(self) -> None:
        self.calls.append(("close_popup",))

    def close_safety_popup(self) -> None:
        self.calls.append(("close_safety_popup",))

    def restart_safety(self) -> None:
        self.calls.append(("restart_safety",))

    def shutdown(self) -> None:
        self.calls.append(("shutdown",))

    def emulator_trigger(self, event: EmulatorEvent) -> None:
        self.calls.append(("emulator", str(event)))


def _as_backend(backend: FakeBackend) -> DashboardBackend:
    # Static proof that the fake (plain attributes) satisfies the Protocol.
    return backend


@pytest.fixture
def backend() -> FakeBackend:
    return FakeBackend()


@pytest.fixture
def session(backend: FakeBackend) -> DashboardSession:
    return DashboardSession(_as_backend(backend))


def test_welcome(session: DashboardSession) -> None:
    assert session.welcome() == "Connected: Universal Robots Dashboard Server\n"
    assert not session.closed


# (command, expected reply, expected backend calls) with the default backend.
SIMPLE_CASES: list[tuple[str, str, list[tuple[str, ...]]]] = [
    ("robotmode", "Robotmode: RUNNING\n", []),
    ("safetymode", "Safetymode: NORMAL\n", []),
    ("safetystatus", "Safetystatus: NORMAL\n", []),
    ("programState", "STOPPED <unnamed>\n", []),
    ("running", "Program running: false\n", []),
    ("get loaded program", "No program loaded\n", []),
    ("play", "Starting program\n", [("play",)]),
    ("stop", "Stopped\n", [("stop",)]),
    ("pause", "Pausing program\n", [("pause",)]),
    ("power on", "Powering on\n", [("power_on",)]),
    ("power off", "Powering off\n", [("power_off",)]),
    ("brake release", "Brake releasing\n", [("brake_release",)]),
    (
        "unlock protective stop",
        "Protective stop releasing\n",
        [("unlock_protective_stop",)],
    ),
    ("close safety popup", "closing safety popup\n", [("close_safety_popup",)]),
    ("close popup", "closing popup\n", [("close_popup",)]),
    ("popup Hello there", "showing popup\n", [("show_popup", "Hello there")]),
    ("is in remote control", "true\n", []),
    ("PolyscopeVersion", "URSoftware 5.11.1.108318 (Mar 22 2021)\n", []),
    ("version", "5.11.1.108318\n", []),
    ("get serial number", "20205500001\n", []),
    ("get robot model", "UR5e\n", []),
    ("get operational mode", "NONE\n", []),
    ("addToLog swerve says hi", "Added log message\n", [("log", "swerve says hi")]),
    ("isProgramSaved", "false <unnamed>\n", []),
    ("shutdown", "Shutting down\n", [("shutdown",)]),
    ("restart safety", "Restarting safety\n", [("restart_safety",)]),
]


@pytest.mark.parametrize(("command", "reply", "calls"), SIMPLE_CASES)
def test_every_command_reply_exactly(
    backend: FakeBackend,
    session: DashboardSession,
    command: str,
    reply: str,
    calls: list[tuple[str, ...]],
) -> None:
    assert session.handle_line(command + "\n") == reply
    assert backend.calls == calls
    assert not session.closed


@pytest.mark.parametrize(("value", "name"), sorted(ROBOT_MODE_NAMES.items()))
def test_robotmode_names_every_mode(
    backend: FakeBackend, session: DashboardSession, value: int, name: str
) -> None:
    backend.robot_mode = value
    assert session.handle_line("robotmode") == f"Robotmode: {name}\n"


def test_robot_mode_table_is_urs() -> None:
    assert ROBOT_MODE_NAMES[-1] == "NO_CONTROLLER"
    assert ROBOT_MODE_NAMES[3] == "POWER_OFF"
    assert ROBOT_MODE_NAMES[4] == "POWER_ON"
    assert ROBOT_MODE_NAMES[5] == "IDLE"
    assert ROBOT_MODE_NAMES[7] == "RUNNING"
    assert set(ROBOT_MODE_NAMES) == set(range(-1, 9))


@pytest.mark.parametrize(
    ("value", "name"),
    [(1, "NORMAL"), (2, "REDUCED"), (3, "PROTECTIVE_STOP"), (5, "SAFEGUARD_STOP")],
)
def test_safety_mode_and_status(
    backend: FakeBackend, session: DashboardSession, value: int, name: str
) -> None:
    backend.safety_mode = value
    backend.safety_status = value
    assert session.handle_line("safetymode") == f"Safetymode: {name}\n"
    assert session.handle_line("safetystatus") == f"Safetystatus: {name}\n"
    assert SAFETY_MODE_NAMES[value] == SAFETY_STATUS_NAMES[value] == name


def test_unknown_enum_value_is_a_backend_error(
    backend: FakeBackend, session: DashboardSession
) -> None:
    backend.robot_mode = 42
    with pytest.raises(ValueError, match="robot mode 42"):
        session.handle_line("robotmode")


@pytest.mark.parametrize(
    ("running", "paused", "state"),
    [(False, False, "STOPPED"), (True, False, "PLAYING"), (False, True, "PAUSED")],
)
def test_program_state_names_the_loaded_file(
    backend: FakeBackend,
    session: DashboardSession,
    running: bool,
    paused: bool,
    state: str,
) -> None:
    backend.loaded_program = "/programs/sub/demo.urp"
    backend.program_running = running
    backend.program_paused = paused
    assert session.handle_line("programState") == f"{state} demo.urp\n"
    expected = "true" if running else "false"
    assert session.handle_line("running") == f"Program running: {expected}\n"


def test_loaded_program_and_saved(
    backend: FakeBackend, session: DashboardSession
) -> None:
    backend.loaded_program = "/programs/demo.urp"
    assert session.handle_line("get loaded program") == (
        "Loaded program: /programs/demo.urp\n"
    )
    assert session.handle_line("isProgramSaved") == "true demo.urp\n"
    # URCL parses isProgramSaved with this search.
    assert re.search(r"(false|true) (.*\.urp)", "true demo.urp")


def test_load_found_and_not_found(
    backend: FakeBackend, session: DashboardSession
) -> None:
    assert session.handle_line("load /programs/demo.urp\n") == (
        "Loading program: /programs/demo.urp\n"
    )
    assert backend.loaded_program == "/programs/demo.urp"
    assert session.handle_line("programState") == "STOPPED demo.urp\n"
    assert session.handle_line("load /programs/nope.urp") == (
        "File not found: /programs/nope.urp\n"
    )
    assert backend.calls == [
        ("load_program", "/programs/demo.urp"),
        ("load_program", "/programs/nope.urp"),
    ]


def test_load_keeps_argument_case_and_inner_spaces(
    backend: FakeBackend, session: DashboardSession
) -> None:
    assert session.handle_line("LOAD /programs/My Prog.urp\r\n") == (
        "File not found: /programs/My Prog.urp\n"
    )
    assert backend.calls == [("load_program", "/programs/My Prog.urp")]


def test_load_installation_is_not_a_program_load(
    backend: FakeBackend, session: DashboardSession
) -> None:
    reply = session.handle_line("load installation default.installation")
    assert reply == "could not understand: 'load installation default.installation'\n"
    assert backend.calls == []


@pytest.mark.parametrize(
    ("command", "attribute", "reply"),
    [
        ("play", "play_ok", "Failed to execute: play\n"),
        ("pause", "pause_ok", "Failed to execute: pause\n"),
        ("unlock protective stop", "unlock_ok", UNLOCK_REFUSED),
    ],
)
def test_refusals(
    backend: FakeBackend,
    session: DashboardSession,
    command: str,
    attribute: str,
    reply: str,
) -> None:
    setattr(backend, attribute, False)
    assert session.handle_line(command) == reply


def test_remote_control_false_and_operational_mode(
    backend: FakeBackend, session: DashboardSession
) -> None:
    backend.remote_control = False
    backend.operational_mode = "AUTOMATIC"
    assert session.handle_line("is in remote control") == "false\n"
    assert session.handle_line("get operational mode") == "AUTOMATIC\n"


def test_version_is_built_from_the_backend(
    backend: FakeBackend, session: DashboardSession
) -> None:
    backend.polyscope_version = (5, 19, 0, 1210631)
    backend.polyscope_build_date = "Oct 23 2024"
    assert session.handle_line("PolyscopeVersion") == (
        "URSoftware 5.19.0.1210631 (Oct 23 2024)\n"
    )
    assert session.handle_line("version") == "5.19.0.1210631\n"


def test_polyscope_version_satisfies_clients(session: DashboardSession) -> None:
    reply = session.handle_line("PolyscopeVersion").rstrip("\n")
    # ur_rtde: the reply must contain \d+.\d+.\d+.\d+ (docs/protocol.md).
    assert re.search(r"\d+\.\d+\.\d+\.\d+", reply)
    # URCL: (?:URSoftware ).* and the version between the first " " and " (".
    assert re.fullmatch(r"(?:URSoftware ).*", reply)
    assert reply[reply.find(" ") + 1 : reply.find(" (")] == "5.11.1.108318"


def test_serial_number_is_digits_only(session: DashboardSession) -> None:
    reply = session.handle_line("get serial number")
    assert reply.rstrip("\n").isdigit()
    assert "\r" not in reply


def test_unknown_command(backend: FakeBackend, session: DashboardSession) -> None:
    assert session.handle_line("fly away\n") == "could not understand: 'fly away'\n"
    assert session.handle_line("robotmode now") == (
        "could not understand: 'robotmode now'\n"
    )
    assert session.handle_line("\n") == "could not understand: ''\n"
    assert backend.calls == []
    assert not session.closed


def test_quit_closes(session: DashboardSession) -> None:
    assert session.handle_line("quit\n") == "Disconnected\n"
    assert session.closed
    with pytest.raises(RuntimeError):
        session.handle_line("robotmode")


@pytest.mark.parametrize(
    "line",
    [
        "robotmode\r\n",
        "ROBOTMODE\n",
        "RobotMode",
        "  robotmode  \r\n",
        "robotmode\t\n",
    ],
)
def test_case_and_crlf_insensitive(session: DashboardSession, line: str) -> None:
    assert session.handle_line(line) == "Robotmode: RUNNING\n"


@pytest.mark.parametrize(
    ("line", "reply"),
    [
        ("polyscopeversion\r\n", "URSoftware 5.11.1.108318 (Mar 22 2021)\n"),
        ("POLYSCOPEVERSION", "URSoftware 5.11.1.108318 (Mar 22 2021)\n"),
        ("Power   On\r\n", "Powering on\n"),
        ("GET SERIAL NUMBER\r\n", "20205500001\n"),
        ("programstate\r\n", "STOPPED <unnamed>\n"),
        ("Quit\r\n", "Disconnected\n"),
    ],
)
def test_multiword_and_mixed_case(
    session: DashboardSession, line: str, reply: str
) -> None:
    assert session.handle_line(line) == reply


def test_arguments_keep_their_case(
    backend: FakeBackend, session: DashboardSession
) -> None:
    assert session.handle_line("ADDTOLOG Hello World\r\n") == "Added log message\n"
    assert session.handle_line("Popup Mind The Gap\r\n") == "showing popup\n"
    assert session.handle_line("popup\n") == "showing popup\n"
    assert backend.calls == [
        ("log", "Hello World"),
        ("show_popup", "Mind The Gap"),
        ("show_popup", ""),
    ]


def test_unknown_reply_keeps_original_case(session: DashboardSession) -> None:
    assert (
        session.handle_line("Frobnicate\r\n") == "could not understand: 'Frobnicate'\n"
    )


def test_replies_never_carry_cr(session: DashboardSession) -> None:
    for command, _, _ in SIMPLE_CASES:
        reply = session.handle_line(command + "\r\n")
        assert reply.endswith("\n")
        assert "\r" not in reply
        assert reply.count("\n") == 1


@pytest.mark.parametrize(
    ("line", "reply"),
    [
        ("robotmode\rquit\n", "could not understand: 'robotmode quit'\n"),
        ("power\ron\r\n", "Powering on\n"),
        ("robotmode\nquit\n", "could not understand: 'robotmode quit'\n"),
    ],
)
def test_stray_line_breaks_never_split_the_reply(
    session: DashboardSession, line: str, reply: str
) -> None:
    assert session.handle_line(line) == reply
    assert not session.closed


def test_backend_text_that_would_break_framing_is_rejected(
    backend: FakeBackend, session: DashboardSession
) -> None:
    backend.robot_model = "UR5e\r"
    with pytest.raises(ValueError, match="span lines"):
        session.handle_line("get robot model")


def test_urcl_response_patterns(backend: FakeBackend) -> None:
    """Every reply matches URCL's g_command_list regex (full match)."""
    backend.loaded_program = "/programs/demo.urp"
    session = DashboardSession(backend)
    patterns: list[tuple[str, str]] = [
        ("load /programs/demo.urp", r"(?:Loading program: ).*(?:/programs/demo.urp).*"),
        ("play", "Starting program"),
        ("stop", "Stopped"),
        ("pause", "Pausing program"),
        ("shutdown", "Shutting down"),
        ("unlock protective stop", "Protective stop releasing"),
        ("running", r"(?:Program running: ).*"),
        ("robotmode", r"(?:Robotmode: ).*"),
        ("get loaded program", r"(?:Loaded program: ).*"),
        ("popup hi", "showing popup"),
        ("close popup", "closing popup"),
        ("addToLog hi", "Added log message"),
        ("isProgramSaved", r"(?:true|false).*"),
        ("programState", r"(STOPPED|PLAYING|PAUSED) .*"),
        ("PolyscopeVersion", r"(?:URSoftware ).*"),
        ("get operational mode", r"(NONE|MANUAL|AUTOMATIC)"),
        ("power on", "Powering on"),
        ("power off", "Powering off"),
        ("brake release", "Brake releasing"),
        ("safetymode", r"(?:Safetymode: ).*"),
        ("safetystatus", r"(?:Safetystatus: ).*"),
        ("close safety popup", "closing safety popup"),
        ("restart safety", "Restarting safety"),
        ("is in remote control", r"(?:true|false)"),
        ("get serial number", r"(?:20).*"),
        ("get robot model", r"(?:UR).*"),
    ]
    for command, pattern in patterns:
        reply = session.handle_line(command)
        assert re.fullmatch(pattern, reply.rstrip("\n")), (command, reply)


@pytest.mark.parametrize("event", list(EmulatorEvent))
def test_emulator_commands_trigger_what_a_cell_would_raise(
    session: DashboardSession, backend: FakeBackend, event: EmulatorEvent
) -> None:
    assert session.handle_line(f"Emulator  {str(event).upper()}\r\n") == (
        f"Emulator: {event}\n"
    )
    assert backend.calls == [("emulator", str(event))]


def test_an_unknown_emulator_event_is_not_understood(
    session: DashboardSession, backend: FakeBackend
) -> None:
    assert session.handle_line("emulator fire alarm") == (
        "could not understand: 'emulator fire alarm'\n"
    )
    assert backend.calls == []


def test_the_emulator_says_what_it_is(
    session: DashboardSession, backend: FakeBackend
) -> None:
    assert session.handle_line("emulator identify") == (
        "Emulator: swerve robot_emulator\n"
    )
    assert backend.calls == []
