"""Pure tables of the simulated autopilot: mode numbering, parameter encodings, addresses and config checks."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from flight.control.types import ConfigError, FlightMode
from flight.sim.params import ParamStore, decode_value, encode_value
from flight.sim.personality import (
    ARDUPILOT_PERSONALITY,
    PX4_PERSONALITY,
    personality,
    px4_custom_mode,
    px4_split_custom_mode,
)
from flight.sim.transport import parse_address
from tests.flight.sim.test_sim_support import mav


@pytest.mark.parametrize(
    ("name", "main", "sub"),
    [
        ("MANUAL", 1, 0),
        ("ALTCTL", 2, 0),
        ("POSCTL", 3, 0),
        ("AUTO.READY", 4, 1),
        ("AUTO.TAKEOFF", 4, 2),
        ("AUTO.LOITER", 4, 3),
        ("AUTO.MISSION", 4, 4),
        ("AUTO.RTL", 4, 5),
        ("AUTO.LAND", 4, 6),
        ("ACRO", 5, 0),
        ("OFFBOARD", 6, 0),
        ("STABILIZED", 7, 0),
    ],
)
def test_sim_px4_custom_mode_main_and_sub_in_bytes_2_and_3(name, main, sub):
    custom = PX4_PERSONALITY.mode(name).custom_mode
    assert custom == main * 0x10000 + sub * 0x1000000
    assert px4_split_custom_mode(custom) == (main, sub)
    assert PX4_PERSONALITY.mode_by_custom(custom).name == name


@pytest.mark.parametrize(
    ("name", "number"),
    [
        ("STABILIZE", 0),
        ("ALT_HOLD", 2),
        ("AUTO", 3),
        ("GUIDED", 4),
        ("LOITER", 5),
        ("RTL", 6),
        ("LAND", 9),
        ("BRAKE", 17),
    ],
)
def test_sim_ardupilot_mode_numbers_from_the_facts_page(name, number):
    assert ARDUPILOT_PERSONALITY.mode(name).custom_mode == number


def test_sim_mode_names_resolve_from_neutral_and_own_names():
    assert PX4_PERSONALITY.resolve_mode_name("hold").name == "AUTO.LOITER"
    assert PX4_PERSONALITY.resolve_mode_name(FlightMode.OFFBOARD).custom_mode == px4_custom_mode(6)
    assert ARDUPILOT_PERSONALITY.resolve_mode_name("HOLD").name == "LOITER"
    assert ARDUPILOT_PERSONALITY.resolve_mode_name(FlightMode.ALTCTL).name == "ALT_HOLD"
    assert ARDUPILOT_PERSONALITY.resolve_mode_name("brake").neutral == FlightMode.BRAKE
    with pytest.raises(ConfigError, match="allowed"):
        PX4_PERSONALITY.resolve_mode_name("GUIDED")
    with pytest.raises(ConfigError):
        personality("betaflight")


def test_sim_identity_fields():
    assert PX4_PERSONALITY.mav_autopilot == 12 and ARDUPILOT_PERSONALITY.mav_autopilot == 3
    assert PX4_PERSONALITY.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert ARDUPILOT_PERSONALITY.capabilities & mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not ARDUPILOT_PERSONALITY.default_rates_hz  # ArduPilot streams only when asked
    assert PX4_PERSONALITY.default_rates_hz[mav.MAVLINK_MSG_ID_ATTITUDE] > 0


def _is_signalling_nan_pattern(value: int) -> bool:
    bits = value & 0xFFFFFFFF
    return (bits >> 23) & 0xFF == 0xFF and bits & 0x7FFFFF and not bits & 0x400000


@given(
    st.integers(min_value=-(2**31), max_value=2**31 - 1).filter(lambda v: not _is_signalling_nan_pattern(v))
)
def test_sim_bytewise_int32_round_trips(value):
    # Python floats are doubles: an int32 whose bits spell a signalling NaN comes back quieted (known limit,
    # -8388607..-4194305 and 2139095041..2143289343; no simulated parameter takes such values).
    wire = encode_value(value, mav.MAV_PARAM_TYPE_INT32, bytewise=True)
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == value
    assert decode_value(wire, mav.MAV_PARAM_TYPE_INT32, bytewise=True) == value


def test_sim_cast_encoding_and_integer_clamping():
    assert encode_value(7, mav.MAV_PARAM_TYPE_INT16, bytewise=False) == 7.0
    store = ParamStore(ARDUPILOT_PERSONALITY.params, bytewise=False)
    assert store.set("DISARM_DELAY", 1000.0).value == 127.0  # INT8 range
    assert store.set("SR0_POSITION", 4.6).value == 5.0
    assert store.set("NO_SUCH", 1.0) is None
    assert store.set("SR0_POSITION", math.nan) is None
    entry = store.entry("GUID_TIMEOUT")
    assert entry.value == 3.0 and store.entry_at(entry.index).name == "GUID_TIMEOUT"
    px4 = ParamStore(PX4_PERSONALITY.params, bytewise=True)
    wire = px4.wire_value(px4.entry("SYS_AUTOSTART"))
    assert px4.set_from_wire("SYS_AUTOSTART", wire).value == 10040.0


@pytest.mark.parametrize(
    ("text", "kind", "port"),
    [
        ("udp:127.0.0.1:14540", "udp", 14540),
        ("udpin://127.0.0.1:0", "udp", 0),
        ("tcp:localhost:5760", "tcp", 5760),
        ("tcpin:127.0.0.2:5762", "tcp", 5762),
    ],
)
def test_sim_parse_address_accepts_loopback_forms(text, kind, port):
    addr = parse_address(text)
    assert (addr.kind, addr.port) == (kind, port) and addr.host.startswith("127.")


@pytest.mark.parametrize(
    "text",
    [
        "udp:0.0.0.0:14540",
        "tcp:192.168.0.1:5760",
        "udp:127.0.0.1",
        "udp:127.0.0.1:x",
        "udp:127.0.0.1:70000",
        "serial:/dev/ttyS0:57600",
        "udp:example.com:1",
        "14540",
    ],
)
def test_sim_parse_address_rejects_with_the_key(text):
    with pytest.raises(ConfigError, match="gcs_out"):
        parse_address(text, "gcs_out")
