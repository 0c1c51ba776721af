"""Run directories: stamped names, the latest link, reading summaries back."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from deploy.rundir import link_latest, read_json, stamped_dir


def test_stamped_dir_is_the_local_start_time_under_the_root() -> None:
    path = stamped_dir("runs/soak", "-case2-I")
    assert path.parent == Path("runs/soak")
    assert re.fullmatch(r"\d{8}-\d{6}-case2-I", path.name), path.name
    assert not path.exists()


def test_latest_points_at_the_newest_run(tmp_path: Path) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    first.mkdir()
    second.mkdir()
    link_latest(first, tmp_path)
    assert (tmp_path / "latest").resolve() == first.resolve()
    link_latest(second, tmp_path)
    assert (tmp_path / "latest").resolve() == second.resolve()


def test_a_latest_link_that_cannot_be_made_is_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    link_latest(tmp_path, tmp_path / "no" / "such" / "root")
    assert "could not update" in caplog.text
    assert not (tmp_path / "no").exists()


def test_read_json_of_a_summary_missing_or_broken_is_empty(tmp_path: Path) -> None:
    good = tmp_path / "good.json"
    good.write_text('{"contacts": 0}')
    broken = tmp_path / "broken.json"
    broken.write_text('{"contacts": ')
    assert read_json(good) == {"contacts": 0}
    assert read_json(broken) == {}
    assert read_json(tmp_path / "missing.json") == {}
