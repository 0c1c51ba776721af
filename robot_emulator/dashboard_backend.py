"""The emulated robot as seen by the Dashboard Server (the glue to :class:`Robot`)."""

from __future__ import annotations

import logging

from protocol.rtde.robot_status import RobotMode, RuntimeState, SafetyMode
from robot_emulator.dashboard import EmulatorEvent
from robot_emulator.robot import Robot

__all__ = ["RobotDashboardBackend"]

log = logging.getLogger(__name__)


class RobotDashboardBackend:
    """Implements :class:`robot_emulator.dashboard.DashboardBackend` on a robot.

    Programs only arrive over the script port, so there is no program file to
    ``load`` and ``play`` can only resume a paused program.
    """

    operational_mode = "AUTOMATIC"
    loaded_program: str | None = None

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    @property
    def remote_control(self) -> bool:
        """Remote control (else Local: the script port refuses programs)."""
        return self.robot.remote_control

    @property
    def polyscope_version(self) -> tuple[int, int, int, int]:
        """The reported controller version."""
        return self.robot.identity.version

    @property
    def polyscope_build_date(self) -> str:
        """As PolyScope prints it."""
        return self.robot.identity.build_date

    @property
    def serial_number(self) -> str:
        """Digits only."""
        return self.robot.identity.serial_number

    @property
    def robot_model(self) -> str:
        """E.g. UR5e."""
        return self.robot.identity.model

    @property
    def robot_mode(self) -> int:
        """``robot_mode``."""
        return int(self.robot.robot_mode)

    @property
    def safety_mode(self) -> int:
        """``safety_mode``."""
        return int(self.robot.safety_mode)

    @property
    def safety_status(self) -> int:
        """``safety_status`` (equal to the safety mode here)."""
        return int(self.robot.safety_mode)

    @property
    def program_running(self) -> bool:
        """A program is playing."""
        return self.robot.runtime_state is RuntimeState.PLAYING

    @property
    def program_paused(self) -> bool:
        """A program is paused."""
        return self.robot.runtime_state is RuntimeState.PAUSED

    def power_on(self) -> None:
        """Power on: the arm is powered with brakes engaged (IDLE).

        Not while the emergency stop is pressed (the arm stays off).
        """
        if self.robot.safety_mode is SafetyMode.ROBOT_EMERGENCY_STOP:
            log.warning("power on refused: the emergency stop is pressed")
            return
        self.robot.robot_mode = max(self.robot.robot_mode, RobotMode.IDLE)

    def power_off(self) -> None:
        """Power off: stops any program; the arm halts."""
        self.robot.stop_program(reason="power off")
        self.robot.robot_mode = RobotMode.POWER_OFF

    def brake_release(self) -> None:
        """Release the brakes: the arm is ready to move (RUNNING).

        Powers the arm on first, as UR's does; not while the emergency stop
        is pressed.
        """
        if self.robot.safety_mode is SafetyMode.ROBOT_EMERGENCY_STOP:
            log.warning("brake release refused: the emergency stop is pressed")
            return
        self.robot.robot_mode = RobotMode.RUNNING

    def play(self) -> bool:
        """Resume a paused program, unless the arm is stopped by its safety system."""
        robot = self.robot
        if (
            robot.program is None
            or robot.safety_mode not in (SafetyMode.NORMAL, SafetyMode.REDUCED)
            or robot.robot_mode is not RobotMode.RUNNING
        ):
            return False
        robot.program_paused = False
        return True

    def stop(self) -> None:
        """Stop the running program."""
        self.robot.stop_program(reason="dashboard stop")

    def pause(self) -> bool:
        """Pause the running program; the arm decelerates to rest."""
        robot = self.robot
        if robot.runtime_state is not RuntimeState.PLAYING:
            return False
        robot.program_paused = True
        robot.arm.stopj(robot.description.program_stop_deceleration)
        return True

    def unlock_protective_stop(self) -> bool:
        """Release a protective stop once the arm is at rest."""
        return self.robot.unlock_protective_stop()

    def load_program(self, name: str) -> bool:
        """No program files exist on the emulator."""
        return False

    def log(self, message: str) -> None:
        """Write to the emulator's log."""
        log.info("dashboard addToLog: %s", message)

    def show_popup(self, text: str) -> None:
        """Log the popup text."""
        log.info("dashboard popup: %s", text)

    def close_popup(self) -> None:
        """Nothing to close."""

    def close_safety_popup(self) -> None:
        """Nothing to close."""

    def restart_safety(self) -> None:
        """Clears a protective stop at rest; the arm ends up powered off."""
        self.robot.unlock_protective_stop()
        self.power_off()

    def shutdown(self) -> None:
        """Not emulated: the process keeps running (stop it with SIGTERM)."""
        log.warning("dashboard shutdown requested; ignored by the emulator")

    def emulator_trigger(self, event: EmulatorEvent) -> None:
        """What a real cell raises and the emulator cannot see (emulator-only)."""
        robot = self.robot
        log.info("dashboard: emulator %s", event)
        if event is EmulatorEvent.PROTECTIVE_STOP:
            robot.protective_stop_now("triggered on the dashboard (emulator)")
        elif event is EmulatorEvent.SAFEGUARD_STOP:
            robot.open_safeguard()
        elif event is EmulatorEvent.SAFEGUARD_RESET:
            robot.close_safeguard()
        elif event is EmulatorEvent.EMERGENCY_STOP:
            robot.press_emergency_stop()
        elif event is EmulatorEvent.EMERGENCY_RELEASE:
            robot.release_emergency_stop()
        else:
            robot.remote_control = event is EmulatorEvent.REMOTE_CONTROL
