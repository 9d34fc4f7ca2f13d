"""The setpoint-loss failsafe's mode selection (sim_vehicle.failsafe)."""

from __future__ import annotations

import pytest

from sim_vehicle.failsafe import FailsafeConfig, Mode, select_mode

DT = 0.1


@pytest.mark.timeout(10)
def test_guided_hold_then_fallback_as_the_setpoint_ages() -> None:
    config = FailsafeConfig(hold_s=0.5)
    assert select_mode(10.0, None, config, DT) is Mode.FALLBACK
    assert select_mode(10.0, 10.0, config, DT) is Mode.GUIDED
    assert select_mode(10.0, 9.9, config, DT) is Mode.GUIDED  # the normal zero-order hold
    assert select_mode(10.0, 9.8, config, DT) is Mode.HOLD
    assert select_mode(10.0, 9.5, config, DT) is Mode.HOLD
    assert select_mode(10.0, 9.4, config, DT) is Mode.FALLBACK


@pytest.mark.timeout(10)
def test_near_touchdown_a_setpoint_is_held_for_a_fraction_of_the_time_to_go() -> None:
    config = FailsafeConfig(hold_s=0.5, hold_tgo_fraction=0.1)
    assert select_mode(40.0, 39.7, config, DT, time_to_go_s=10.0) is Mode.HOLD  # 0.3 <= 0.5
    assert select_mode(48.0, 47.7, config, DT, time_to_go_s=2.0) is Mode.FALLBACK  # 0.3 > 0.2
    assert select_mode(48.0, 47.8, config, DT, time_to_go_s=2.0) is Mode.HOLD
    assert select_mode(49.5, 49.3, config, DT, time_to_go_s=0.5) is Mode.FALLBACK
    assert select_mode(49.5, 49.4, config, DT, time_to_go_s=0.5) is Mode.GUIDED  # unaffected


@pytest.mark.timeout(10)
def test_bad_failsafe_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="hold_s"):
        FailsafeConfig(hold_s=-1.0)
    with pytest.raises(ValueError, match="hold_tgo_fraction"):
        FailsafeConfig(hold_tgo_fraction=float("nan"))
