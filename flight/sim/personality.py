"""What makes the simulated autopilot look like PX4 or like ArduCopter: identity, mode numbering, rates, params.

Pure tables and small pure functions; the behaviour that uses them lives in `flight.sim.autopilot`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.control.types import ConfigError, FlightMode

PX4 = "px4"
ARDUPILOT = "ardupilot"
AUTOPILOTS = (PX4, ARDUPILOT)


@dataclass(frozen=True)
class ModeSpec:
    """One flight mode of one autopilot."""

    name: str  # the autopilot's own name, e.g. "AUTO.LOITER" or "GUIDED"
    custom_mode: int  # the HEARTBEAT custom_mode value
    neutral: str  # flight.control.types.FlightMode name
    behaviour: str  # one of BEHAVIOURS: what the simulated vehicle does in this mode
    needs_position: bool  # refused (mode change and arming) until the estimator has a global position
    armable: bool = True  # arming allowed while in this mode


# behaviour names used by the autopilot loop
HOLD, TAKEOFF, LAND, RTL, OFFBOARD, GUIDED, MISSION = (
    "hold",
    "takeoff",
    "land",
    "rtl",
    "offboard",
    "guided",
    "mission",
)
BEHAVIOURS = (HOLD, TAKEOFF, LAND, RTL, OFFBOARD, GUIDED, MISSION)


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4 packs main mode into byte 2 and sub mode into byte 3 of custom_mode (px4_custom_mode.h)."""
    return (main_mode << 16) | (sub_mode << 24)


def px4_split_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_PX4_MODES = (
    ModeSpec("MANUAL", px4_custom_mode(1), FlightMode.MANUAL, HOLD, False),
    ModeSpec("ALTCTL", px4_custom_mode(2), FlightMode.ALTCTL, HOLD, False),
    ModeSpec("POSCTL", px4_custom_mode(3), FlightMode.POSCTL, HOLD, True),
    ModeSpec("AUTO.READY", px4_custom_mode(4, 1), FlightMode.HOLD, HOLD, True),
    ModeSpec("AUTO.TAKEOFF", px4_custom_mode(4, 2), FlightMode.TAKEOFF, TAKEOFF, True),
    ModeSpec("AUTO.LOITER", px4_custom_mode(4, 3), FlightMode.HOLD, HOLD, True),
    ModeSpec("AUTO.MISSION", px4_custom_mode(4, 4), FlightMode.MISSION, MISSION, True),
    ModeSpec("AUTO.RTL", px4_custom_mode(4, 5), FlightMode.RTL, RTL, True),
    ModeSpec("AUTO.LAND", px4_custom_mode(4, 6), FlightMode.LAND, LAND, True),
    ModeSpec("ACRO", px4_custom_mode(5), FlightMode.MANUAL, HOLD, False),
    ModeSpec("OFFBOARD", px4_custom_mode(6), FlightMode.OFFBOARD, OFFBOARD, True),
    ModeSpec("STABILIZED", px4_custom_mode(7), FlightMode.STABILIZE, HOLD, False),
)

# ArduCopter custom_mode numbers (mode.h); only the modes the simulator can fly are listed.
_AP_MODES = (
    ModeSpec("STABILIZE", 0, FlightMode.STABILIZE, HOLD, False),
    ModeSpec("ACRO", 1, FlightMode.MANUAL, HOLD, False),
    ModeSpec("ALT_HOLD", 2, FlightMode.ALTCTL, HOLD, False),
    ModeSpec("AUTO", 3, FlightMode.MISSION, MISSION, True, armable=False),
    ModeSpec("GUIDED", 4, FlightMode.GUIDED, GUIDED, True),
    ModeSpec("LOITER", 5, FlightMode.LOITER, HOLD, True),
    ModeSpec("RTL", 6, FlightMode.RTL, RTL, True, armable=False),
    ModeSpec("LAND", 9, FlightMode.LAND, LAND, False, armable=False),
    ModeSpec("POSHOLD", 16, FlightMode.POSCTL, HOLD, True),
    ModeSpec("BRAKE", 17, FlightMode.BRAKE, HOLD, True, armable=False),
)


@dataclass(frozen=True)
class ParamSpec:
    """A parameter as the autopilot declares it: MAV_PARAM_TYPE and default."""

    name: str
    param_type: int
    default: float


def _f(name: str, value: float) -> ParamSpec:
    return ParamSpec(name, mav.MAV_PARAM_TYPE_REAL32, float(value))


def _i32(name: str, value: int) -> ParamSpec:
    return ParamSpec(name, mav.MAV_PARAM_TYPE_INT32, float(value))


def _i16(name: str, value: int) -> ParamSpec:
    return ParamSpec(name, mav.MAV_PARAM_TYPE_INT16, float(value))


def _i8(name: str, value: int) -> ParamSpec:
    return ParamSpec(name, mav.MAV_PARAM_TYPE_INT8, float(value))


_PX4_PARAMS = (
    _i32("SYS_AUTOSTART", 10040),  # SIH quadrotor
    _i32("SYS_HITL", 0),
    _i32("MAV_SYS_ID", 1),
    _i32("MAV_COMP_ID", 1),
    _i32("CAL_ACC0_ID", 1310988),
    _i32("CAL_GYRO0_ID", 1310988),
    _i32("CAL_MAG0_ID", 197388),
    _i32("COM_ARM_WO_GPS", 1),
    _i32("COM_RC_IN_MODE", 1),
    _i32("COM_OBL_RC_ACT", 0),
    _i32("NAV_RCL_ACT", 2),
    _i32("NAV_DLL_ACT", 0),
    _i32("COM_LOW_BAT_ACT", 0),
    _f("COM_OF_LOSS_T", 1.0),  # offboard signal lost after this long without setpoints
    _f("COM_DISARM_PRFLT", 10.0),
    _f("COM_DISARM_LAND", 2.0),
    _f("MIS_TAKEOFF_ALT", 2.5),
    _f("MPC_TKO_SPEED", 1.5),
    _f("MPC_TKO_RAMP_T", 3.0),
    _f("MPC_LAND_SPEED", 0.7),
    _f("MPC_XY_CRUISE", 5.0),
    _f("MPC_XY_VEL_MAX", 12.0),
    _f("MPC_Z_VEL_MAX_UP", 3.0),
    _f("MPC_Z_VEL_MAX_DN", 1.5),
    _f("MPC_YAWRAUTO_MAX", 45.0),
    _f("MC_YAWRATE_MAX", 200.0),
    _f("RTL_RETURN_ALT", 30.0),  # SIH airframe's return altitude in the traces
    _f("RTL_DESCEND_ALT", 30.0),
    _i32("GF_ACTION", 1),  # 1 = warning only
    _f("GF_MAX_HOR_DIST", 0.0),  # 0 = no horizontal fence
    _f("GF_MAX_VER_DIST", 0.0),
    _f("BAT_LOW_THR", 0.15),
    _f("BAT_CRIT_THR", 0.07),
    _f("BAT_EMERGEN_THR", 0.05),
    # mount: -1 = no gimbal driver (PX4's default); 4 = MAVLink gimbal protocol v2 in, with MNT_MODE_OUT 2 =
    # a MAVLink gimbal device (component 154) behind PX4's gimbal manager (flight.sim.gimbal)
    _i32("MNT_MODE_IN", -1),
    _i32("MNT_MODE_OUT", 0),
)

_AP_STREAM_GROUPS = (
    "RAW_SENS",
    "EXT_STAT",
    "RC_CHAN",
    "RAW_CTRL",
    "POSITION",
    "EXTRA1",
    "EXTRA2",
    "EXTRA3",
    "PARAMS",
    "ADSB",
)

_AP_PARAMS = (
    _i16("SYSID_THISMAV", 1),
    _i16("SYSID_MYGCS", 255),
    _i8("FRAME_CLASS", 1),
    _i8("FRAME_TYPE", 1),
    _i16("ARMING_CHECK", 1),
    _i8("DISARM_DELAY", 10),
    _f("GUID_TIMEOUT", 3.0),  # GUIDED velocity/attitude target timeout, s
    _f("WPNAV_SPEED", 1000.0),  # cm/s
    _f("WPNAV_SPEED_UP", 250.0),
    _f("WPNAV_SPEED_DN", 150.0),
    _f("WPNAV_ACCEL_Z", 100.0),
    _f("PILOT_SPEED_UP", 250.0),
    _i16("LAND_SPEED", 50),  # cm/s final descent
    _i16("LAND_SPEED_HIGH", 0),
    _i32("RTL_ALT", 1500),  # cm
    _i16("RTL_SPEED", 0),
    _i8("FS_GCS_ENABLE", 0),
    _f("FS_GCS_TIMEOUT", 5.0),
    _i8("FS_THR_ENABLE", 1),
    _i32("GUID_OPTIONS", 0),
    _i8("FENCE_ENABLE", 0),
    _i8("FENCE_ACTION", 1),
    _f("FENCE_RADIUS", 300.0),
    _f("FENCE_ALT_MAX", 100.0),
    _i8("BATT_FS_LOW_ACT", 0),
    _f("BATT_LOW_VOLT", 14.0),
    _i32("BATT_CAPACITY", 3300),
    _i8("EK3_ENABLE", 1),
    _i8("AHRS_EKF_TYPE", 3),
    # mount 1: 0 = none (ArduPilot's default); any other type makes the autopilot its gimbal manager
    _i8("MNT1_TYPE", 0),
    _i16("MNT1_PITCH_MIN", -90),  # deg
    _i16("MNT1_PITCH_MAX", 20),  # deg
) + tuple(_i16(f"SR{port}_{group}", 0) for port in range(4) for group in _AP_STREAM_GROUPS)


# ArduPilot's stream groups (GCS_Mavlink.cpp): REQUEST_DATA_STREAM / SRx_* rates apply to all messages of a group.
AP_STREAM_GROUP_MESSAGES: dict[str, tuple[int, ...]] = {
    "RAW_SENS": (mav.MAVLINK_MSG_ID_RAW_IMU, mav.MAVLINK_MSG_ID_SCALED_PRESSURE),
    "EXT_STAT": (
        mav.MAVLINK_MSG_ID_SYS_STATUS,
        mav.MAVLINK_MSG_ID_GPS_RAW_INT,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mav.MAVLINK_MSG_ID_POWER_STATUS,
    ),
    "RC_CHAN": (mav.MAVLINK_MSG_ID_RC_CHANNELS,),
    "RAW_CTRL": (),
    "POSITION": (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    "EXTRA1": (mav.MAVLINK_MSG_ID_ATTITUDE,),
    "EXTRA2": (mav.MAVLINK_MSG_ID_VFR_HUD,),
    "EXTRA3": (
        mav.MAVLINK_MSG_ID_BATTERY_STATUS,
        mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        mav.MAVLINK_MSG_ID_SYSTEM_TIME,
    ),
    "PARAMS": (),
    "ADSB": (),
}

# MAV_DATA_STREAM_* id -> ArduPilot group name(s)
AP_DATA_STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    mav.MAV_DATA_STREAM_ALL: tuple(AP_STREAM_GROUP_MESSAGES),
    mav.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_SENS",),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: ("EXT_STAT",),
    mav.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHAN",),
    mav.MAV_DATA_STREAM_RAW_CONTROLLER: ("RAW_CTRL",),
    mav.MAV_DATA_STREAM_POSITION: ("POSITION",),
    mav.MAV_DATA_STREAM_EXTRA1: ("EXTRA1",),
    mav.MAV_DATA_STREAM_EXTRA2: ("EXTRA2",),
    mav.MAV_DATA_STREAM_EXTRA3: ("EXTRA3",),
}

# PX4's default streams on its onboard/API link, Hz of simulated time (mavlink_main.cpp, MAVLINK_MODE_ONBOARD-ish,
# trimmed to what the simulator produces).
_PX4_DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}


@dataclass(frozen=True)
class Personality:
    """Identity and tables of one autopilot."""

    name: str
    mav_autopilot: int
    modes: tuple[ModeSpec, ...]
    initial_mode: str
    hold_mode: str  # where a failsafe or a finished take-off goes
    params: tuple[ParamSpec, ...]
    default_rates_hz: dict[int, float] = field(default_factory=dict)  # streamed unasked
    flight_sw_version: int = 0
    capabilities: int = 0
    param_bytewise: bool = False  # PX4 sends int params bit-for-bit in the float; ArduPilot casts
    heartbeat_on_mode_change: bool = False  # ArduPilot sends a HEARTBEAT at once on every mode change
    local_setpoint_frames: tuple[int, ...] = ()  # MAV_FRAMEs accepted in SET_POSITION_TARGET_LOCAL_NED

    def mode(self, name: str) -> ModeSpec:
        for spec in self.modes:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def mode_by_custom(self, custom_mode: int) -> ModeSpec | None:
        for spec in self.modes:
            if spec.custom_mode == custom_mode:
                return spec
        return None

    def resolve_mode_name(self, name: str) -> ModeSpec:
        """Accept the autopilot's own mode name or a neutral FlightMode name (case-insensitive)."""
        upper = name.strip().upper()
        for spec in self.modes:
            if spec.name == upper:
                return spec
        aliases = {"HOLD": self.hold_mode, "LOITER": "LOITER" if self.name == ARDUPILOT else "AUTO.LOITER"}
        if upper in aliases:
            return self.mode(aliases[upper])
        for spec in self.modes:
            if spec.neutral == upper:
                return spec
        allowed = sorted({s.name for s in self.modes} | {s.neutral for s in self.modes})
        raise ConfigError(f"mode={name!r} is not a {self.name} mode; allowed: {', '.join(allowed)}")


def _version(major: int, minor: int, patch: int) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 255  # 255 = FIRMWARE_VERSION_TYPE_OFFICIAL


_COMMON_CAPS = (
    mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

PX4_PERSONALITY = Personality(
    name=PX4,
    mav_autopilot=mav.MAV_AUTOPILOT_PX4,
    modes=_PX4_MODES,
    initial_mode="AUTO.LOITER",
    hold_mode="AUTO.LOITER",
    params=_PX4_PARAMS,
    default_rates_hz=_PX4_DEFAULT_RATES_HZ,
    flight_sw_version=_version(1, 15, 0),
    capabilities=_COMMON_CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    param_bytewise=True,
    local_setpoint_frames=(mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_NED),
)

ARDUPILOT_PERSONALITY = Personality(
    name=ARDUPILOT,
    mav_autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_AP_MODES,
    initial_mode="STABILIZE",
    hold_mode="LOITER",
    params=_AP_PARAMS,
    default_rates_hz={},  # ArduPilot streams nothing but HEARTBEAT until asked
    flight_sw_version=_version(4, 6, 0),
    capabilities=_COMMON_CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    param_bytewise=False,
    heartbeat_on_mode_change=True,
    local_setpoint_frames=(
        mav.MAV_FRAME_LOCAL_NED,
        mav.MAV_FRAME_LOCAL_OFFSET_NED,
        mav.MAV_FRAME_BODY_NED,
        mav.MAV_FRAME_BODY_OFFSET_NED,
    ),
)


def personality(name: str) -> Personality:
    if name == PX4:
        return PX4_PERSONALITY
    if name == ARDUPILOT:
        return ARDUPILOT_PERSONALITY
    raise ConfigError(f"autopilot={name!r} is not supported; allowed: {', '.join(AUTOPILOTS)}")
