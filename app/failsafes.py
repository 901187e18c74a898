"""The autopilot's own failsafe settings, read at connect: what the vehicle does when the application stops
commanding or the link drops, shown in the pre-flight summary and the run log, checked against the station.

Which hold modes are safe without RC input (docs/flight_link.md): PX4 Hold (AUTO.LOITER) holds position and
altitude by itself; ArduCopter BRAKE holds position and altitude by itself, while LOITER / POSHOLD / ALT_HOLD read
the throttle stick, so without RC input (or with the stick low) they descend.
"""
from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger(__name__)

PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT", "NAV_DLL_ACT", "COM_RC_IN_MODE", "RTL_RETURN_ALT",
              "GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST")
ARDUPILOT_PARAMS = ("GUID_TIMEOUT", "GUID_OPTIONS", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_THR_ENABLE",
                    "FENCE_ENABLE", "FENCE_ACTION", "FENCE_RADIUS", "FENCE_ALT_MAX", "RTL_ALT")

_PX4_RCL_ACT = {0: "disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
_PX4_OBL_RC_ACT = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                   6: "Terminate", 7: "Disarm"}
_PX4_GF_ACTION = {0: "none", 1: "warning", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}
_AP_FS_GCS = {0: "disabled", 1: "RTL", 2: "RTL (continue mission in AUTO)", 3: "SmartRTL or RTL", 4: "SmartRTL or Land",
              5: "Land", 6: "Auto DO_LAND_START or RTL", 7: "Brake or Land"}
_AP_FENCE_ACTION = {0: "report only", 1: "RTL or Land", 2: "Land", 3: "SmartRTL or RTL or Land",
                    4: "Brake or Land", 5: "SmartRTL or Land"}

# Hold modes that keep position and altitude with no RC input at all (see the module docstring).
SAFE_WITHOUT_RC = {"px4": ("HOLD", "AUTO.LOITER"), "ardupilot": ("BRAKE", "GUIDED")}


def _name(table: dict[int, str], value: float | None) -> str:
    if value is None:
        return "unknown (not answered)"
    return table.get(int(value), f"value {value:g}")


def assess(autopilot: str, params: dict[str, float | None], config: Any) -> tuple[list[str], list[str]]:
    """(lines describing what the vehicle will do, warnings where that contradicts the station). Pure."""
    limits = config.follow_config().limits
    ceiling = limits.altitude_ceiling_m
    fence = limits.geofence_radius_m
    lines: list[str] = []
    warnings: list[str] = []
    if not params:
        return ["the link backend cannot read parameters"], ["autopilot failsafes unknown (no parameter read)"]
    if autopilot == "px4":
        loss_t = params.get("COM_OF_LOSS_T")
        rc_mode = params.get("COM_RC_IN_MODE")
        no_rc_action = _name(_PX4_RCL_ACT, params.get("NAV_RCL_ACT"))
        lines.append(f"offboard loss after COM_OF_LOSS_T={loss_t} s: with RC {_name(_PX4_OBL_RC_ACT, params.get('COM_OBL_RC_ACT'))}"
                     f", without RC NAV_RCL_ACT={no_rc_action}")
        lines.append(f"data-link loss NAV_DLL_ACT={_name(_PX4_RCL_ACT, params.get('NAV_DLL_ACT'))}; RC input mode "
                     f"COM_RC_IN_MODE={rc_mode}")
        rtl = params.get("RTL_RETURN_ALT")
        lines.append(f"Return climbs to RTL_RETURN_ALT={rtl} m; geofence GF_ACTION="
                     f"{_name(_PX4_GF_ACTION, params.get('GF_ACTION'))}, GF_MAX_HOR_DIST={params.get('GF_MAX_HOR_DIST')} m, "
                     f"GF_MAX_VER_DIST={params.get('GF_MAX_VER_DIST')} m")
        if rtl is not None and rtl > ceiling and "Return" in (no_rc_action,
                                                               _name(_PX4_OBL_RC_ACT, params.get("COM_OBL_RC_ACT"))):
            warnings.append(f"PX4 offboard-loss action is Return, which climbs to RTL_RETURN_ALT={rtl:g} m, above the "
                            f"station's ceiling ({ceiling:g} m, control.follow.limits.altitude_ceiling_m)")
        elif rtl is not None and rtl > ceiling:
            warnings.append(f"RTL_RETURN_ALT={rtl:g} m is above the station's ceiling ({ceiling:g} m)")
        if loss_t is not None and loss_t > 3.0:
            warnings.append(f"COM_OF_LOSS_T={loss_t:g} s: PX4 flies the last setpoint that long after the application stops")
        hor = params.get("GF_MAX_HOR_DIST")
        if fence is not None and (hor is None or hor <= 0):
            warnings.append(f"PX4 geofence off (GF_MAX_HOR_DIST={hor}); only the station's {fence:g} m geofence applies, "
                            "and only while the application runs")
        elif fence is not None and hor is not None and hor < fence:
            warnings.append(f"PX4 geofence GF_MAX_HOR_DIST={hor:g} m is tighter than the station's {fence:g} m")
        ver = params.get("GF_MAX_VER_DIST")
        if ver is not None and 0 < ver < ceiling:
            warnings.append(f"PX4 GF_MAX_VER_DIST={ver:g} m is below the station's ceiling ({ceiling:g} m)")
    else:
        guid = params.get("GUID_TIMEOUT")
        lines.append(f"GUIDED: with no new setpoint for GUID_TIMEOUT={guid} s the velocity target is zeroed and the "
                     "vehicle brakes and holds position in GUIDED (ArduCopter GUIDED_POSVEL_TIMEOUT)")
        lines.append(f"GCS failsafe FS_GCS_ENABLE={_name(_AP_FS_GCS, params.get('FS_GCS_ENABLE'))} after "
                     f"FS_GCS_TIMEOUT={params.get('FS_GCS_TIMEOUT')} s; throttle failsafe FS_THR_ENABLE="
                     f"{params.get('FS_THR_ENABLE')}")
        enabled = params.get("FENCE_ENABLE")
        radius = params.get("FENCE_RADIUS")
        alt_max = params.get("FENCE_ALT_MAX")
        rtl_m = None if params.get("RTL_ALT") is None else params["RTL_ALT"] / 100.0  # type: ignore[operator]
        lines.append(f"fence FENCE_ENABLE={enabled}, FENCE_ACTION={_name(_AP_FENCE_ACTION, params.get('FENCE_ACTION'))}, "
                     f"FENCE_RADIUS={radius} m, FENCE_ALT_MAX={alt_max} m; RTL_ALT={rtl_m} m")
        fs_gcs = params.get("FS_GCS_ENABLE")
        if fs_gcs is not None and int(fs_gcs) in (1, 2, 3) and rtl_m is not None and rtl_m > ceiling:
            warnings.append(f"GCS failsafe is RTL, which climbs to RTL_ALT={rtl_m:g} m, above the station's ceiling "
                            f"({ceiling:g} m)")
        if fence is not None and (enabled is None or int(enabled) == 0):
            warnings.append(f"ArduPilot fence disabled (FENCE_ENABLE=0); only the station's {fence:g} m geofence applies, "
                            "and only while the application runs")
        elif fence is not None and radius is not None and radius < fence:
            warnings.append(f"ArduPilot FENCE_RADIUS={radius:g} m is tighter than the station's {fence:g} m")
        if enabled and alt_max is not None and alt_max < ceiling:
            warnings.append(f"ArduPilot FENCE_ALT_MAX={alt_max:g} m is below the station's ceiling ({ceiling:g} m)")
        hold = config.link.ardupilot_hold_mode
        if hold not in SAFE_WITHOUT_RC["ardupilot"]:
            warnings.append(f"link.ardupilot_hold_mode={hold}: LOITER reads the throttle stick; without RC input (or "
                            "with the stick low) it descends. BRAKE holds by itself")
    return lines, warnings


def check_failsafes(link: Any, config: Any, timeout_s: float = 5.0) -> dict:
    """Read the autopilot's failsafe parameters over the link and assess them against the station."""
    autopilot = config.link.autopilot
    names = PX4_PARAMS if autopilot == "px4" else ARDUPILOT_PARAMS
    try:
        params = link.read_params(list(names), timeout_s=timeout_s)
    except Exception as exc:  # noqa: BLE001 - reading is advisory: a failure is reported, never fatal
        log.warning("failsafe parameters not read: %s", exc)
        params = {}
    lines, warnings = assess(autopilot, params, config)
    return {"autopilot": autopilot, "params": params, "behaviour": lines, "warnings": warnings}


def format_failsafes(report: dict) -> list[str]:
    """The pre-flight summary lines."""
    out = [f"autopilot failsafes ({report['autopilot']}): {line}" for line in report["behaviour"]]
    out += [f"WARNING: {w}" for w in report["warnings"]]
    return out


__all__ = ["ARDUPILOT_PARAMS", "PX4_PARAMS", "SAFE_WITHOUT_RC", "assess", "check_failsafes", "format_failsafes"]
