"""The checkpoint writer (a file replaced whole or not at all) and its schedule."""

from __future__ import annotations

from pathlib import Path
from typing import IO

import pytest

from sim_vehicle.checkpoint import CheckpointSchedule, replace_atomically


@pytest.mark.timeout(10)
def test_a_replaced_file_has_the_new_bytes_and_a_plain_files_mode(tmp_path: Path) -> None:
    path, plain = tmp_path / "lander.json", tmp_path / "plain.json"
    plain.write_text("{}")
    replace_atomically(path, lambda f: f.write(b"old"))
    replace_atomically(path, lambda f: f.write(b"new"))
    assert path.read_bytes() == b"new"
    assert path.stat().st_mode == plain.stat().st_mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lander.json", "plain.json"]


@pytest.mark.timeout(10)
def test_a_write_that_fails_leaves_the_previous_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "lander.npz"
    replace_atomically(path, lambda f: f.write(b"checkpoint 1"))

    def fails_halfway(file: IO[bytes]) -> None:
        file.write(b"checkpoint 2, half of it")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_atomically(path, fails_halfway)
    assert path.read_bytes() == b"checkpoint 1"
    assert [p.name for p in tmp_path.iterdir()] == ["lander.npz"]


@pytest.mark.timeout(10)
def test_checkpoints_fall_on_the_grid_and_a_late_check_does_not_pile_them_up() -> None:
    schedule = CheckpointSchedule(next_s=10.0, interval_s=1.0)
    assert not schedule.due(9.99)
    assert schedule.due(10.0)
    assert not schedule.due(10.5)
    assert schedule.due(13.5)  # three and a half intervals late: one checkpoint, not four
    assert schedule.next_s == 14.0
    assert not schedule.due(13.9)


@pytest.mark.timeout(10)
def test_a_fleets_checkpoints_are_spread_over_the_interval() -> None:
    """200 vehicles (system ids 1..200): no tenth of the interval holds more than a quarter
    above its even share of 20 first checkpoints."""
    firsts = [CheckpointSchedule.spread(5.0, key, interval_s=1.0).next_s for key in range(1, 201)]
    assert all(5.0 <= t < 6.0 for t in firsts)
    per_tenth = [sum(1 for t in firsts if k / 10 <= t - 5.0 < (k + 1) / 10) for k in range(10)]
    assert max(per_tenth) <= 25, per_tenth
