"""Run directories: one per run under a root, named by its start, and ``latest``.

Every deploy tool (``python -m deploy``, ``deploy.compare``, ``deploy.cell``,
``deploy.soak``, ``deploy.faults``) writes a run into
``<root>/<YYYYmmdd-HHMMSS>[-suffix]/`` unless given ``--out``, points
``<root>/latest`` at it, and reads the processes' JSON summaries back from it.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

__all__ = ["link_latest", "read_json", "stamped_dir"]

log = logging.getLogger(__name__)


def stamped_dir(root: str | Path, suffix: str = "") -> Path:
    """``<root>/<local start time>[suffix]`` (not created)."""
    return Path(root) / f"{time.strftime('%Y%m%d-%H%M%S')}{suffix}"


def link_latest(target: Path, root: Path) -> None:
    """Point ``<root>/latest`` at ``target``; a failure is logged, not raised.

    A run that worked is not failed for its convenience link (e.g. on a file
    system without symlinks).
    """
    latest = root / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        latest.symlink_to(target.resolve(), target_is_directory=True)
    except OSError as exc:
        log.warning("could not update %s: %s", latest, exc)


def read_json(path: Path) -> dict[str, Any]:
    """A process's JSON summary; ``{}`` when it is missing or unreadable.

    A process that died early writes no summary: its fields are then absent
    from the merged one rather than failing the whole run's report.
    """
    try:
        with open(path, encoding="utf-8") as fh:
            data: dict[str, Any] = json.load(fh)
            return data
    except (OSError, ValueError):
        return {}
