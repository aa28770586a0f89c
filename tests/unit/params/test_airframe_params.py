"""The airframe's parameters: PX4's CA_ROTOR_COUNT / CA_ROTORn_* (read-only: the airframe comes from the
configuration), MC_AIRMODE and ATC_ROT_FAIL (live: the allocation is re-solved on the next tick, the law and its
state untouched)."""

from __future__ import annotations

import math

import pytest

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.controller import AttitudeController
from attctl.core.laws import AttitudeState
from attctl.params.table import PARAM_INDEX, LiveSettings, ParamError, get_param, set_param


def _live(*sets: str) -> tuple[AttctlConfig, LiveSettings]:
    cfg = load_config(AttctlConfig, None, list(sets))
    return cfg, LiveSettings.from_config(cfg)


def test_ca_rotor_parameters_are_the_geometry_as_px4_names_it() -> None:
    cfg, live = _live("airframe.preset=hexa_x")
    g = cfg.airframe.geometry()
    assert get_param(live, "CA_ROTOR_COUNT") == 6.0
    for i, r in enumerate(g.rotors):
        values = [get_param(live, f"CA_ROTOR{i}_{s}") for s in ("PX", "PY", "PZ", "AX", "AY", "AZ", "CT", "KM")]
        assert values == [*r.position, *r.axis, r.ct, r.km]
    assert get_param(live, "CA_ROTOR0_PY") == pytest.approx(0.232)  # PX4's hexa X: rotor 1 on the right
    assert get_param(live, "CA_ROTOR0_KM") < 0  # ... spinning clockwise
    for s in ("PX", "CT", "KM"):  # rotors beyond the count exist as in PX4, at 0
        assert get_param(live, f"CA_ROTOR7_{s}") == 0.0
    _, live4 = _live()
    assert get_param(live4, "CA_ROTOR_COUNT") == 4.0
    assert get_param(live4, "CA_ROTOR0_PX") == pytest.approx(-0.232)  # the paper's rotor 1 is aft


def test_ca_rotor_parameters_are_read_only() -> None:
    _, live = _live()
    for name in ("CA_ROTOR_COUNT", "CA_ROTOR0_PX", "CA_ROTOR3_KM"):
        with pytest.raises(ParamError, match="read-only.*airframe.preset"):
            set_param(live, name, 0.5)
    assert "CA_ROTOR7_AZ" in PARAM_INDEX and "CA_ROTOR8_PX" not in PARAM_INDEX


def test_airmode_and_failed_rotors_are_validated() -> None:
    _, live = _live("airframe.preset=hexa_x")
    assert set_param(live, "MC_AIRMODE", 2).airmode == 2
    for bad in (3, -1, 0.5, math.nan):
        with pytest.raises(ParamError, match="MC_AIRMODE"):
            set_param(live, "MC_AIRMODE", bad)
    assert set_param(live, "ATC_ROT_FAIL", 1 + 8).failed_rotors == (0, 3)
    with pytest.raises(ParamError, match="beyond rotor 6"):
        set_param(live, "ATC_ROT_FAIL", 64)
    with pytest.raises(ParamError, match="leaves no rotor"):
        set_param(live, "ATC_ROT_FAIL", 63)
    with pytest.raises(Exception, match="failed_rotors.*beyond"):
        load_config(AttctlConfig, None, ["controller.failed_rotors=[5]"])


def test_a_failure_or_airmode_change_in_flight_re_solves_the_allocation_and_keeps_the_law() -> None:
    cfg, live = _live("airframe.preset=hexa_x", "controller.law=snftbsc")
    ctl = AttitudeController(cfg.airframe.model(), live)
    state = AttitudeState((0.05, -0.04, 0.1), (0.2, -0.1, 0.3))
    for k in range(200):
        ctl.update(k * 1e-3, 1e-3, state, "HOLD", 0.0, None, True)
    law = ctl.law
    estimate = list(law.d_hat)  # type: ignore[attr-defined]
    assert any(abs(v) > 1e-6 for v in estimate)  # SNFTBSC's disturbance estimate has moved
    live = set_param(live, "ATC_ROT_FAIL", 1)
    ctl.configure(live)
    assert ctl.law is law and ctl.allocator.failed == (0,)
    assert list(law.d_hat) == estimate  # type: ignore[attr-defined]
    out = ctl.update(0.2, 1e-3, state, "HOLD", 0.0, None, True)
    assert out.rotor_speed[0] == 0.0 and out.controls[0] == 0.0 and len(out.controls) == 6
    live = set_param(live, "MC_AIRMODE", 1)
    ctl.configure(live)
    assert ctl.allocator.airmode == 1 and ctl.allocator.failed == (0,) and ctl.law is law
