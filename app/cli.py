"""The `followme` console script: one entry point, subcommands owned by the packages that implement them.

Each subcommand is a `main(argv) -> int` function imported only when used, so `followme --help` stays fast.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import logging
import sys

from tracker.omp import configure_omp_wait_policy

# subcommand -> (module, function, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "demo": ("app.run.demo", "main", "closed-loop follow in the synthetic world against the simulated autopilot"),
    "replay": ("app.run.replay", "main", "recorded video through the whole pipeline (open loop, simulated autopilot)"),
    "fly": ("app.run.fly", "main", "follow with a real vehicle from a ground-station config"),
    "report": ("app.report", "main", "redraw the plots of a flight log"),
    "check-config": ("app.check_config", "check_main", "validate a ground-station config file"),
    "eval": ("tracker.eval.cli", "main", "one-pass evaluation (OPE) of trackers on a dataset"),
    "train": ("tracker.train.cli", "main", "train SGDViT from a config/train/*.yaml file"),
    "export": ("tracker.export", "main", "export the per-frame SGDViT network to ONNX"),
    "sim-autopilot": ("flight.sim.cli", "main", "run the simulated PX4 / ArduPilot autopilot standalone"),
}

# `followme bench WHAT`
BENCHES: dict[str, tuple[str, str, str]] = {
    "model": ("tracker.bench", "model_main", "per-frame network speed, FLOPs and compute floor"),
    "tracker": ("tracker.bench_tracker", "main", "whole track() step: SGDViT fp32/bf16, Nano, MIL"),
    "control": ("flight.sim.control_bench", "bench_main", "closed-loop controller scenarios"),
    "link": ("flight.sim.bench", "link_main", "setpoint rate and jitter per backend"),
    "sim": ("flight.sim.probe", "main", "simulated autopilot: CPU share, telemetry rate, round trip, curve test"),
    "pipeline": ("app.bench.pipeline", "main", "end-to-end latency and throughput of the pipeline"),
    "gcs": ("app.gcs.bench", "main", "ground station: command round trip, tracking-status rate, MJPEG encode"),
    "soak": ("app.bench.soak", "main", "closed loop for N minutes: RSS, fds, latency, drops, setpoint jitter"),
    "load": ("app.bench.load", "main", "closed loop with and without operator traffic (MJPEG, status, MAVLink)"),
    "reacquire": ("app.bench.reacquire", "main", "re-acquisition of a lost target in the closed loop (N episodes)"),
}


def _usage() -> str:
    lines = ["usage: followme COMMAND [ARGS...]", "", "commands:"]
    for name, (_, _, text) in COMMANDS.items():
        lines.append(f"  {name:<14} {text}")
    lines.append(f"  {'bench WHAT':<14} benchmarks: " + ", ".join(BENCHES))
    for name, (_, _, text) in BENCHES.items():
        lines.append(f"    {name:<12} {text}")
    lines.append("")
    lines.append("`followme COMMAND --help` shows each command's options; `followme --version` the version.")
    return "\n".join(lines)


def _bench_usage() -> str:
    lines = ["usage: followme bench WHAT [ARGS...]", "", "benchmarks:"]
    lines += [f"  {name:<12} {text}" for name, (_, _, text) in BENCHES.items()]
    lines += ["", "`followme bench WHAT --help` shows each benchmark's options."]
    return "\n".join(lines)


def version() -> str:
    """The installed package's version (pyproject.toml's), or 'unknown' when run from a tree never installed."""
    try:
        return importlib.metadata.version("followme")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


# subcommand -> modules it needs beyond the base install, and the hint when one is missing
EXTRAS: dict[str, tuple[tuple[str, ...], str]] = {
    "export": (("onnx", "onnxruntime"), "pip install 'followme[onnx]' (from a checkout: pip install '.[onnx]')"),
}


def missing_extras(command: str) -> list[str]:
    """The optional modules `command` needs that are not installed."""
    import importlib.util

    modules, _ = EXTRAS.get(command, ((), ""))
    return [m for m in modules if importlib.util.find_spec(m) is None]


def _run(table: dict[str, tuple[str, str, str]], name: str, argv: list[str]) -> int:
    module_name, func_name, _ = table[name]
    module = importlib.import_module(module_name)
    result = getattr(module, func_name)(argv)
    return int(result or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Before torch starts OpenMP: sleep-waiting threads on a busy machine, spinning ones on an idle one.
    configure_omp_wait_policy()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] in ("--version", "-V", "version"):
        print(f"followme {version()}")
        return 0
    command, rest = argv[0], argv[1:]
    if command == "bench":
        if rest and rest[0] in ("-h", "--help"):
            print(_bench_usage())
            return 0
        if not rest or rest[0] not in BENCHES:
            print(f"followme bench: choose one of {', '.join(BENCHES)}\n\n{_bench_usage()}", file=sys.stderr)
            return 2
        return _run(BENCHES, rest[0], rest[1:])
    if command not in COMMANDS:
        print(f"followme: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    missing = missing_extras(command)
    if missing and not any(a in ("-h", "--help") for a in rest):
        print(f"followme {command}: needs {', '.join(missing)}, which is not installed; install it with: "
              f"{EXTRAS[command][1]}", file=sys.stderr)
        return 2
    return _run(COMMANDS, command, rest)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
