"""`followme bench control [--json]`: the follow controller's closed-loop scenarios on the fitted PX4 and ArduPilot
vehicles (flight/sim/harness.py), with their stability margins (flight/sim/margins.py). Simulated time only.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import asdict

from flight.control import controller as ctl
from flight.control.follow_config import AUTOPILOT_TUNES, DISTANCE_MODES, FollowConfig
from flight.control.types import VelocityBodyCmd
from flight.sim import margins as margins_mod
from flight.sim.harness import SCENARIOS, HarnessSetup, ScenarioResult, TraceRow, run_scenario
from flight.sim.vehicle import ARDUPILOT_VEHICLE, PX4_VEHICLE, VehicleParams, top_speed_m_s


def plot_result(result: ScenarioResult, config: FollowConfig, path: str) -> None:
    """Write a PNG of one run: range, centre error, yaw rate and forward command against time, lost phases shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r.time_s for r in result.trace]
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    d_m = config.follow_distance_m
    axes[0].plot(t, [r.range_m for r in result.trace], label="range")
    axes[0].axhline(d_m, color="k", lw=0.8)
    for f in (0.85, 1.15):
        axes[0].axhline(d_m * f, color="k", lw=0.5, ls="--")
    axes[0].set_ylabel("range m")
    axes[1].plot(t, [r.center_err_frac for r in result.trace])
    for f in (-0.1, 0.1):
        axes[1].axhline(f, color="k", lw=0.5, ls="--")
    axes[1].set_ylabel("centre err (frac)")
    axes[2].plot(t, [r.cmd.yawspeed_deg_s for r in result.trace])
    axes[2].set_ylabel("yawspeed deg/s")
    axes[3].plot(t, [r.cmd.forward_m_s for r in result.trace], label="forward")
    axes[3].plot(t, [r.cmd.down_m_s for r in result.trace], label="down")
    axes[3].set_ylabel("m/s")
    axes[3].legend(loc="upper right")
    axes[3].set_xlabel("simulated time s")
    for ax in axes:
        start = None
        for r in result.trace + [TraceRow(math.inf, 0, 0, 0, VelocityBodyCmd(), ctl.FOLLOWING)]:
            lost = r.phase not in (ctl.FOLLOWING, ctl.IDLE)
            if lost and start is None:
                start = r.time_s
            elif not lost and start is not None:
                ax.axvspan(start, min(r.time_s, t[-1]), color="orange", alpha=0.15)
                start = None
    verdict = "pass" if result.metrics["pass"] else "FAIL"
    fig.suptitle(f"{result.scenario.name} ({config.distance_mode}): {verdict}")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


VEHICLES: dict[str, VehicleParams] = {
    "px4": PX4_VEHICLE,  # fitted to real PX4 + SIH traces (docs/sim_autopilot.md)
    "ardupilot": ARDUPILOT_VEHICLE,  # fitted to real ArduCopter SITL traces
    "legacy": VehicleParams(),  # the first-order vehicle the gains were first tuned on
}
BENCH_VEHICLES = ("px4", "ardupilot")  # what `bench control` runs by default
AUTOPILOT_OF = {"px4": "px4", "ardupilot": "ardupilot", "legacy": None}  # whose tune each vehicle flies


def bench_vehicle(name: str, config: FollowConfig, names: list[str], margins: bool,
                  plot_dir: str | None = None) -> dict[str, object]:
    """Scenario metrics (and stability margins) of one named vehicle, as `bench control --json` prints them."""
    params = VEHICLES[name]
    setup = HarnessSetup(vehicle=params)
    top = top_speed_m_s(params)
    scenarios: dict[str, dict[str, object]] = {}
    for sc_name in names:
        sc = SCENARIOS[sc_name]
        result = run_scenario(sc, config, setup)
        metrics = dict(result.metrics)
        # a target faster than the vehicle can fly is out of any controller's reach: say so next to the verdict
        metrics["target_beyond_vehicle"] = sc.speed_m_s > top
        scenarios[sc_name] = metrics
        if plot_dir:
            os.makedirs(plot_dir, exist_ok=True)
            plot_result(result, config, os.path.join(plot_dir, f"{name}_{sc_name}.png"))
    out: dict[str, object] = {"top_speed_m_s": round(top, 2) if math.isfinite(top) else None,
                              "scenarios": scenarios}
    if margins:
        out["margins"] = asdict(margins_mod.measure(config, setup))
    return out


def bench_main(argv: list[str]) -> int:
    """`followme bench control [--json] [--vehicle px4|ardupilot|legacy ...] [--scenario NAME ...] [--no-margins]
    [--distance-mode M] [--config FILE] [--strict] [--plot DIR]`."""
    parser = argparse.ArgumentParser(prog="followme bench control", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true",
                        help='print one JSON object {"vehicles": {VEHICLE: {"scenarios": {NAME: {...}}, "margins"}}}')
    parser.add_argument("--vehicle", action="append", choices=list(VEHICLES),
                        help=f"simulated vehicle (repeatable; default {' and '.join(BENCH_VEHICLES)})")
    parser.add_argument("--scenario", action="append", choices=list(SCENARIOS), help="run only this (repeatable)")
    parser.add_argument("--no-margins", action="store_true", help="skip the stability-margin sweeps")
    parser.add_argument("--distance-mode", choices=DISTANCE_MODES, help="override the config's distance_mode")
    parser.add_argument("--config", help="a YAML or JSON file with FollowConfig keys (strict)")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when a scenario within the vehicle's top speed misses a target")
    parser.add_argument("--plot", metavar="DIR", help="write one PNG per vehicle and scenario into DIR")
    parser.add_argument("--untuned", action="store_true",
                        help="fly the plain defaults on every vehicle, without its autopilot's tune "
                             "(flight.control.follow_config.AUTOPILOT_TUNES)")
    args = parser.parse_args(argv)

    data: dict[str, object] = {}
    if args.config:
        with open(args.config, encoding="utf-8") as fh:
            text = fh.read()
        if args.config.endswith(".json"):
            data = json.loads(text)
        else:
            import yaml  # only the CLI edge reads files

            data = yaml.safe_load(text) or {}
    if args.distance_mode:
        data = {**data, "distance_mode": args.distance_mode}
    config = FollowConfig.from_dict(data)  # checked once up front: a bad file fails before any run
    names = args.scenario or list(SCENARIOS)
    vehicles: dict[str, dict[str, object]] = {}
    for v in args.vehicle or BENCH_VEHICLES:
        autopilot = None if args.untuned else AUTOPILOT_OF[v]
        vehicles[v] = bench_vehicle(v, FollowConfig.for_autopilot(autopilot, data), names, not args.no_margins,
                                    args.plot)
        vehicles[v]["tune"] = AUTOPILOT_TUNES[autopilot] if autopilot else {}
    all_pass = all(bool(m["pass"]) or bool(m["target_beyond_vehicle"])
                   for res in vehicles.values() for m in res["scenarios"].values())  # type: ignore[attr-defined]
    if args.json:
        print(json.dumps({"distance_mode": config.distance_mode, "vehicles": vehicles}))
        return 1 if (args.strict and not all_pass) else 0
    cols = ["settling_s", "overshoot_frac", "range_err_frac", "center_err_frac", "sign_changes", "within_limits"]
    print(f"follow controller, distance_mode={config.distance_mode} (simulated time)")
    for vname, res in vehicles.items():
        print(f"\nvehicle {vname} (top speed {_fmt(res['top_speed_m_s'])} m/s; tune {res['tune'] or 'none'})")
        print(f"{'scenario':<28} {'pass':<5} " + " ".join(f"{c:>15}" for c in cols))
        for name, m in res["scenarios"].items():  # type: ignore[attr-defined]
            print(f"{name:<28} {m['pass']!s:<5} " + " ".join(f"{_fmt(m[c]):>15}" for c in cols))
            failed = [k for k, ok in m["checks"].items() if not ok]
            if failed:
                why = " (the target is faster than this vehicle's top speed)" if m["target_beyond_vehicle"] else ""
                print(f"{'':<28} missed: {', '.join(failed)}{why}")
        if "margins" in res:
            mg = res["margins"]
            print(f"stability margins (on top of {mg['base_latency_ms']:.0f} ms frame latency at 30 Hz): "  # type: ignore[index]
                  f"delay +{mg['delay_margin_ms']:.0f} ms ({mg['limiting_delay']}), "  # type: ignore[index]
                  f"gain x{mg['gain_margin']:.2f} ({mg['limiting_gain']}) before oscillation")  # type: ignore[index]
    return 1 if (args.strict and not all_pass) else 0


__all__ = ["AUTOPILOT_OF", "BENCH_VEHICLES", "VEHICLES", "bench_main", "bench_vehicle", "plot_result"]

if __name__ == "__main__":  # pragma: no cover
    sys.exit(bench_main(sys.argv[1:]))
