"""Recorded real-autopilot step responses (../shared/reference/autopilot_traces) against the simulated vehicle:
the setpoint schedule, a lock-step replay of it through the simulated autopilot, step metrics and the comparison.

`python -m flight.sim.traces TRACES_DIR [--plot OUT_DIR] [--json | --markdown]` prints the comparison table (and
draws the overlay plots of docs/sim_autopilot.md; --markdown adds the repeat run B where its metrics have the figure). No sockets, no clocks: the replay steps the simulator in simulated time.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flight.sim.autopilot import SimAutopilot, SimConfig

SEND_DT_S = 0.05  # the recorders streamed setpoints at 20 Hz
LAST_SEND_S = 58.95  # the last setpoint; nothing is sent from 59.0 s until the land command at 65 s
END_S = 65.0

# (t_start_s, t_end_s, forward_m_s, right_m_s, down_m_s, yawspeed_deg_s, label); the recorders' schedule.py
SEGMENTS: tuple[tuple[float, float, float, float, float, float, str], ...] = (
    (0.0, 2.0, 0.0, 0.0, 0.0, 0.0, "zero_start"),
    (2.0, 7.0, 2.0, 0.0, 0.0, 0.0, "fwd2"),
    (7.0, 11.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (11.0, 15.0, 5.0, 0.0, 0.0, 0.0, "fwd5"),
    (15.0, 20.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (20.0, 24.0, 0.0, 2.0, 0.0, 0.0, "right2"),
    (24.0, 28.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (28.0, 32.0, 0.0, 0.0, 0.0, 30.0, "yaw30"),
    (32.0, 36.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (36.0, 38.0, 0.0, 0.0, 0.0, 90.0, "yaw90"),
    (38.0, 42.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (42.0, 45.0, 0.0, 0.0, -1.0, 0.0, "up1"),
    (45.0, 49.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (49.0, 52.0, 2.0, 0.0, 0.0, 20.0, "fwd2_yaw20"),
    (52.0, 56.0, 0.0, 0.0, 0.0, 0.0, "zero"),
    (56.0, 59.0, 2.0, 0.0, 0.0, 0.0, "stale_send"),
)


@dataclass(frozen=True)
class StepSpec:
    """One step of the schedule and the channel that answers it."""

    label: str
    channel: str  # forward_m_s | right_m_s | up_m_s | yawspeed_deg_s
    cmd: float
    t_on_s: float
    t_off_s: float  # command back to zero (or the last setpoint, for the stale test)
    t_next_s: float  # the next step's onset: the response is judged up to here


STEPS: tuple[StepSpec, ...] = (
    StepSpec("fwd2", "forward_m_s", 2.0, 2.0, 7.0, 11.0),
    StepSpec("fwd5", "forward_m_s", 5.0, 11.0, 15.0, 20.0),
    StepSpec("right2", "right_m_s", 2.0, 20.0, 24.0, 28.0),
    StepSpec("yaw30", "yawspeed_deg_s", 30.0, 28.0, 32.0, 36.0),
    StepSpec("yaw90", "yawspeed_deg_s", 90.0, 36.0, 38.0, 42.0),
    StepSpec("up1", "up_m_s", 1.0, 42.0, 45.0, 49.0),
    StepSpec("fwd2_yaw20", "forward_m_s", 2.0, 49.0, 52.0, 56.0),
    StepSpec("fwd2_yaw20:yaw", "yawspeed_deg_s", 20.0, 49.0, 52.0, 56.0),
    StepSpec("stale_fwd2", "forward_m_s", 2.0, 56.0, 59.0, 59.0),
)

TRACE_FILES = {"px4": "px4_sih_steps.csv", "ardupilot": "ardupilot_sitl_steps.csv"}

# Acceptance of the fit (issue 14): distance after each step within 10 %, rise times within 20 %, yaw within 5 deg.
DISTANCE_TOL_FRAC = 0.10
RISE_TOL_FRAC = 0.20
YAW_TOL_DEG = 5.0


def command_at(t_s: float) -> tuple[float, float, float, float] | None:
    """(forward, right, down, yawspeed) in force at schedule time t_s; None where nothing is sent."""
    for start, end, fwd, right, down, yaw, _ in SEGMENTS:
        if start <= t_s + 1e-9 < end:
            return fwd, right, down, yaw
    return None


Trace = dict[str, np.ndarray]


def load_trace(path: Path) -> Trace:
    """A recorded CSV as float columns (t_s, north_m, east_m, down_m, forward_m_s, right_m_s, vd_m_s, yaw_deg,
    yawspeed_deg_s, ...), plus up_m_s and the unwrapped yaw."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    keys = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "forward_m_s", "right_m_s",
            "yaw_deg", "yawspeed_deg_s")
    out = {k: np.array([float(r[k]) for r in rows]) for k in keys}
    out["mode"] = np.array([r.get("mode", "") for r in rows])
    return _derived(out)


def _derived(tr: Trace) -> Trace:
    tr["up_m_s"] = -tr["vd_m_s"]
    tr["yaw_unwrapped_deg"] = np.degrees(np.unwrap(np.radians(tr["yaw_deg"])))
    return tr


def _first_cross(t: np.ndarray, r: np.ndarray, level: float, t_from: float, t_to: float) -> float | None:
    """First (interpolated) time in [t_from, t_to] at which r reaches `level` and stays for 2 samples."""
    idx = np.where((t >= t_from) & (t <= t_to))[0]
    for j, i in enumerate(idx):
        nxt = idx[j:j + 2]
        if len(nxt) == 2 and np.all(r[nxt] >= level):
            if i > 0 and r[i] != r[i - 1] and t[i - 1] >= t_from - 0.1:
                f = (level - r[i - 1]) / (r[i] - r[i - 1])
                if 0.0 <= f <= 1.0:
                    return float(t[i - 1] + f * (t[i] - t[i - 1]))
            return float(t[i])
    return None


def step_metrics(tr: Trace, spec: StepSpec) -> dict[str, float | None]:
    """Delay (5 %), t63, rise 10-90 %, steady (last 1 s), overshoot, and the distance / heading change after it."""
    t, y = tr["t_s"], tr[spec.channel]
    base = (t >= spec.t_on_s - 0.5) & (t < spec.t_on_s)
    y0 = float(np.mean(y[base]))
    r = (y - y0) / spec.cmd
    t_end = spec.t_off_s
    m: dict[str, float | None] = {}
    for name, level in (("delay_s", 0.05), ("t63_s", 0.632), ("t10", 0.10), ("t90", 0.90)):
        cross = _first_cross(t, r, level, spec.t_on_s, t_end)
        m[name] = None if cross is None else cross - spec.t_on_s
    m["rise_10_90_s"] = None if (m["t10"] is None or m["t90"] is None) else m["t90"] - m["t10"]  # type: ignore[operator]
    del m["t10"], m["t90"]
    window = (t >= spec.t_on_s) & (t <= t_end)
    m["overshoot_pct"] = float((np.max(r[window]) - 1.0) * 100.0)
    m["steady"] = float(np.mean(y[(t >= t_end - 1.0) & (t < t_end)]))

    def at(key: str, when: float) -> float:
        return float(np.interp(when, t, tr[key]))

    for suffix, when in (("on", t_end), ("after", spec.t_next_s)):
        if spec.channel == "yawspeed_deg_s":
            m[f"yaw_{suffix}_deg"] = at("yaw_unwrapped_deg", when) - at("yaw_unwrapped_deg", spec.t_on_s)
        elif spec.channel == "up_m_s":
            m[f"distance_{suffix}_m"] = at("down_m", spec.t_on_s) - at("down_m", when)
        else:
            m[f"distance_{suffix}_m"] = math.hypot(at("north_m", when) - at("north_m", spec.t_on_s),
                                                   at("east_m", when) - at("east_m", spec.t_on_s))
    return m


def stale_metrics(tr: Trace) -> dict[str, float | None]:
    """After the last setpoint: when forward speed is below 0.2 m/s, how far it went, how much it climbed."""
    t = tr["t_s"]
    t0 = LAST_SEND_S
    after = (t >= t0) & (t <= END_S)
    speed = np.hypot(tr["vn_m_s"], tr["ve_m_s"])
    slow = np.where(after & (speed < 0.2) & (t > t0 + 0.5))[0]
    t_slow = None if len(slow) == 0 else float(t[slow[0]] - t0)
    n0, e0, d0 = (float(np.interp(t0, t, tr[k])) for k in ("north_m", "east_m", "down_m"))
    t_stop = t0 + (t_slow if t_slow is not None else END_S - t0)
    dist = math.hypot(float(np.interp(t_stop, t, tr["north_m"])) - n0, float(np.interp(t_stop, t, tr["east_m"])) - e0)
    climb = d0 - float(np.min(tr["down_m"][after]))
    modes = [str(m) for m in tr["mode"][after]] if "mode" in tr else []
    changes = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    return {"below_0_2_m_s_after_s": t_slow, "distance_m": dist, "climb_m": climb, "modes": changes}  # type: ignore[dict-item]


# --- the replay -----------------------------------------------------------------------------------------------
def replay(autopilot: str, vehicle: object | None = None, sample_hz: float = 50.0) -> Trace:
    """Fly the schedule through the simulated autopilot in lock-step: hover at 10 m in OFFBOARD / GUIDED, the
    body-frame setpoints at 20 Hz exactly as the recorders sent them, nothing from 59 s, telemetry at 50 Hz.

    The setpoints enter through the autopilot's MAVLink handler and the telemetry is what it would report, so
    the offboard-loss / GUIDED-timeout behaviour is the simulator's own."""
    kwargs: dict = {"autopilot": autopilot}
    if vehicle is not None:
        kwargs["vehicle"] = vehicle
    sim = SimAutopilot(SimConfig(**kwargs))
    sim.offline_airborne(alt_m=10.0)
    dt = sim.config.physics_dt_s
    rows: list[tuple] = []
    modes: list[str] = []
    t = -2.0  # 2 s of zero setpoints first, as the recorders' hover + offboard entry
    next_send = t
    next_sample = t
    while t < END_S - 1e-9:
        if t >= next_send - 1e-9 and next_send <= LAST_SEND_S + 1e-9:
            cmd = command_at(next_send) if next_send >= -1e-9 else (0.0, 0.0, 0.0, 0.0)
            if cmd is not None:
                sim.offline_body_setpoint(*cmd)
            next_send += SEND_DT_S
        sim.offline_advance(dt)
        t += dt
        if t >= next_sample - 1e-9:
            rep = sim.offline_reported()
            rows.append((t, *rep))
            modes.append(sim.autopilot_mode)
            next_sample += 1.0 / sample_hz
    arr = np.array(rows)
    keys = ("t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "yaw_deg", "yawspeed_deg_s")
    tr = {k: arr[:, i] for i, k in enumerate(keys)}
    psi = np.radians(tr["yaw_deg"])
    tr["forward_m_s"] = tr["vn_m_s"] * np.cos(psi) + tr["ve_m_s"] * np.sin(psi)
    tr["right_m_s"] = -tr["vn_m_s"] * np.sin(psi) + tr["ve_m_s"] * np.cos(psi)
    tr["mode"] = np.array(modes)
    return _derived(tr)


# --- comparison -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One compared figure: real, simulated, the tolerance and whether it holds."""

    step: str
    figure: str
    real: float
    sim: float
    tolerance: str
    ok: bool


def _rel_ok(real: float, sim: float, frac: float) -> bool:
    return abs(sim - real) <= frac * abs(real)


def compare(real: Trace, sim: Trace) -> list[Check]:
    """The acceptance checks of the fit, step by step."""
    out: list[Check] = []
    for spec in STEPS:
        mr, ms = step_metrics(real, spec), step_metrics(sim, spec)
        if spec.channel == "yawspeed_deg_s":
            for key in ("yaw_on_deg", "yaw_after_deg"):
                r, s = mr[key], ms[key]
                out.append(Check(spec.label, key, r, s, f"±{YAW_TOL_DEG:g} deg", abs(s - r) <= YAW_TOL_DEG))  # type: ignore[arg-type,operator]
        else:
            for key in ("distance_on_m", "distance_after_m"):
                if spec.label == "stale_fwd2" and key == "distance_after_m":
                    continue
                r, s = mr[key], ms[key]
                out.append(Check(spec.label, key, r, s, f"±{DISTANCE_TOL_FRAC:.0%}", _rel_ok(r, s, DISTANCE_TOL_FRAC)))  # type: ignore[arg-type]
        for key in ("t63_s", "rise_10_90_s"):
            r, s = mr[key], ms[key]
            if r is None:
                continue  # not reached in the real trace (PX4 ends its velocity steps at 78-86 %)
            ok = s is not None and _rel_ok(r, s, RISE_TOL_FRAC)
            out.append(Check(spec.label, key, r, math.nan if s is None else s, f"±{RISE_TOL_FRAC:.0%}", ok))
    return out


# the recorders' metrics_*.json names of the steps (run B is kept only as metrics)
_METRICS_STEP = {"fwd2_yaw20": "fwd2+yaw20: fwd", "fwd2_yaw20:yaw": "fwd2+yaw20: yaw", "stale_fwd2": "stale fwd2 (onset)"}


def run_b_figures(traces_dir: Path, trace_file: str) -> dict[tuple[str, str], float]:
    """(step, figure) -> run B's value from repeat_run/metrics_<trace>.json, for the figures it has (t63, rise)."""
    path = Path(traces_dir) / "repeat_run" / f"metrics_{Path(trace_file).stem}.json"
    if not path.exists():
        return {}
    steps = {s["step"]: s for s in json.loads(path.read_text(encoding="utf-8"))["steps"]}
    out: dict[tuple[str, str], float] = {}
    for spec in STEPS:
        m = steps.get(_METRICS_STEP.get(spec.label, spec.label), {})
        for key in ("t63_s", "rise_10_90_s"):
            if m.get(key) is not None:
                out[(spec.label, key)] = float(m[key])
    return out


def markdown_table(checks: list[Check], run_b: dict[tuple[str, str], float]) -> str:
    """The comparison as a Markdown table: real run A / run B / sim, the tolerance and whether it holds."""
    lines = ["| step | figure | real run A | real run B | sim | tolerance | holds |", "|---|---|---|---|---|---|---|"]
    for c in checks:
        b = run_b.get((c.step, c.figure))
        lines.append(f"| {c.step} | {c.figure} | {c.real:.2f} | {'-' if b is None else f'{b:.2f}'} | {c.sim:.2f} | "
                     f"{c.tolerance} | {'yes' if c.ok else '**no**'} |")
    return "\n".join(lines)


def stale_compare(real: Trace, sim: Trace) -> dict[str, dict]:
    return {"real": stale_metrics(real), "sim": stale_metrics(sim)}


def plot(real: Trace, sim: Trace, title: str, path: Path) -> Path:
    """Velocities, yaw rate and altitude, real against simulated, on the schedule's time axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    panels = (("forward_m_s", "forward [m/s]"), ("right_m_s", "right [m/s]"),
              ("yawspeed_deg_s", "yaw rate [deg/s]"), ("down_m", "altitude change [m]"))
    cmd_t = np.arange(0.0, END_S, SEND_DT_S)
    cmds = [command_at(x) for x in cmd_t]
    idx = {"forward_m_s": 0, "right_m_s": 1, "yawspeed_deg_s": 3}
    for ax, (key, label) in zip(axes, panels, strict=True):
        if key == "down_m":
            for tr, name, style in ((real, "real", "-"), (sim, "sim", "--")):
                z0 = float(np.interp(0.0, tr["t_s"], tr["down_m"]))
                ax.plot(tr["t_s"], z0 - tr["down_m"], style, label=name)
        else:
            ax.plot(cmd_t, [np.nan if c is None else c[idx[key]] for c in cmds], color="0.6", lw=1, label="command")
            ax.plot(real["t_s"], real[key], "-", label="real")
            ax.plot(sim["t_s"], sim[key], "--", label="sim")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title(title)
    axes[-1].set_xlabel("schedule time [s] (no setpoints from 59 s)")
    axes[-1].set_xlim(-1.0, END_S)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flight.sim.traces", description=__doc__)
    parser.add_argument("traces", help="the autopilot_traces folder (../shared/reference/autopilot_traces)")
    parser.add_argument("--plot", help="write sim_vs_real_<autopilot>.png into this folder")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--markdown", action="store_true", help="the tables of docs/sim_autopilot.md")
    args = parser.parse_args(argv)
    report: dict = {}
    failed = 0
    for autopilot, name in TRACE_FILES.items():
        real = load_trace(Path(args.traces) / name)
        sim = replay(autopilot)
        checks = compare(real, sim)
        failed += sum(not c.ok for c in checks)
        report[autopilot] = {"checks": [c.__dict__ for c in checks], "stale": stale_compare(real, sim)}
        if args.plot:
            plot(real, sim, f"{autopilot}: real (solid) vs simulated (dashed)",
                 Path(args.plot) / f"sim_vs_real_{autopilot}.png")
        if args.markdown:
            print(f"\n{autopilot}: {sum(c.ok for c in checks)}/{len(checks)} checks hold\n")
            print(markdown_table(checks, run_b_figures(Path(args.traces), name)))
        elif not args.json:
            print(f"{autopilot}: {sum(c.ok for c in checks)}/{len(checks)} checks hold")
            for c in checks:
                print(f"  {c.step:<15} {c.figure:<17} real {c.real:8.2f}  sim {c.sim:8.2f}  {c.tolerance:<8} "
                      f"{'ok' if c.ok else 'OFF'}")
            st = report[autopilot]["stale"]
            for side in ("real", "sim"):
                s = st[side]
                print(f"  stale {side:<4}: below 0.2 m/s after {s['below_0_2_m_s_after_s']} s, "
                      f"{s['distance_m']:.2f} m, climbed {s['climb_m']:.2f} m, modes {s['modes']}")
    if args.json:
        print(json.dumps(report, indent=2, default=float))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
