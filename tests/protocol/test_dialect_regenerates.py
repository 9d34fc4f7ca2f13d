"""The checked-in generated dialect is exactly what mavgen makes from pdg.xml today."""

from __future__ import annotations

from pathlib import Path

import pytest

from protocol.dialect import regenerate
from protocol.dialect.generated import pdg as mav

pytestmark = pytest.mark.timeout(120)


def test_regenerating_gives_the_checked_in_file(tmp_path: Path) -> None:
    generated = regenerate.regenerate(tmp_path)
    checked_in = regenerate.GENERATED_DIR / regenerate.MODULE_NAME
    # mavgen's header names the XML files by base name only and carries no date: compare all.
    assert generated.read_bytes() == checked_in.read_bytes(), (
        "protocol/dialect/generated/pdg.py is stale: run python -m protocol.dialect.regenerate"
    )


def test_dialect_ids_are_private_and_free() -> None:
    ids = {
        mav.MAVLINK_MSG_ID_PDG_MASS: "PDG_MASS",
        mav.MAVLINK_MSG_ID_PDG_VEHICLE: "PDG_VEHICLE",
        mav.MAVLINK_MSG_ID_PDG_MISSION: "PDG_MISSION",
        mav.MAVLINK_MSG_ID_PDG_GUIDANCE_DIAG: "PDG_GUIDANCE_DIAG",
    }
    assert sorted(ids) == [52500, 52501, 52502, 52503]
    taken: set[int] = set()
    for xml in regenerate.PYMAVLINK_XML_DIR.glob("*.xml"):
        text = xml.read_text(encoding="utf-8")
        taken |= {i for i in ids if f'<message id="{i}"' in text}
    assert not taken, f"ids also used by a pymavlink dialect: {sorted(taken)}"
    for i, name in ids.items():
        assert mav.mavlink_map[i].msgname == name


def test_announcement_fields_are_doubles() -> None:
    for message in (mav.MAVLink_pdg_vehicle_message, mav.MAVLink_pdg_mission_message):
        assert set(message.fieldtypes) == {"double"}
