"""The autopilot failsafe assessment (app.failsafes.assess): each contradiction with the station is a warning."""
from __future__ import annotations

from app.config import config_dir, load
from app.failsafes import assess


def test_px4_return_above_the_ceiling_and_no_fence_are_warned() -> None:
    config = load(config_dir() / "field_px4.yaml")
    params = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "NAV_RCL_ACT": 2, "NAV_DLL_ACT": 0, "COM_RC_IN_MODE": 1,
              "RTL_RETURN_ALT": 60.0, "GF_ACTION": 1, "GF_MAX_HOR_DIST": 0.0, "GF_MAX_VER_DIST": 0.0}
    lines, warnings = assess("px4", params, config)
    assert any("NAV_RCL_ACT=Return" in line for line in lines)
    assert any("RTL_RETURN_ALT=60" in w and "ceiling" in w for w in warnings)
    assert any("geofence off" in w for w in warnings)
    params.update(RTL_RETURN_ALT=20.0, GF_MAX_HOR_DIST=500.0)
    assert assess("px4", params, config)[1] == []


def test_ardupilot_loiter_hold_and_disabled_fence_are_warned() -> None:
    config = load(config_dir() / "field_ardupilot.yaml", {"link": {"ardupilot_hold_mode": "LOITER"}})
    params = {"GUID_TIMEOUT": 3.0, "GUID_OPTIONS": 0, "FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5.0, "FS_THR_ENABLE": 1,
              "FENCE_ENABLE": 0, "FENCE_ACTION": 1, "FENCE_RADIUS": 300.0, "FENCE_ALT_MAX": 100.0, "RTL_ALT": 6000}
    _, warnings = assess("ardupilot", params, config)
    assert any("LOITER reads the throttle stick" in w for w in warnings)
    assert any("FENCE_ENABLE=0" in w for w in warnings)
    assert any("RTL_ALT=60" in w for w in warnings)


def test_unread_parameters_are_a_warning_not_an_error() -> None:
    config = load(config_dir() / "field_px4.yaml")
    assert assess("px4", {}, config)[1] == ["autopilot failsafes unknown (no parameter read)"]
