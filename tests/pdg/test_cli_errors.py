"""Bad values on the ``pdg`` command line: one line on stderr naming the flag or field, exit
status 2, no traceback, and nothing opened; and help for every flag of every command."""

from __future__ import annotations

import argparse
import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from pdg.cli import LAB_COMMANDS, build_parser
from service.launcher import free_port
from tests.pdg_command import pdg
from tests.scenario_text import PAPER_VEHICLE_AND_MISSION

PRODUCT_COMMANDS = (
    "simulate", "demo", "service", "vehicle", "reference", "campaign", "faults", "keygen",
)  # fmt: skip
ONE_CASE = """
[[cases]]
id = 1
initial_states = [{ rx_m = -2000.0, rz_m = 1600.0, vx_m_s = 100.0, vz_m_s = -75.0 }]
"""


def assert_refused(done: subprocess.CompletedProcess[str], *names: str) -> str:
    """Exit 2, no traceback, exactly one error line, naming each of ``names``; returns it."""
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    errors = [line for line in done.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, done.stderr
    for name in names:
        assert name in errors[0], errors[0]
    return errors[0]


def flown_files(folder: Path) -> list[Path]:
    """What a vehicle that was opened leaves behind (its tlog first of all)."""
    return [p for ext in ("tlog", "json", "npz") for p in folder.rglob(f"*.{ext}")]


@pytest.fixture
def regular_file(tmp_path: Path) -> Path:
    path = tmp_path / "notes.txt"
    path.write_text("keep me\n")
    return path


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (("demo", "--speed", "0"), "--speed"),
        (("vehicle", "--speed", "-1", "--insecure-no-signing"), "--speed"),
        (("simulate", "--case", "0"), "--case"),
        (("faults", "--case", "x"), "--case"),
        (("vehicle", "--ics", "1,x", "--insecure-no-signing"), "--ics"),
        (("vehicle", "--gcs-udp", ":99999", "--insecure-no-signing"), "--gcs-udp"),
        (("vehicle", "--gcs-udp", "127.0.0.1", "--insecure-no-signing"), "--gcs-udp"),
        (("vehicle", "--site", "18.4,77.5", "--insecure-no-signing"), "--site"),
        (("vehicle", "--site", "95,0,0", "--insecure-no-signing"), "--site"),
        (("vehicle", "--gcs-linger", "-1", "--insecure-no-signing"), "--gcs-linger"),
        (("lab", "compare"), "--out"),
        (("lab", "reproduce"), "--out"),
        (("simulate", "--law-params", "[1]"), "--law-params"),
        (("campaign", "--draws", "0"), "--draws"),
        (("faults", "--losses", "0.1,nan"), "--losses"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, tuple) else None,
)
def test_a_bad_flag_value_is_one_line_and_exit_2(args: tuple[str, ...], flag: str) -> None:
    line = assert_refused(pdg(*args, timeout=50), flag)
    assert line.startswith(f"pdg {args[0]}"), line
    assert line.endswith("--help)")  # the usage is there, not in the error


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "args", [("simulate", "--plots"), ("demo", "--out"), ("faults", "--plots")], ids=" ".join
)
def test_an_existing_file_is_refused_as_a_folder(args: tuple[str, ...], regular_file: Path) -> None:
    assert_refused(pdg(*args, str(regular_file), timeout=50), args[1], str(regular_file))
    assert regular_file.read_text() == "keep me\n"


@pytest.mark.timeout(60)
def test_an_ic_the_case_lacks_is_refused_before_any_vehicle_opens(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = pdg(
        "vehicle", "--ics", "3,99", "--out", str(out), "--port", str(free_port()),
        "--insecure-no-signing", timeout=50,
    )  # fmt: skip
    line = assert_refused(done, "ics", "99", "0..19")
    assert line.startswith("pdg vehicle: error: ics: ")
    assert flown_files(out) == []  # no tlog: no vehicle, and so no link, was opened


@pytest.mark.timeout(60)
def test_a_ground_port_past_65535_is_refused_before_any_vehicle_opens(tmp_path: Path) -> None:
    out = tmp_path / "out"
    done = pdg(
        "vehicle", "--gcs-udp", "127.0.0.1:65530", "--out", str(out),
        "--port", str(free_port()), "--insecure-no-signing", timeout=50,
    )  # fmt: skip
    assert_refused(done, "--gcs-udp", "65516")  # IC 19 streams to 65530 + 19
    assert flown_files(out) == []


@pytest.mark.timeout(60)
def test_a_case_the_scenario_lacks_is_refused() -> None:
    assert_refused(pdg("simulate", "--case", "9", "--quiet", timeout=50), "cases", "9")


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("fx_max_n = 2.0e6", "fx_max_n = 1e300", "vehicle.fx_max_n"),
        ("fz_max_n = 0.5e6", "fz_max_n = inf", "vehicle.fz_max_n"),
        ("wet_mass_kg = 56000.0", "wet_mass_kg = 1e-300", "vehicle.wet_mass_kg"),
        ("gravity_m_s2 = 3.7114", "gravity_m_s2 = -1e12", "mission.gravity_m_s2"),
    ],
    ids=["huge-thrust", "infinite-thrust", "tiny-mass", "huge-gravity"],
)
def test_an_absurd_scenario_value_is_refused_with_its_field(
    tmp_path: Path, old: str, new: str, field: str
) -> None:
    assert old in PAPER_VEHICLE_AND_MISSION
    scenario = tmp_path / "absurd.toml"
    scenario.write_text(PAPER_VEHICLE_AND_MISSION.replace(old, new) + ONE_CASE)
    done = pdg("simulate", "--scenario", str(scenario), "--quiet", timeout=50)
    assert_refused(done, field, str(scenario))
    assert done.stdout == ""


@pytest.mark.timeout(60)
def test_a_service_config_with_an_unknown_gain_is_refused_at_start(tmp_path: Path) -> None:
    config = tmp_path / "service.toml"
    config.write_text('[[service.vehicles]]\nmatch = "*"\nlaw = "critic"\nparams = { nope = 1 }\n')
    done = pdg(
        "service", "--config", str(config), "--port", str(free_port()), "--insecure-no-signing",
        timeout=50,
    )  # fmt: skip
    assert_refused(done, "service.vehicles[0].params", "nope", str(config))
    assert "guidance service up" not in done.stderr


def _parsers(
    parser: argparse.ArgumentParser, path: tuple[str, ...] = ("pdg",)
) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


@pytest.mark.timeout(30)
def test_every_flag_of_every_command_has_help() -> None:
    parsers = dict(_parsers(build_parser()))
    expected = {("pdg", c) for c in PRODUCT_COMMANDS} | {("pdg", "lab", c) for c in LAB_COMMANDS}
    assert expected <= parsers.keys()
    missing, options = [], 0
    for path, parser in parsers.items():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:  # each command's line in the listing
                    if not (choice.help or "").strip():
                        missing.append(f"{' '.join(path)} {choice.dest}")
                continue
            options += 1
            if not (action.help or "").strip() or action.help == argparse.SUPPRESS:
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert missing == []
    assert options > 50  # the walk reached every command's flags


COMMAND_ROW = r"^ {{4}}{}(\s|$)"
"""A command's row in argparse's listing (wrapped help text is indented further)."""


def _listed(help_text: str, name: str) -> int:
    """The index of the line of ``help_text`` that lists command ``name``."""
    lines = help_text.splitlines()
    rows = [i for i, line in enumerate(lines) if re.match(COMMAND_ROW.format(name), line)]
    assert rows, f"{name} not listed:\n{help_text}"
    return rows[0]


@pytest.mark.timeout(60)
def test_help_lists_the_product_commands_and_the_lab_apart() -> None:
    top = pdg("--help", timeout=50)
    assert top.returncode == 0, top.stderr
    rows = [_listed(top.stdout, name) for name in PRODUCT_COMMANDS]
    lab_row = _listed(top.stdout, "lab")
    assert lab_row > max(rows)  # the lab after every product command
    lab = pdg("lab", "--help", timeout=50)
    assert lab.returncode == 0, lab.stderr
    for name in ("bench", "capacity", "floor", "fuzz", "compare", "reproduce"):
        _listed(lab.stdout, name)
    for name in PRODUCT_COMMANDS:
        assert not re.search(COMMAND_ROW.format(name), lab.stdout, re.MULTILINE)
    assert_refused(pdg("bench", timeout=50), "bench")  # an experiment is not a product command
