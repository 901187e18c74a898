"""The one-way data flow of STYLE.md, as a test: tracker/ and flight/ never import each other or app/,
flight/ never imports torch or cv2, and only the link adapters import mavsdk / pymavlink."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("tracker", {"flight", "app", "mavsdk", "pymavlink"}),
        ("flight", {"tracker", "app", "torch", "cv2"}),
    ],
)
def test_package_does_not_import_forbidden(package: str, forbidden: set[str]) -> None:
    offenders = {str(p.relative_to(ROOT)): sorted(_imports(p) & forbidden) for p in _modules(package)}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"{package}/ must not import {sorted(forbidden)}: {offenders}"


def test_controller_core_is_pure() -> None:
    """Everything in flight/control/ (and the simulated vehicle's dynamics) is a function of its arguments: no
    I/O, clock, asyncio, autopilot library or torch, and nothing of flight/link/ or flight/sim/."""
    impure = {"time", "socket", "select", "asyncio", "threading", "multiprocessing", "subprocess", "mavsdk",
              "pymavlink", "torch", "cv2"}
    core = _modules("flight/control")
    assert {"pid.py", "controller.py", "safety.py", "types.py"} <= {p.name for p in core}  # the rule is about something real
    core.append(ROOT / "flight" / "sim" / "vehicle.py")
    found = {}
    for path in core:
        rel = path.relative_to(ROOT).as_posix()
        bad = sorted(_imports(path) & impure)
        if rel == "flight/control/history.py" and bad == ["threading"]:
            bad = []  # its lock: the telemetry thread appends while the control step reads
        bad += sorted(m for m in _imported_modules(path) if m.startswith("flight.link")
                      or (m.startswith("flight.sim") and not rel.startswith("flight/sim/")))
        if bad:
            found[rel] = bad
    assert not found, f"pure core modules import I/O, clocks or the link: {found}"


def test_only_link_adapters_import_autopilot_libraries() -> None:
    allowed_mavsdk = {"flight/link/mavsdk_link.py", "flight/link/mavsdk_gimbal.py"}  # the MAVSDK adapter and its gimbal half
    users = {}
    for package in ("flight", "app", "tracker"):
        for path in _modules(package):
            rel = str(path.relative_to(ROOT))
            libs = _imports(path) & {"mavsdk"}
            if libs and rel not in allowed_mavsdk:
                users[rel] = sorted(libs)
    assert not users, f"only {sorted(allowed_mavsdk)} may import mavsdk: {users}"


def _imported_modules(path: Path) -> set[str]:
    """Full dotted names this file imports (`from flight import sim` counts as flight.sim)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


# The MAVLink edges: the pymavlink link adapter, the simulated autopilot (a MAVLink endpoint itself) and the
# ground-station camera component with its client and bench (app/gcs/ speaks MAVLink to QGroundControl).
PYMAVLINK_FILES = {"flight/link/mavlink_link.py"}
PYMAVLINK_DIRS = ("flight/sim/", "app/gcs/")


def test_only_mavlink_edges_import_pymavlink() -> None:
    users = []
    for package in ("flight", "app", "tracker"):
        for path in _modules(package):
            rel = path.relative_to(ROOT).as_posix()
            if "pymavlink" in _imports(path) and rel not in PYMAVLINK_FILES and not rel.startswith(PYMAVLINK_DIRS):
                users.append(rel)
    assert not users, f"only {sorted(PYMAVLINK_FILES)} and {PYMAVLINK_DIRS} may import pymavlink: {users}"


def test_flight_core_never_imports_the_simulator() -> None:
    # what flies a real vehicle must be separable from what only simulates one
    offenders = {}
    for path in _modules("flight"):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("flight/sim/"):
            continue
        sim = sorted(m for m in _imported_modules(path) if m == "flight.sim" or m.startswith("flight.sim."))
        if sim:
            offenders[rel] = sim
    assert not offenders, f"flight/ outside flight/sim/ must not import flight.sim: {offenders}"


# The app modules that may import both tracker/ and flight/ (directly): the pipeline package wires them; the
# station file's schema names a section of each. Everything else in app/ stays on one side (app/world/scene.py renders
# with tracker.synthetic and reads the vehicle through Protocols of its own).
APP_MODULES_JOINING_TRACKER_AND_FLIGHT = ("app/pipeline/", "app/config.py")


def test_only_the_pipeline_wiring_joins_tracker_and_flight() -> None:
    joiners = sorted(
        str(p.relative_to(ROOT)) for p in _modules("app") if {"tracker", "flight"} <= _imports(p)
    )
    stray = [m for m in joiners if not m.startswith(APP_MODULES_JOINING_TRACKER_AND_FLIGHT)]
    assert not stray, (f"only {list(APP_MODULES_JOINING_TRACKER_AND_FLIGHT)} may import both tracker and flight; "
                       f"also: {stray}")
    assert any(m.startswith("app/pipeline/") for m in joiners)  # the rule is about something real


def test_every_package_is_installed() -> None:
    """pyproject.toml lists the packages explicitly (config/ travels as app.stations): each directory with an
    __init__.py must be in that list, or a plain `pip install .` ships without it (app.pipeline once was missing:
    the tests passed from the source tree while the installed `followme demo` failed to import)."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("app", "tracker", "flight")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found <= listed, f"missing from [tool.setuptools] packages: {sorted(found - listed)}"


def test_no_import_circles_and_few_late_imports() -> None:
    """tools/import_report.py: no circle among the project's modules, counting imports made inside functions;
    each such import of a project module is on its allow-list with a reason, at most MAX_LATE_IMPORTS of them
    (the ones in tracker files another change is rewriting are listed apart, LEFT_FOR_LATER, and may only go)."""
    from tools import import_report as report

    circles, late = report.report()
    assert not circles, f"import circles: {circles}"
    pairs = {(imp.module, imp.target) for imp in late}
    unexplained = sorted(pairs - set(report.ALLOWED_LATE_IMPORTS) - set(report.LEFT_FOR_LATER))
    assert not unexplained, f"imports inside functions without a reason (import at the top): {unexplained}"
    allowed = [imp for imp in late if (imp.module, imp.target) in report.ALLOWED_LATE_IMPORTS]
    assert len(allowed) <= report.MAX_LATE_IMPORTS, [f"{i.module}:{i.line} -> {i.target}" for i in allowed]
