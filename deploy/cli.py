"""``swerve``: one command for every deploy tool, ``swerve COMMAND [ARGS...]``.

Each command is a deploy tool's own ``main(argv)``, given the arguments after
the command's name unchanged, so ``swerve soak --duration 60`` is
``python -m deploy.soak --duration 60`` and each keeps its own ``--help``.
Only the chosen tool is imported (some import matplotlib or zenoh).

Exit codes: the tool's (0 done, 1 it ran and failed, 2 bad usage); 2 for an
unknown or missing command.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import Final, NamedTuple

__all__ = ["COMMANDS", "Command", "help_text", "main"]

USAGE_ERROR: Final = 2


class Command(NamedTuple):
    """One ``swerve`` subcommand.

    Attributes:
        module: The tool's module; ``python -m <module>`` runs the same.
        summary: One line for ``swerve --help``.
    """

    module: str
    summary: str


COMMANDS: Final = {
    "run": Command("deploy.run", "one scenario end to end (python -m deploy)"),
    "compare": Command("deploy.compare", "every strategy on the comparison set"),
    "cell": Command("deploy.cell", "several arms in one cell, one feed"),
    "paper": Command("deploy.paper", "the paper's Table 2: ideal vs networked"),
    "soak": Command("deploy.soak", "minutes beside a stall probe, a verdict"),
    "faults": Command("deploy.faults", "runs under delay, jitter, loss, stalls"),
    "faultproxy": Command("deploy.faultproxy", "a proxy adding those faults"),
    "stallprobe": Command("deploy.stallprobe", "how late this machine wakes"),
    "certs": Command("deploy.zenoh_secure", "certificates and zenoh TLS configs"),
    "router": Command("deploy.router", "a zenoh router for a cell across machines"),
    "view": Command("viewer.cli", "the live 3D view in the browser of a running cell"),
}
"""The subcommands by name, in the order ``swerve --help`` lists them."""


def help_text() -> str:
    """What ``swerve --help`` prints: usage and one line per command."""
    name_width = max(len(name) for name in COMMANDS)
    module_width = max(len(c.module) for c in COMMANDS.values())
    lines = [
        "usage: swerve COMMAND [ARGS...]",
        "",
        "Run, compare, soak and fault-test the swerve processes on loopback.",
        "",
        "commands (each is also `python -m MODULE`):",
        *(
            f"  {name:<{name_width}}  {c.module:<{module_width}}  {c.summary}"
            for name, c in COMMANDS.items()
        ),
        "",
        "options:",
        "  -h, --help  show this message and exit",
        "  --version   show swerve's version and exit",
        "",
        "`swerve COMMAND --help` shows a command's own options.",
    ]
    return "\n".join(lines) + "\n"


def _run(command: Command, argv: list[str]) -> int:
    """The tool's exit code; argparse's ``SystemExit`` (``--help``, bad usage) too."""
    entry: Callable[[list[str]], int] = importlib.import_module(command.module).main
    try:
        return entry(argv)
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        sys.stderr.write(f"{exc.code}\n")
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``swerve COMMAND [ARGS...]``; returns the command's exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        sys.stderr.write(help_text())
        return USAGE_ERROR
    name, rest = args[0], args[1:]
    if name in ("-h", "--help"):
        sys.stdout.write(help_text())
        return 0
    if name == "--version":
        sys.stdout.write(f"swerve {metadata.version('swerve')}\n")
        return 0
    command = COMMANDS.get(name)
    if command is None:
        sys.stderr.write(
            f"swerve: unknown command {name!r}; choose from "
            f"{', '.join(COMMANDS)} (swerve --help)\n"
        )
        return USAGE_ERROR
    return _run(command, rest)
