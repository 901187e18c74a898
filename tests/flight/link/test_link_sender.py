"""Unit tests of the FlightLink policy with a fake backend and a fake clock: no sockets, no threads by default.

Covers setpoint-first engagement, stale-command decay, clamping, takeover, link loss and the safe stop.
"""
from __future__ import annotations

import itertools
import math
import threading
import time

import pytest

from flight.control.types import (
    CommandRejected,
    ConfigError,
    FlightMode,
    LinkTimeout,
    VehicleState,
    VelocityBodyCmd,
)
from flight.link.config import LinkConfig
from flight.link.sender import FlightLink


class FakeClock:
    def __init__(self, start_s: float = 100.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> float:
        self.now_s += dt_s
        return self.now_s


class FakeBackend:
    """Implements flight.link.sender.LinkBackend; records every call in order; the vehicle obeys mode changes at once."""

    name = "fake"

    def __init__(self, clock: FakeClock, autopilot: str = "px4", reject: set[str] | None = None) -> None:
        self.autopilot = autopilot
        self.follow_mode = FlightMode.OFFBOARD if autopilot == "px4" else FlightMode.GUIDED
        self.clock = clock
        self.calls: list[tuple] = []
        self.sink = None
        self.reject = reject or set()
        self.mode = FlightMode.HOLD if autopilot == "px4" else FlightMode.LOITER
        self.ready = {"heartbeat": True, "position": True, "home": True}

    def open(self, sink, timeout_s: float) -> None:
        self.sink = sink
        self.calls.append(("open",))
        self.heartbeat()
        sink.on_state(VehicleState(time_s=self.clock(), armed=True, in_air=True, relative_alt_m=10.0,
                                   flight_mode=self.mode))

    def heartbeat(self, mode: str | None = None) -> None:
        self.mode = mode or self.mode
        self.sink.on_heartbeat(self.clock(), self.mode)

    def readiness(self) -> dict[str, bool]:
        return dict(self.ready)

    def ekf_uses_gps(self) -> bool:
        return True

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        self.calls.append(("setpoint", cmd))

    def stop_setpoints(self) -> None:
        self.calls.append(("stop_setpoints",))

    def set_mode(self, mode: str) -> None:
        self.calls.append(("set_mode", mode))
        if mode in self.reject:
            raise CommandRejected(f"set mode {mode}", "MAV_RESULT_DENIED")
        self.heartbeat(mode)

    def arm(self) -> None:
        self.calls.append(("arm",))

    def takeoff(self, alt_m: float) -> None:
        self.calls.append(("takeoff", alt_m))

    def close(self) -> None:
        self.calls.append(("close",))

    def setpoints(self) -> list[VelocityBodyCmd]:
        return [c[1] for c in self.calls if c[0] == "setpoint"]

    def index(self, call: tuple) -> int:
        return self.calls.index(call)


def make_link(autopilot: str = "px4", **cfg) -> tuple[FlightLink, FakeBackend, FakeClock]:
    clock = FakeClock()
    backend = FakeBackend(clock, autopilot)
    link = FlightLink(backend, LinkConfig(**cfg), clock=clock, start_threads=False)
    link.open()
    return link, backend, clock


def test_nothing_is_sent_before_start_follow():
    link, backend, clock = make_link()
    link.send(VelocityBodyCmd(forward_m_s=1.0))
    assert link.tick(clock.advance(0.05)) is None
    assert backend.setpoints() == []
    assert not link.following


def test_px4_streams_setpoints_before_switching_to_offboard():
    link, backend, _clock = make_link("px4", prime_setpoints=4)
    link.start_follow()
    first_mode_change = backend.index(("set_mode", FlightMode.OFFBOARD))
    setpoints_before = [c for c in backend.calls[:first_mode_change] if c[0] == "setpoint"]
    assert len(setpoints_before) >= 4
    assert all(c[1] == VelocityBodyCmd() for c in setpoints_before)  # priming is hover, not an old command
    assert link.following


def test_ardupilot_switches_to_guided_and_streams_body_velocity():
    link, backend, clock = make_link("ardupilot")
    link.start_follow()
    assert ("set_mode", FlightMode.GUIDED) in backend.calls
    link.send(VelocityBodyCmd(forward_m_s=2.0, yawspeed_deg_s=10.0))
    assert link.tick(clock.advance(0.05)) == VelocityBodyCmd(forward_m_s=2.0, yawspeed_deg_s=10.0)


def test_stale_command_decays_to_zero_and_is_never_resent():
    link, _backend, clock = make_link(command_timeout_s=0.5)
    link.start_follow()
    link.send(VelocityBodyCmd(forward_m_s=3.0, yawspeed_deg_s=20.0))
    sent = [link.tick(clock.advance(0.05)) for _ in range(9)]  # 0.45 s: still fresh
    assert all(s.forward_m_s == 3.0 for s in sent)
    after = [link.tick(clock.advance(0.05)) for _ in range(20)]  # 0.5 .. 1.45 s: stale
    assert after[0].forward_m_s == 3.0 or after[0].is_zero()  # the boundary tick may go either way
    assert all(s.is_zero() for s in after[1:])
    assert link.stats()["stale_decays"] == 1
    link.send(VelocityBodyCmd(forward_m_s=1.0))  # a fresh command flies again
    assert link.tick(clock.advance(0.05)).forward_m_s == 1.0
    assert link.stats()["stale_decays"] == 1


def test_commands_are_clamped_and_counted():
    link, _backend, clock = make_link(max_forward_m_s=4.0, max_backward_m_s=1.0, max_lateral_m_s=2.0,
                                     max_vertical_m_s=0.5, max_yawspeed_deg_s=30.0)
    link.start_follow()
    link.send(VelocityBodyCmd(forward_m_s=10.0, right_m_s=-5.0, down_m_s=2.0, yawspeed_deg_s=-90.0))
    assert link.tick(clock.advance(0.05)) == VelocityBodyCmd(4.0, -2.0, 0.5, -30.0)
    link.send(VelocityBodyCmd(forward_m_s=-3.0, right_m_s=math.nan, down_m_s=math.inf, yawspeed_deg_s=10.0))
    assert link.tick(clock.advance(0.05)) == VelocityBodyCmd(-1.0, 0.0, 0.0, 10.0)
    link.send(VelocityBodyCmd(forward_m_s=1.0))
    assert link.stats()["clamped"] == 2


def test_pilot_takeover_stops_sending_and_never_reengages():
    link, backend, clock = make_link()
    link.start_follow()
    link.send(VelocityBodyCmd(forward_m_s=2.0))
    link.tick(clock.advance(0.05))
    backend.heartbeat(FlightMode.POSCTL)  # the pilot flips the mode switch
    assert link.events.pilot_takeover.is_set()
    assert not link.following
    n_before = len(backend.setpoints())
    for _ in range(20):
        link.send(VelocityBodyCmd(forward_m_s=2.0))
        link.tick(clock.advance(0.05))
    assert len(backend.setpoints()) == n_before
    assert ("stop_setpoints",) in backend.calls  # the library's own re-send is switched off too
    link.stop_follow()
    link.close()
    assert [c for c in backend.calls if c[0] == "set_mode"] == [("set_mode", FlightMode.OFFBOARD)]


def test_our_own_mode_changes_are_not_takeovers():
    link, backend, _clock = make_link("ardupilot", ardupilot_hold_mode="LOITER")
    link.start_follow()
    link.request_action("rtl")
    assert not link.events.pilot_takeover.is_set()
    assert ("set_mode", FlightMode.RTL) in backend.calls


def test_stop_follow_sends_zero_then_holds():
    for autopilot, hold_cfg, hold_mode in (("px4", "BRAKE", FlightMode.HOLD), ("ardupilot", "BRAKE", "BRAKE"),
                                           ("ardupilot", "LOITER", "LOITER")):
        link, backend, clock = make_link(autopilot, ardupilot_hold_mode=hold_cfg)
        link.start_follow()
        link.send(VelocityBodyCmd(forward_m_s=2.0))
        link.tick(clock.advance(0.05))
        link.stop_follow()
        i_hold = backend.index(("set_mode", hold_mode))
        assert backend.calls[i_hold - 1] == ("setpoint", VelocityBodyCmd())
        assert not link.following
        assert link.tick(clock.advance(0.05)) is None


class _SlowHoldBackend(FakeBackend):
    """The hold mode takes a while: meanwhile a control loop that has not stopped yet sends a new command and
    the sender ticks (the race SIGTERM to `fly` once lost)."""

    def set_mode(self, mode: str) -> None:
        if mode != self.follow_mode:
            self.sink.send(VelocityBodyCmd(forward_m_s=1.0, down_m_s=0.1))
            self.sink.tick(self.clock.advance(0.05))
            self.sink.tick(self.clock.advance(0.05))
        super().set_mode(mode)


@pytest.mark.parametrize("leave", ["stop_follow", "hold", "land"])
def test_a_command_during_the_safe_stop_never_replaces_its_zeros(leave: str):
    clock = FakeClock()
    backend = _SlowHoldBackend(clock, "ardupilot")
    link = FlightLink(backend, LinkConfig(), clock=clock, start_threads=False)
    link.open()
    link.start_follow()
    link.send(VelocityBodyCmd(forward_m_s=2.0))
    link.tick(clock.advance(0.05))
    n_before = len(backend.setpoints())
    link.stop_follow() if leave == "stop_follow" else link.request_action(leave)
    during = backend.setpoints()[n_before:]
    assert len(during) == 4 and all(c == VelocityBodyCmd() for c in during), during
    assert link.stats()["dropped_while_stopping"] == 1
    # after the stop a command is stored but never streamed (not following)
    link.send(VelocityBodyCmd(forward_m_s=1.0))
    assert link.tick(clock.advance(0.05)) is None


class _RealSlowHoldBackend(FakeBackend):
    def set_mode(self, mode: str) -> None:
        if mode != self.follow_mode:
            time.sleep(0.15)  # the hold mode takes a few sender periods to be acknowledged
        super().set_mode(mode)


def test_a_control_thread_racing_the_safe_stop_with_the_real_sender():
    backend = _RealSlowHoldBackend(FakeClock(), "ardupilot")
    backend.clock = time.monotonic
    link = FlightLink(backend, LinkConfig(setpoint_rate_hz=50.0), start_threads=True)
    link.open()
    stop = threading.Event()

    def control() -> None:
        while not stop.is_set():
            link.send(VelocityBodyCmd(forward_m_s=1.0))
            time.sleep(0.001)

    worker = threading.Thread(target=control, daemon=True)
    try:
        link.start_follow()
        worker.start()
        time.sleep(0.3)
        link.stop_follow()
        calls = list(backend.calls)
        i_hold = calls.index(("set_mode", "BRAKE"))
        # from the stop's first zero on, nothing but zeros: the hold was being set while the loop still sent
        first_zero = max(i for i, c in enumerate(calls[:i_hold]) if c != ("setpoint", VelocityBodyCmd()))
        after = [c[1] for c in calls[first_zero + 1:] if c[0] == "setpoint"]
        assert len(after) >= 4 and all(c == VelocityBodyCmd() for c in after), after
        assert link.stats()["dropped_while_stopping"] > 0
    finally:
        stop.set()
        worker.join(timeout=2.0)
        link.close()


def test_link_loss_is_flagged_after_the_configured_time_and_cleared_on_return():
    link, backend, clock = make_link(link_loss_s=1.0)
    link.tick(clock.advance(0.9))
    assert not link.events.link_lost.is_set()
    link.tick(clock.advance(0.2))
    assert link.events.link_lost.is_set()
    assert link.stats()["link_losses"] == 1
    backend.heartbeat()
    assert not link.events.link_lost.is_set()


def test_refused_follow_raises_command_rejected_and_sets_event():
    clock = FakeClock()
    backend = FakeBackend(clock, "px4", reject={FlightMode.OFFBOARD})
    link = FlightLink(backend, LinkConfig(), clock=clock, start_threads=False)
    link.open()
    with pytest.raises(CommandRejected) as info:
        link.start_follow()
    assert info.value.result == "MAV_RESULT_DENIED"
    assert link.events.command_rejected.is_set()
    assert not link.following
    assert link.tick(clock.advance(0.05)) is None


def test_start_follow_refuses_on_the_ground():
    link, backend, clock = make_link()
    backend.sink.on_state(VehicleState(time_s=clock.advance(0.01), armed=False, in_air=False))
    with pytest.raises(CommandRejected, match="armed and in the air"):
        link.start_follow()
    assert ("set_mode", FlightMode.OFFBOARD) not in backend.calls


def test_exception_in_with_block_runs_the_safe_stop():
    link, backend, _clock = make_link()
    with pytest.raises(RuntimeError), link:
        link.start_follow()
        link.send(VelocityBodyCmd(forward_m_s=2.0))
        raise RuntimeError("application crashed")
    assert ("set_mode", FlightMode.HOLD) in backend.calls
    assert backend.calls[-1] == ("close",)


def test_wait_ready_names_what_is_missing():
    link, backend, _clock = make_link()
    backend.ready["home"] = False
    with pytest.raises(LinkTimeout, match="home"):
        link.wait_ready(timeout_s=0.0)


def test_sender_thread_streams_at_the_configured_rate():
    backend = FakeBackend(FakeClock(), "px4")
    backend.clock = time.monotonic
    link = FlightLink(backend, LinkConfig(setpoint_rate_hz=50.0), start_threads=True)
    link.open()
    try:
        link.start_follow()
        n0, t0 = len(backend.setpoints()), time.monotonic()
        time.sleep(1.0)
        n1, t1 = len(backend.setpoints()), time.monotonic()
        rate = (n1 - n0) / (t1 - t0)
        assert 30.0 < rate < 55.0  # generous: the test machine is loaded
    finally:
        link.close()


def test_operator_action_is_sent_even_after_a_takeover():
    link, backend, _clock = make_link()
    link.start_follow()
    backend.heartbeat(FlightMode.POSCTL)
    assert link.events.pilot_takeover.is_set()
    link.request_action("land")
    assert backend.calls[-2:] == [("set_mode", FlightMode.LAND), ("stop_setpoints",)]
    assert all(c[0] != "setpoint" for c in backend.calls[backend.index(("set_mode", FlightMode.LAND)):])
    with pytest.raises(ConfigError, match="'hold', 'land', 'rtl'"):
        link.request_action("flip")


def test_a_dying_sender_stops_the_library_stream():
    class SteppingClock(FakeClock):
        def __call__(self) -> float:  # every reading is one sender period later: the loop never waits
            return self.advance(0.05)

    clock = SteppingClock()
    backend = FakeBackend(clock, "px4")
    link = FlightLink(backend, LinkConfig(), clock=clock, start_threads=False)
    link.open()
    link.start_follow()

    def broken_tick(now_s, send=True):
        raise RuntimeError("bug in the sender")

    link.tick = broken_tick  # the loop keeps going a few times, then gives up and stops the stream
    link._sender_loop()
    assert backend.calls[-1] == ("stop_setpoints",)
    assert not link.following


class TimedBackend(FakeBackend):
    """A FakeBackend on the wall clock that also records when each setpoint went out."""

    def __init__(self) -> None:
        super().__init__(FakeClock(), "px4")
        self.clock = time.monotonic
        self.sent_at: list[tuple[float, VelocityBodyCmd]] = []

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        super().send_setpoint(cmd)
        self.sent_at.append((time.monotonic(), cmd))


def _first_send_of(backend: TimedBackend, cmd: VelocityBodyCmd, deadline_s: float) -> float | None:
    while time.monotonic() < deadline_s:
        for t, c in list(backend.sent_at):
            if c == cmd:
                return t
        time.sleep(0.001)
    return None


@pytest.mark.parametrize("on_new", [True, False])
def test_a_fresh_command_goes_out_at_once_or_at_the_next_tick(on_new):
    backend = TimedBackend()
    # a 2.5 Hz floor: the next tick is up to 400 ms away, an immediate send is a few ms
    link = FlightLink(backend, LinkConfig(setpoint_rate_hz=2.5, send_on_new_command=on_new), start_threads=True)
    link.open()
    try:
        link.start_follow()
        ticks = len(backend.sent_at)
        deadline = time.monotonic() + 1.0
        while len(backend.sent_at) == ticks and time.monotonic() < deadline:  # a floor tick just went out:
            time.sleep(0.001)  # from here the next one is a whole 400 ms period away
        delays = []
        for k in range(3):
            time.sleep(0.13)  # somewhere inside the 400 ms period
            cmd = VelocityBodyCmd(forward_m_s=0.5 + 0.1 * k)
            t_sent = time.monotonic()
            link.send(cmd)
            t_out = _first_send_of(backend, cmd, t_sent + 1.0)
            assert t_out is not None, "the command was never sent"
            delays.append(t_out - t_sent)
        if on_new:
            assert max(delays) < 0.1  # at once (generous: a loaded test machine)
        else:
            assert min(delays) > 0.1  # waited for the 2.5 Hz tick
    finally:
        link.close()


def test_immediate_sends_are_capped_and_the_floor_rate_still_holds():
    backend = TimedBackend()
    link = FlightLink(backend, LinkConfig(setpoint_rate_hz=10.0, max_setpoint_rate_hz=25.0), start_threads=True)
    link.open()
    try:
        link.start_follow()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:  # commands at ~500 Hz: the stream must stay at the 25 Hz cap
            link.send(VelocityBodyCmd(forward_m_s=1.0, yawspeed_deg_s=(time.monotonic() - t0)))
            time.sleep(0.002)
        t1 = time.monotonic()
        burst = [t for t, _ in backend.sent_at if t0 + 0.1 <= t <= t1]
        assert len(burst) <= 0.9 * 25 + 3
        gaps = [b - a for a, b in itertools.pairwise(burst)]
        assert min(gaps) > 0.8 / 25.0
        # no new commands: the floor timer keeps streaming the last one at >= 10 Hz (until it goes stale)
        time.sleep(0.3)
        quiet = [t for t, _ in backend.sent_at if t1 + 0.01 <= t <= t1 + 0.3]
        assert len(quiet) >= 2
    finally:
        link.close()


def test_send_on_new_command_must_be_a_bool_and_the_cap_above_the_floor():
    with pytest.raises(ConfigError, match="send_on_new_command"):
        LinkConfig(send_on_new_command="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="max_setpoint_rate_hz.*at least setpoint_rate_hz"):
        LinkConfig(setpoint_rate_hz=40.0, max_setpoint_rate_hz=30.0)


class _TimedBackend(FakeBackend):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.sent_at: list[tuple[float, VelocityBodyCmd]] = []

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        self.sent_at.append((time.monotonic(), cmd))
        super().send_setpoint(cmd)


def test_a_phase_locked_stream_keeps_its_rate_and_sends_each_command_soon_after_it_arrives():
    backend = _TimedBackend(FakeClock(), "px4")
    backend.clock = time.monotonic
    cfg = LinkConfig(setpoint_rate_hz=30.0, send_on_new_command=False, phase_lock=True, phase_margin_ms=3.0)
    link = FlightLink(backend, cfg, start_threads=True)
    link.open()
    stored: dict[float, float] = {}
    try:
        link.start_follow()
        t_next = time.monotonic() + 0.0157  # half a period off the ticks, at the command rate
        for k in range(1, 120):  # 4 s of commands at 30 Hz
            time.sleep(max(0.0, t_next - time.monotonic()))
            stored[k * 0.01] = time.monotonic()
            link.send(VelocityBodyCmd(forward_m_s=k * 0.01))
            t_next += 1.0 / 30.0
        stats = link.stats()
    finally:
        link.close()
    first = {}  # each command of the last 2 s: how long it waited for its first send (if it got one)
    for t, c in backend.sent_at:
        if c.forward_m_s in stored and stored[c.forward_m_s] > stored[0.6]:
            first.setdefault(c.forward_m_s, t - stored[c.forward_m_s])
    waits = sorted(first.values())
    assert stats["phase_locked"] is True
    assert len(waits) >= 15  # on a loaded machine two commands may meet within one tick: one is never sent
    assert waits[len(waits) // 2] < 0.012  # unlocked, the median wait would be ~16 ms
    assert 28.5 < stats["rate_hz"] < 31.5


def test_a_hover_not_yet_sent_is_never_coalesced_away_by_the_next_command():
    # the control loop hovers on a video stall (zero) and resumes on the next frame before the sender ran: the
    # vehicle must still get the zero first, then the new command (never 2 m/s -> 0.05 m/s with no stop between)
    link, backend, clock = make_link()
    link.start_follow()
    link.send(VelocityBodyCmd(forward_m_s=2.0))
    assert link.tick(clock.advance(0.05)).forward_m_s == 2.0
    link.send(VelocityBodyCmd())  # the hover
    resumed = VelocityBodyCmd(forward_m_s=0.05)
    link.send(resumed)  # slewed from the hover's zero
    assert link.tick(clock.advance(0.05)).is_zero()
    assert link.tick(clock.advance(0.05)) == resumed
    assert link.tick(clock.advance(0.05)) == resumed
    # once the vehicle has the zero, zeros and commands replace each other as before
    link.send(VelocityBodyCmd())
    assert link.tick(clock.advance(0.05)).is_zero()
    link.send(VelocityBodyCmd())
    link.send(VelocityBodyCmd(forward_m_s=0.1))
    assert link.tick(clock.advance(0.05)).forward_m_s == 0.1
    # a command that replaces a command (no hover between) is coalesced: the newest goes out
    link.send(VelocityBodyCmd(forward_m_s=0.2))
    link.send(VelocityBodyCmd(forward_m_s=0.3))
    assert link.tick(clock.advance(0.05)).forward_m_s == 0.3
    sent = [c.forward_m_s for c in backend.setpoints()]
    assert sent[-6:] == [0.0, 0.05, 0.05, 0.0, 0.1, 0.3]


def test_a_hover_goes_out_under_the_rate_cap_before_the_command_after_it():
    backend = TimedBackend()
    link = FlightLink(backend, LinkConfig(setpoint_rate_hz=10.0, max_setpoint_rate_hz=25.0), start_threads=True)
    link.open()
    try:
        link.start_follow()
        moving, resumed = VelocityBodyCmd(forward_m_s=2.0), VelocityBodyCmd(forward_m_s=0.05)
        link.send(moving)
        assert _first_send_of(backend, moving, time.monotonic() + 1.0) is not None
        with link._lock:  # both handed before the sender can run (as when a frame follows the stall at once)
            link.send(VelocityBodyCmd())  # the hover: it goes out at the cap's time ...
            link.send(resumed)  # ... and this one, handed meanwhile, one cap interval after it
        t_resumed = _first_send_of(backend, resumed, time.monotonic() + 1.0)
        assert t_resumed is not None
        sent = [c for _, c in backend.sent_at]
        last_moving = max(i for i, c in enumerate(sent) if c == moving)
        after_moving = sent[last_moving + 1:]
        assert after_moving[0].is_zero() and resumed in after_moving[1:], after_moving[:4]
    finally:
        link.close()
