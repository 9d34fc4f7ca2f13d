"""``pdg lab fuzz``: hostile input never crashes the decoders and never becomes a setpoint."""

from __future__ import annotations

import numpy as np
import pytest

from lab.fuzz import KINDS, fuzz_service, fuzz_vehicle


@pytest.mark.timeout(120)
@pytest.mark.parametrize("target", [fuzz_service, fuzz_vehicle], ids=["service", "vehicle"])
def test_hostile_input_is_rejected_and_counted(target: object) -> None:
    tally = target(3000, np.random.default_rng(12))  # type: ignore[operator]
    assert set(tally.inputs) == set(KINDS)  # every kind was drawn
    assert tally.crashes == 0
    assert tally.outputs_from_rejected == 0
    assert "false_rejection" not in tally.rejections  # every legitimate message got through
    assert tally.legitimate == 300
    reasons = set(tally.rejections)
    for expected in ("decode:bad_crc", "decode:truncated", "decode:non_finite", "decode:bad_magic"):
        assert expected in reasons, reasons


@pytest.mark.timeout(60)
def test_the_service_rejects_impostors_and_strangers_by_name() -> None:
    tally = fuzz_service(1000, np.random.default_rng(3))
    assert tally.rejections["wrong_system"] == tally.inputs["wrong_system"]
    # strangers all claim system 77: the first to claim it is asked to announce itself, the
    # others are refused the id while it holds it
    refused = tally.rejections["no_announcement"] + tally.rejections["system_id_in_use"]
    assert refused == tally.inputs["unknown_vehicle"]
    assert tally.outputs_from_rejected == 0


@pytest.mark.timeout(60)
def test_the_vehicle_refuses_setpoints_from_elsewhere_or_absurd() -> None:
    tally = fuzz_vehicle(1000, np.random.default_rng(4))
    for reason in ("setpoint_from_other_system", "setpoint_from_future", "decode:wrong_target"):
        assert tally.rejections[reason] > 0, reason
    assert tally.outputs_from_rejected == 0
