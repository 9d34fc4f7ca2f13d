"""Hostile and careless inputs to the real ``pdg`` command: each is refused at start, with exit
2 and an error naming the bad field and file, and writes nothing outside its output folder."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from pdg_errors import ConfigError
from protocol.private_files import require_private_file
from protocol.signing import generate_key
from service.launcher import free_port
from tests.pdg_command import pdg

PAPER = resources.files("sim_vehicle").joinpath("scenarios/paper.toml").read_text()
CASE_1_GRID = (
    "grid = { rx_m = { start = -1800.0, stop = 2000.0, step = 200.0 }, rz_m = 1500.0, "
    "vx_m_s = 100.0, vz_m_s = -75.0 }"
)


def _scenario(tmp_path: Path, *edits: tuple[str, str]) -> Path:
    """The paper's scenario with each ``(old, new)`` edit made once, as a file."""
    text = PAPER
    for old, new in edits:
        assert old in text, old  # guard against a no-op edit
        text = text.replace(old, new, 1)
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def _files_under(folder: Path) -> set[Path]:
    return {p for p in folder.rglob("*") if not p.is_dir()}


@pytest.mark.timeout(60)
def test_a_name_that_climbs_out_of_its_folder_is_refused_and_writes_nothing_outside(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run" / "out"
    done = pdg("vehicle", "--name", "../escaped", "--out", str(out), "--start-timeout", "1")
    assert done.returncode == 2, done.stderr
    assert "--name: '../escaped' may hold only letters, digits" in done.stderr
    assert _files_under(tmp_path) == _files_under(out)  # pdg.log at most, inside out


@pytest.mark.timeout(60)
def test_a_vehicle_file_linked_outside_its_folder_is_refused(tmp_path: Path) -> None:
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    out.mkdir()
    elsewhere.mkdir()
    (out / "lander-c1-00.tlog").symlink_to(elsewhere / "stolen.tlog")
    done = pdg(
        "vehicle",
        *("--ics", "0", "--transport", "udp", "--start-timeout", "1", "--out", str(out)),
    )
    assert done.returncode == 2, done.stderr
    assert f"--out: {out / 'lander-c1-00.tlog'} resolves to {elsewhere.resolve()}" in done.stderr
    assert not any(elsewhere.iterdir())


@pytest.mark.timeout(60)
def test_a_huge_grid_is_refused_before_it_is_built(tmp_path: Path) -> None:
    """10,000 x 10,000 initial states: building them would take minutes and gigabytes; the
    count is refused from the axes alone (the subprocess timeout is the hang guard)."""
    huge = (
        "grid = { rx_m = { start = 0.0, stop = 9999.0, step = 1.0 }, "
        "rz_m = { start = 1000.0, stop = 10999.0, step = 1.0 }, vx_m_s = 100.0, vz_m_s = -75.0 }"
    )
    scenario = _scenario(tmp_path, (CASE_1_GRID, huge))
    done = pdg("vehicle", "--scenario", str(scenario), "--out", str(tmp_path / "out"), timeout=30)
    assert done.returncode == 2, done.stderr
    assert (
        f"{scenario}: cases[0].grid: has 100000000 initial states; at most 10000 in a scenario"
        in done.stderr
    )


@pytest.mark.timeout(60)
def test_a_microsecond_sample_is_refused(tmp_path: Path) -> None:
    """tf_s = 1 s at dt_s = 1e-6 s is a million samples of ten sub-steps each, which used to
    load and then fly for hours."""
    scenario = _scenario(tmp_path, ("tf_s = 50.0", "tf_s = 1.0"), ("dt_s = 0.1", "dt_s = 1e-6"))
    done = pdg("vehicle", "--scenario", str(scenario), "--out", str(tmp_path / "out"), timeout=30)
    assert done.returncode == 2, done.stderr
    assert f"{scenario}: mission.dt_s: must be >= 0.001 s" in done.stderr


@pytest.mark.timeout(60)
def test_stats_into_a_missing_folder_is_refused_at_start(tmp_path: Path) -> None:
    folder = tmp_path / "missing" / "dir"
    done = pdg(
        "service", "--stats", str(folder / "stats.json"), "--port", str(free_port()), timeout=30
    )
    assert done.returncode == 2, done.stderr
    assert f"--stats: folder {folder} does not exist" in done.stderr


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("content", "reason"),
    [(None, "cannot read: No such file or directory"), ("{ mode: ", "not a zenoh configuration")],
    ids=["missing", "malformed"],
)
def test_a_zenoh_config_that_cannot_be_loaded_is_named(
    tmp_path: Path, content: str | None, reason: str
) -> None:
    config = tmp_path / "zenoh.json5"
    if content is not None:
        config.write_text(content)
    done = pdg("service", "--zenoh-config", str(config), timeout=30)
    assert done.returncode == 2, done.stderr
    assert f"{config}: zenoh_config: {reason}" in done.stderr


@pytest.mark.timeout(60)
def test_a_world_readable_key_file_is_refused(tmp_path: Path) -> None:
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(generate_key() + "\n")
    key_file.chmod(0o644)
    done = pdg("service", "--key-file", str(key_file), "--port", str(free_port()), timeout=30)
    assert done.returncode == 2, done.stderr
    assert f"{key_file}: signing_key: mode 0644" in done.stderr
    assert f"run chmod 600 {key_file}" in done.stderr


@pytest.mark.timeout(10)
@pytest.mark.parametrize("mode", [0o640, 0o604, 0o620, 0o602, 0o710], ids=oct)
def test_a_secret_file_any_group_or_other_may_reach_is_refused(tmp_path: Path, mode: int) -> None:
    secret = tmp_path / "secret"
    secret.write_text("x")
    secret.chmod(mode)
    with pytest.raises(ConfigError, match=f"mode {mode:04o} lets group or others") as refused:
        require_private_file(secret, "keystore")
    assert (refused.value.field, refused.value.source) == ("keystore", str(secret))


@pytest.mark.timeout(10)
@pytest.mark.parametrize("mode", [0o600, 0o400], ids=oct)
def test_a_secret_file_only_its_owner_may_reach_is_taken(tmp_path: Path, mode: int) -> None:
    secret = tmp_path / "secret"
    secret.write_text("x")
    secret.chmod(mode)
    require_private_file(secret, "keystore")
