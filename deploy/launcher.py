"""Start emulator, feed and controller on loopback, follow the run, collect results.

Theory of operation
-------------------
Each process is started with ``python -m <package>`` (never imported: they are
separate programs, as on a real cell where the robot is another machine), its
log goes to ``<run>/<process>.log``, and the launcher reads their ``ready:``
lines for the ports they bound (all ports are free ones, so runs never collide).
All three get the same scenario and the same start instant through the
*start gate* (:mod:`protocol.process.start_gate`): each is started with
``--start-at-ns stdin``, and once the emulator and the feed say ``ready:`` and
the controller says it is connected and holding still (``start gate:``), the
launcher writes one wall-clock instant, :data:`START_GATE_LEAD_S` ahead, to
all their stdins. So however long a process takes to load (the controller's
compiled kernels, a machine under load), the run starts when all are ready.
From that instant each keeps its own scenario clock (the emulator on its
control cycles, the feed on its publish deadlines, the controller on the
robot's timestamps). The controller ends by
itself when the scenario is over; the launcher then stops the feed and the
emulator with SIGTERM and merges the three summaries into ``summary.json``.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

import numpy as np

from deploy.plots import plot_run
from deploy.ports import spare_port
from deploy.rundir import link_latest, read_json, stamped_dir
from protocol.process.start_gate import FROM_STDIN
from protocol.world.scenario_file import load_scenario

__all__ = ["RunOptions", "RunProcesses", "emulator_command", "launch", "open_gate"]

log = logging.getLogger(__name__)

READY_TIMEOUT_S: Final = 30.0
START_GATE_LEAD_S: Final = 0.5
"""From the gate opening (every process ready) to scenario time 0 [s]: time
for each process to read the instant (a daemon thread each) beside a busy
machine; the emulator anchors it to the first of its ticks at or after it."""
GATE_MARKER: Final = "start gate:"
"""The log line of a process that holds still until the instant arrives."""
_ADDRESS: Final = re.compile(r"(?P<host>[\d.]+):(?P<port>\d+) \((?P<name>\w+)\)")


@dataclass(frozen=True, slots=True)
class RunOptions:
    """What to run.

    Attributes:
        scenario: Scenario name or file.
        mode: Avoidance mode (I, II, III).
        strategy: Strategy name.
        transport: ``tcp`` or ``udp`` between controller and emulator.
        duration_s: Controller run length; None = scenario duration + settle.
        out: Run directory; None = ``runs/<timestamp>-<scenario>-<mode>``.
        runs_root: Where run directories and ``latest`` go.
        host: Loopback address for every process.
        controller_args: Extra controller flags (e.g. ``--set k=v``).
        emulator_args: Extra emulator flags.
        feed_args: Extra feed flags.
        plots: Write the PNG plots.
        proxy_args: Put :mod:`deploy.faultproxy` between controller and
            emulator with these extra flags (e.g. ``("--delay-ms", "2")``);
            None = the controller talks to the emulator directly.
        view: Start the live view (:mod:`viewer`) beside the run, on
            ``view_port``.
        view_port: The view's page port (0: a free one).
    """

    scenario: str = "case2"
    mode: str = "I"
    strategy: str = "clik_repulsive"
    transport: str = "tcp"
    duration_s: float | None = None
    out: str | None = None
    runs_root: str = "runs"
    host: str = "127.0.0.1"
    controller_args: tuple[str, ...] = ()
    emulator_args: tuple[str, ...] = ()
    feed_args: tuple[str, ...] = ()
    plots: bool = True
    proxy_args: tuple[str, ...] | None = None
    view: bool = False
    view_port: int = 8080


@dataclass
class _Process:
    name: str
    proc: subprocess.Popen[str]
    log_path: Path
    args: tuple[str, ...] = ()
    lines: list[str] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)
    on_line: Callable[[str], None] | None = None
    gated: threading.Event = field(default_factory=threading.Event)
    """Set on the process's :data:`GATE_MARKER` line (waiting for the instant)."""


class RunProcesses(dict[str, "subprocess.Popen[str]"]):
    """The running processes by name, handed to ``launch``'s ``while_running``.

    Besides looking processes up (``procs["feed"].send_signal(...)``), a fault
    test can restart one in place with :meth:`restart`.
    """

    def __init__(
        self,
        processes: list[_Process],
        restart_args: dict[str, list[str]],
        ports: dict[str, int],
        feed_endpoint: str,
        start_at_ns: int,
    ) -> None:
        super().__init__({p.name: p.proc for p in processes})
        self.start_at_ns = start_at_ns
        """The run's start instant [ns, wall clock] (what the gate gave)."""
        self._processes = processes
        self._restart_args = restart_args
        self.ports = ports
        """The emulator's ports by name (``rtde``, ``dashboard``, ``script``, …)."""
        self.feed_endpoint = feed_endpoint
        """The feed's zenoh endpoint (``tcp/127.0.0.1:PORT``)."""

    def wait_until(self, scenario_s: float) -> None:
        """Sleep until scenario time ``scenario_s`` [s] (wall clock, from the start)."""
        due_ns = self.start_at_ns + int(scenario_s * 1e9)
        time.sleep(max(0.0, (due_ns - time.time_ns()) / 1e9))

    def restart(self, name: str, *, downtime_s: float = 0.0) -> subprocess.Popen[str]:
        """Kill ``name`` (SIGKILL), wait ``downtime_s``, start it again, wait ready.

        The emulator comes back on the ports it had (a robot keeps its
        address), the feed on its endpoint. Returns the new process.
        """
        index = next(i for i, p in enumerate(self._processes) if p.name == name)
        old = self._processes[index]
        if old.proc.poll() is None:
            old.proc.kill()
        old.proc.wait(10.0)
        time.sleep(downtime_s)
        suffix = sum(1 for p in self._processes if p.name == name)
        log_path = old.log_path.with_name(f"{old.log_path.stem}.{suffix}.log")
        # Later flags win: the start instant is known now, no gate.
        args = [
            *self._restart_args.get(name, list(old.args)),
            "--start-at-ns",
            str(self.start_at_ns),
        ]
        new = _start(name, args, log_path, old.on_line)
        _wait_ready(new)
        self._processes[index] = new
        self._processes.append(old)  # still reported and reaped at the end
        old.name = f"{name}.{suffix - 1}"
        self[name] = new.proc
        return new.proc


def _start(
    name: str,
    args: Sequence[str],
    log_path: Path,
    on_line: Callable[[str], None] | None,
) -> _Process:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    gated = _gate_requested(args)
    proc = subprocess.Popen(
        [sys.executable, "-m", *args],
        stdin=subprocess.PIPE if gated else subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    p = _Process(name, proc, log_path, tuple(args), on_line=on_line)
    thread = threading.Thread(target=_pump, args=(p,), daemon=True)
    thread.start()
    return p


def _pump(p: _Process) -> None:
    assert p.proc.stderr is not None
    with open(p.log_path, "w", encoding="utf-8") as out:
        for line in p.proc.stderr:
            out.write(line)
            out.flush()
            text = line.rstrip("\n")
            p.lines.append(text)
            if "ready:" in text:
                p.ready.set()
            if GATE_MARKER in text:
                p.gated.set()
            if p.on_line is not None:
                p.on_line(text)


def _wait_ready(p: _Process) -> str:
    _wait_event(p, p.ready, "start")
    return next(line for line in p.lines if "ready:" in line)


def _wait_event(p: _Process, event: threading.Event, what: str) -> None:
    deadline = time.monotonic() + READY_TIMEOUT_S
    while not event.wait(0.1):
        if p.proc.poll() is not None or time.monotonic() > deadline:
            tail = "\n".join(p.lines[-15:])
            raise RuntimeError(f"{p.name} did not {what} (see {p.log_path}):\n{tail}")


def _gate_requested(args: Sequence[str]) -> bool:
    """Whether ``args`` ask for the start gate (the last ``--start-at-ns`` wins)."""
    values = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--start-at-ns"]
    return bool(values) and values[-1] == FROM_STDIN


def open_gate(processes: Sequence[_Process], holding: Sequence[_Process]) -> int:
    """Wait until ``holding`` hold still, then give every gated process the start.

    Args:
        processes: Every process of the run; those started with
            ``--start-at-ns stdin`` get the instant on their stdin.
        holding: The ones to wait for first (the controllers: connected, arm
            held, :data:`GATE_MARKER` logged); the others were waited for
            with :func:`_wait_ready`.

    Returns:
        The start instant [ns, wall clock], :data:`START_GATE_LEAD_S` ahead.

    Raises:
        RuntimeError: A process ended or did not get there in time.
    """
    for p in holding:
        _wait_event(p, p.gated, "get ready for the start")
    start_at_ns = time.time_ns() + int(START_GATE_LEAD_S * 1e9)
    for p in processes:
        stdin = p.proc.stdin
        if stdin is None or stdin.closed:
            continue
        try:
            stdin.write(f"{start_at_ns}\n")
            stdin.close()
        except OSError as exc:  # it ended meanwhile: its exit tells why
            log.warning("%s did not take the start instant: %s", p.name, exc)
    return start_at_ns


class _FeedFreeze:
    """Freeze the feed process (SIGSTOP) for a while on the scenario clock.

    The scenario's ``feed_freeze = [at_s, for_s]``: at scenario time ``at_s``
    the feed stops publishing, as a hung sensor would; the emulator's ground
    truth goes on moving. :meth:`release` (also on the way out) continues it.
    """

    def __init__(
        self, proc: subprocess.Popen[str], start_at_ns: int, at_s: float, for_s: float
    ) -> None:
        self._proc = proc
        self._freeze_ns = start_at_ns + int(at_s * 1e9)
        self._for_s = for_s
        self._done = threading.Event()
        self._lock = threading.Lock()
        self._frozen = False
        self.froze_at_ns: int | None = None
        self.thawed_at_ns: int | None = None
        self._thread = threading.Thread(
            target=self._run, name="feed-freeze", daemon=True
        )
        self._thread.start()

    def _signal(self, sig: signal.Signals) -> bool:
        if self._proc.poll() is not None:
            return False
        self._proc.send_signal(sig)
        return True

    def _run(self) -> None:
        wait_s = (self._freeze_ns - time.time_ns()) / 1e9
        if self._done.wait(max(0.0, wait_s)):
            return
        with self._lock:
            if self._done.is_set() or not self._signal(signal.SIGSTOP):
                return
            self._frozen = True
            self.froze_at_ns = time.time_ns()
        log.warning(
            "feed frozen (SIGSTOP) for %.1f s, as the scenario asks", self._for_s
        )
        self._done.wait(self._for_s)
        self.release()

    def release(self) -> None:
        """Continue the feed now if it is frozen; no freeze after this."""
        with self._lock:
            self._done.set()
            if self._frozen:
                self._signal(signal.SIGCONT)
                self._frozen = False
                self.thawed_at_ns = time.time_ns()
                log.warning("feed continued (SIGCONT)")


def _stop(p: _Process, timeout_s: float = 10.0) -> int:
    if p.proc.poll() is None:
        p.proc.send_signal(signal.SIGTERM)
    try:
        return p.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        p.proc.kill()
        return p.proc.wait(5.0)


class _StatusLine:
    """The controller's status lines, shown on one line on a terminal."""

    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream
        self.tty = stream.isatty()

    def __call__(self, line: str) -> None:
        if "status:" in line:
            text = line.split("status:", 1)[1].strip()
            if self.tty:
                self.stream.write(f"\r\x1b[K{text}")
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
        elif " WARNING " in line or " ERROR " in line:
            prefix = "\n" if self.tty else ""
            self.stream.write(prefix + line.split(": ", 1)[-1] + "\n")
            self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def _run_dir(options: RunOptions, scenario_name: str) -> Path:
    if options.out:
        return Path(options.out)
    return stamped_dir(options.runs_root, f"-{scenario_name}-{options.mode}")


def emulator_command(
    *,
    host: str,
    scenario: str,
    q0: Sequence[float],
    summary: Path,
    start_at_ns: int | str = FROM_STDIN,
) -> list[str]:
    """The ``python -m`` arguments of an emulator for one scenario of a run.

    The one emulator command line of every deploy tool (the launcher, the
    cell): free ports on ``host`` (read back from its ``ready:`` line), the
    scenario's initial joints, no status lines, its summary written on exit.
    Callers append their own flags (e.g. ``--udp-port``, a cell's arm), then
    the user's, so later flags win.

    Args:
        host: Loopback address to bind.
        scenario: Scenario name or file.
        q0: The scenario's initial joint positions [rad].
        summary: Where the emulator writes its JSON summary.
        start_at_ns: The run's shared start instant [ns, wall clock], or
            ``"stdin"`` (the start gate, the default).
    """
    return [
        "robot_emulator",
        "--host",
        host,
        "--port",
        "0",
        "--dashboard-port",
        "0",
        "--script-port",
        "0",
        "--summary",
        str(summary),
        "--set",
        "q0=" + ",".join(repr(x) for x in q0),
        "--set",
        "status_interval_s=0",
        "--scenario",
        scenario,
        "--start-at-ns",
        str(start_at_ns),
    ]


def launch(
    options: RunOptions,
    *,
    status_stream: IO[str] = sys.stdout,
    while_running: Callable[[RunProcesses], None] | None = None,
) -> dict[str, Any]:
    """Run the three processes for one scenario; returns the merged summary.

    ``while_running`` (for fault tests) is called once all three run, with the
    processes by name (a :class:`RunProcesses`, which can also restart one),
    before the launcher waits for the controller to finish.
    """
    scenario = load_scenario(options.scenario)
    run_dir = _run_dir(options, scenario.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    host = options.host
    feed_endpoint = f"tcp/{host}:{spare_port(host)}"
    # The controller's session listens here too, so a view can attach to any
    # run (``swerve view`` reads endpoints.json); nothing is sent without one.
    debug_endpoint = f"tcp/{host}:{spare_port(host)}"
    write_endpoints(run_dir, feed=feed_endpoint, debug=[debug_endpoint])
    status = _StatusLine(status_stream)
    scenario_arg = scenario.source_path or options.scenario
    processes: list[_Process] = []
    summary: dict[str, Any] = {}
    freeze: _FeedFreeze | None = None
    try:
        emulator_args = emulator_command(
            host=host,
            scenario=scenario_arg,
            q0=scenario.q0,
            summary=run_dir / "emulator_summary.json",
        )
        if options.transport == "udp":
            emulator_args += ["--udp-port", "0"]
        emulator = _start(
            "emulator",
            [*emulator_args, *options.emulator_args],
            run_dir / "emulator.log",
            None,
        )
        processes.append(emulator)
        feed = _start(
            "feed",
            [
                "obstacle_feed",
                "--scenario",
                scenario_arg,
                "--listen",
                feed_endpoint,
                "--start-at-ns",
                FROM_STDIN,
                "--duration",
                "0",
                *options.feed_args,
            ],
            run_dir / "feed.log",
            None,
        )
        processes.append(feed)
        ports = {
            m.group("name"): int(m.group("port"))
            for m in _ADDRESS.finditer(_wait_ready(emulator))
        }
        _wait_ready(feed)
        robot_port = ports["udp" if options.transport == "udp" else "rtde"]
        if options.proxy_args is not None:
            proxy_port = spare_port(host)
            proxy = _start(
                "proxy",
                [
                    "deploy.faultproxy",
                    "--listen",
                    f"{host}:{proxy_port}",
                    "--target",
                    f"{host}:{robot_port}",
                    "--transport",
                    options.transport,
                    # faults timed on the scenario's clock (from the gate)
                    "--start-at-ns",
                    FROM_STDIN,
                    *options.proxy_args,
                ],
                run_dir / "proxy.log",
                None,
            )
            processes.append(proxy)
            _wait_ready(proxy)
            robot_port = proxy_port
        controller_args = [
            "controller",
            "--robot-host",
            host,
            "--rtde-port",
            str(robot_port),
            "--script-port",
            str(ports["script"]),
            "--dashboard-port",
            str(ports["dashboard"]),
            "--scenario",
            scenario_arg,
            "--mode",
            options.mode,
            "--strategy",
            options.strategy,
            "--transport",
            options.transport,
            "--feed-connect",
            feed_endpoint,
            "--start-at-ns",
            FROM_STDIN,
            "--out",
            str(run_dir),
            "--set",
            f'debug_listen=["{debug_endpoint}"]',
        ]
        if options.transport == "udp":
            controller_args += ["--udp-port", str(robot_port)]
        if options.duration_s is not None:
            controller_args += ["--duration", str(options.duration_s)]
        controller = _start(
            "controller",
            [*controller_args, *options.controller_args],
            run_dir / "controller.log",
            status,
        )
        processes.append(controller)
        if options.view:
            processes.append(
                start_view(
                    [feed_endpoint, debug_endpoint],
                    run_dir,
                    host=host,
                    port=options.view_port,
                    status_stream=status_stream,
                )
            )
        start_at_ns = open_gate(processes, [controller])
        if scenario.feed_freeze is not None:
            freeze = _FeedFreeze(feed.proc, start_at_ns, *scenario.feed_freeze)
        if while_running is not None:
            fixed = [
                "--port",
                str(ports["rtde"]),
                "--dashboard-port",
                str(ports["dashboard"]),
                "--script-port",
                str(ports["script"]),
            ]
            if options.transport == "udp":
                fixed += ["--udp-port", str(ports["udp"])]
            # Later flags win: the restarted emulator keeps its ports.
            emulator_restart = [*emulator.args, *fixed]
            while_running(
                RunProcesses(
                    processes,
                    {"emulator": emulator_restart},
                    ports,
                    feed_endpoint,
                    start_at_ns,
                )
            )
        code = controller.proc.wait()
        status.done()
        summary["controller_exit_code"] = code
    finally:
        if freeze is not None:  # a stopped feed would not see SIGTERM
            freeze.release()
            summary["feed_frozen_s"] = (
                None
                if freeze.froze_at_ns is None or freeze.thawed_at_ns is None
                else (freeze.thawed_at_ns - freeze.froze_at_ns) / 1e9
            )
        for p in reversed(processes):
            if p.name != "controller":
                summary[f"{p.name}_exit_code"] = _stop(p)
            elif p.proc.poll() is None:
                summary["controller_exit_code"] = _stop(p)
    summary.update(_merge(run_dir))
    summary["run_dir"] = str(run_dir)
    with open(run_dir / "summary.json", "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, sort_keys=True)
        fh.write("\n")
    cycles_path = run_dir / "cycles.npz"
    if options.plots and cycles_path.exists():
        with np.load(cycles_path) as data:
            cycles = {k: data[k] for k in data.files}
        if len(cycles["t"]):
            title = f"{scenario.name}, {options.strategy} mode {options.mode}"
            plot_run(cycles, run_dir, title)
    if options.out is None:
        link_latest(run_dir, Path(options.runs_root))
    return summary


def write_endpoints(
    run_dir: Path, *, feed: str, debug: Sequence[str], cell: str = "default"
) -> Path:
    """``run_dir/endpoints.json``: where ``swerve view`` finds a running cell."""
    path = run_dir / "endpoints.json"
    doc = {"feed": feed, "debug": list(debug), "cell": cell}
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return path


def start_view(
    connect: Sequence[str],
    run_dir: Path,
    *,
    host: str,
    port: int,
    status_stream: IO[str],
    cell: str = "default",
) -> _Process:
    """Start the live view (``python -m viewer``), wait until it serves, say where.

    Its log is ``run_dir/view.log`` and what it drew ``view_summary.json``; the
    page's address goes to ``status_stream``.
    """
    view = _start(
        "view",
        [
            "viewer",
            *(x for endpoint in connect for x in ("--connect", endpoint)),
            "--cell",
            cell,
            "--host",
            host,
            "--port",
            str(port if port else spare_port(host)),
            "--summary",
            str(run_dir / "view_summary.json"),
        ],
        run_dir / "view.log",
        None,
    )
    url = _wait_ready(view).split("live view on ", 1)[-1].split(" ", 1)[0]
    status_stream.write(f"the live view: open {url} in a browser\n")
    status_stream.flush()
    return view


def _merge(run_dir: Path) -> dict[str, Any]:
    """The controller's summary plus the emulator's robot-side and ground truth.

    ``config`` holds both processes' effective configurations by table
    (``controller``, ``robot_emulator``); ``version`` the project's;
    ``scheduling`` what real-time priority each was granted, by the same names.
    """
    out = read_json(run_dir / "controller_summary.json")
    emu = read_json(run_dir / "emulator_summary.json")
    # Each process's effective configuration under its table name.
    out["config"] = {**out.get("config", {}), **emu.get("config", {})}
    out.setdefault("version", emu.get("version"))
    out["scheduling"] = {
        "controller": out.get("scheduling"),
        "robot_emulator": emu.get("scheduling"),
    }
    if emu:
        out["latency_us"] = emu.get("control_latency_us")
        out["late_commands"] = emu.get("late_commands")
        out["skipped_commands"] = emu.get("skipped_commands")
        out["commands_received"] = emu.get("commands_received")
        out["lost_commands"] = emu.get("lost_commands")
        out["reordered_commands"] = emu.get("reordered_commands")
        out["watchdog_trips"] = emu.get("watchdog_trips")
        out["rejected_commands"] = emu.get("rejected_commands")
        out["robot_tick_overruns"] = emu.get("tick_overruns")
        out["robot_ticks"] = emu.get("ticks")
        out["robot_missed_ticks"] = emu.get("missed_ticks")
        out["min_clearance_m"] = emu.get("min_clearance_m")
        out["contacts"] = emu.get("contacts")
        out["contact_ticks"] = emu.get("contact_ticks")
        out["min_self_clearance_m"] = emu.get("min_self_clearance_m")
        out["self_contacts"] = emu.get("self_contacts")
        out["clearance_source"] = emu.get("clearance_source")
        out["protective_stop"] = emu.get("protective_stop")
        out["robot_at_rest_at_exit"] = emu.get("at_rest")
    return out
