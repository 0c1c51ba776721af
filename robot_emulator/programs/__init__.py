r"""URScript programs the emulator recognises, and helpers to read scripts.

The controller uploads ``swerve_control`` (:mod:`protocol.rtde.urscript`, re-exported
here as :func:`load_swerve_program`) to a real arm's port 30003. The emulator
cannot run URScript; it reads what arrives on 30003 with the helpers here and
emulates the program it recognises:

* :func:`is_complete_program` says when a streamed upload is whole, i.e. a
  top-level ``def …():`` (or ``sec …():``) block has reached its matching
  ``end``;
* :func:`parse_program_name` names it (``rtde_control`` is SDU ur_rtde's script,
  ``swerve_control`` ours; docs/emulator.md, "Programs");
* :func:`parse_register_offset` reads the register offset ur_rtde injects as
  digits after the line ``# int register offset`` (docs/protocol.md, "ur-rtde:
  control interface": ``global reg_offset_int = # int register offset\n0 …``).

Blocks that close with ``end`` are ``def``, ``sec``, ``thread``, ``if``,
``while`` and ``for``; ``elif`` and ``else`` continue the ``if`` they belong
to. Comments (``#`` to the end of the line) and string literals are ignored, so
an ``end`` inside either does not count. A string that is not closed on its line
ends there: URScript strings do not span lines, and this keeps one bad quote
from hiding the rest of an upload.

Pure: no sockets, clocks or threads (an import-linter contract).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Final

from protocol.rtde.urscript import SWERVE_PROGRAM_FILE, load_swerve_program

__all__ = [
    "SWERVE_PROGRAM_FILE",
    "is_complete_program",
    "load_swerve_program",
    "parse_program_name",
    "parse_register_offset",
]

_BLOCK_OPENERS: Final = frozenset({"def", "sec", "thread", "if", "while", "for"})
_PROGRAM_OPENERS: Final = frozenset({"def", "sec"})

# A comment, or a string literal in either quote with backslash escapes. The
# closing quote is optional so an unterminated string ends at the newline.
_NOT_CODE: Final = re.compile(r"""#[^\n]*|"(?:[^"\\\n]|\\.)*"?|'(?:[^'\\\n]|\\.)*'?""")
_WORD: Final = re.compile(r"\b[A-Za-z_]\w*")
_PROGRAM_HEADER: Final = re.compile(r"def\s+(?P<name>[A-Za-z_]\w*)\s*\(\s*\)\s*:")
_INT_REGISTER_OFFSET: Final = re.compile(
    r"#[ \t]*int register offset[ \t]*\r?\n[ \t]*(?P<offset>\d+)"
)


def _code_only(text: str) -> str:
    """``text`` with comments and string literals blanked, offsets preserved."""
    return _NOT_CODE.sub(lambda match: " " * len(match[0]), text)


def _words_with_depth(code: str) -> Iterator[tuple[re.Match[str], int]]:
    """Each word of ``code`` with the block depth before it."""
    depth = 0
    for match in _WORD.finditer(code):
        word = match[0]
        yield match, depth
        if word in _BLOCK_OPENERS:
            depth += 1
        elif word == "end" and depth > 0:
            depth -= 1


def parse_program_name(script: str) -> str | None:
    """The name of the first top-level ``def NAME():`` in a URScript text.

    Args:
        script: URScript source, e.g. what arrived on port 30003.

    Returns:
        ``NAME``, or None if no top-level parameterless ``def`` header is
        there (yet).
    """
    code = _code_only(script)
    for match, depth in _words_with_depth(code):
        if depth == 0 and match[0] == "def":
            header = _PROGRAM_HEADER.match(code, match.start())
            if header is not None:
                return header["name"]
    return None


def parse_register_offset(script: str) -> int | None:
    """The integer register offset ur_rtde injected into its script.

    ur_rtde writes the offset as digits at the start of the line after
    ``# int register offset`` (0, or 24 with upper-range registers).

    Args:
        script: The text of ur_rtde's ``rtde_control`` program.

    Returns:
        The offset, or None if the marker or its digits are missing.
    """
    match = _INT_REGISTER_OFFSET.search(script)
    return int(match["offset"]) if match is not None else None


def is_complete_program(text: str) -> bool:
    r"""Whether a whole top-level ``def …():`` … ``end`` has been received.

    Only complete lines count: text after the last newline may still be
    arriving (``en`` could become ``end``, and ``end`` could become
    ``endpoint = 1``), so ``"def f():\nend"`` is not complete until its
    newline arrives. ur_rtde and the controller end their uploads with
    ``"end\n"``.

    Args:
        text: Everything received so far on the connection.

    Returns:
        True once a top-level ``def`` or ``sec`` block is closed by its
        matching ``end``.
    """
    complete_lines = text[: text.rfind("\n") + 1]
    code = _code_only(complete_lines)
    in_program = False
    for match, depth in _words_with_depth(code):
        word = match[0]
        if depth == 0 and word in _BLOCK_OPENERS:
            in_program = word in _PROGRAM_OPENERS
        elif depth == 1 and word == "end" and in_program:
            return True
    return False
