#!/usr/bin/env python3
"""Import circles and the own-module imports made inside functions, in app/, flight/ and tracker/.

`python -m tools.import_report` prints the circles (counting imports inside functions) and each import of a
project module made inside a function, with the reason from ALLOWED_LATE_IMPORTS; tests/test_architecture.py
keeps the circles at 0 and every late import on that list (at most 20). docs/architecture.md says why.
"""
from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("app", "flight", "tracker")
MAX_LATE_IMPORTS = 20

# (importing module, imported module) -> why it is imported inside a function.
ALLOWED_LATE_IMPORTS: dict[tuple[str, str], str] = {
    ("app.config", "tracker.reacquire"): "torch (~1.5 s) through tracker.inference: the station schema checks "
    "tracker.reacquire keys only when a file sets them, so check-config and the run modes' schema load without it",
    ("app.pipeline.reacquire", "tracker.reacquire"): "torch (~1.5 s) through tracker.inference, when the unit's "
    "search is built: with it at the top every run mode's --help took 2.2-2.6 s instead of 0.5-0.9 s",
    ("app.pipeline.facade", "tracker.reacquire"): "the same: the search's config, built with the unit",
    ("app.pipeline.trackers", "tracker.inference"): "torch (~1.5 s): only when the station picks SGDViT",
    ("app.bench.pipeline", "tracker.inference"): "torch (~1.5 s): `bench pipeline --help` answers without it",
    ("app.bench.pipeline", "tracker.model"): "the same",
    ("app.gcs", "app.gcs.services"): "the web stack (starlette, uvicorn) and pymavlink, ~155 ms: the control "
    "process loads them only with gcs.process: false",
    ("app.gcs.process", "app.gcs.services"): "the same services, loaded in the ground-station process only",
    ("flight", "flight.link.connection"): "`import flight` (the value types) without both link backends "
    "(pymavlink ~100 ms, mavsdk): flight.connect is a lazy attribute",
    ("tracker", "tracker.inference"): "torch (~1.5 s): `import tracker` (the value types) stays torch-free; "
    "tracker.SGDViTTracker is a lazy attribute",
    ("tracker.baselines", "tracker.inference"): "torch (~1.5 s): make_tracker('nano' / 'mil') runs without torch",
    ("tracker.train.cli", "tracker.train.config"): "`followme train --help` answers without torch (~1.5 s)",
    ("tracker.train.cli", "tracker.train.trainer"): "the same",
    ("tracker.train.cli", "tracker.train.tools"): "the same (`--export` only)",
    ("flight.sim", "flight.sim.autopilot"): "pymavlink (~95 ms): flight.sim.SimAutopilot is a lazy attribute, "
    "so flight.sim.vehicle (the pure dynamics) imports without it",
}

# Nothing is waiting to be hoisted; the list stays so that a later change can park a pair here with a reason.
LEFT_FOR_LATER: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class LateImport:
    module: str  # the importing module
    target: str  # the project module it imports inside a function
    line: int


def _modules() -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for top in PACKAGES:
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _graph() -> tuple[dict[str, set[str]], list[LateImport]]:
    """The module-level import edges, and the imports made inside functions (TYPE_CHECKING blocks skipped)."""
    mods = _modules()

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {m: set() for m in mods}
    late: list[LateImport] = []
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]

        def targets(node: ast.Import | ast.ImportFrom, pkg: str = pkg) -> list[str]:
            if isinstance(node, ast.Import):
                return [a.name for a in node.names]
            base = node.module or ""
            if node.level:
                b = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(b + ([base] if base else []))
            return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]

        def walk(body: list[ast.stmt], in_func: bool, type_only: bool = False, mod: str = mod) -> None:
            for node in body:
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    for t in targets(node):
                        target = resolve(t) if t.split(".")[0] in PACKAGES else None
                        if not target or target == mod:
                            continue
                        if in_func:
                            late.append(LateImport(mod, target, node.lineno))
                        elif not type_only:
                            edges[mod].add(target)
                elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    walk(node.body, True)
                elif isinstance(node, ast.ClassDef):
                    walk(node.body, in_func, type_only)
                elif isinstance(node, ast.If):
                    walk(node.body, in_func, type_only or "TYPE_CHECKING" in ast.dump(node.test))
                    walk(node.orelse, in_func, type_only)
                elif isinstance(node, (ast.Try, ast.With)):
                    for b in (getattr(node, "body", []), getattr(node, "orelse", []), getattr(node, "finalbody", [])):
                        walk(b, in_func, type_only)
                    for h in getattr(node, "handlers", []):
                        walk(h.body, in_func, type_only)

        walk(tree.body, False)
    return edges, late


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in list(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        found.append(sorted(comp))
    return found


def report() -> tuple[list[list[str]], list[LateImport]]:
    """The circles counting imports inside functions, and every own-module import inside a function."""
    edges, late = _graph()
    for imp in late:
        edges[imp.module].add(imp.target)
    return _circles(edges), late


def main() -> int:
    circles, late = report()
    print(f"import circles (counting imports inside functions): {len(circles)}")
    for comp in circles:
        print(f"  {len(comp)} modules: {', '.join(comp)}")
    allowed = [imp for imp in late if (imp.module, imp.target) in ALLOWED_LATE_IMPORTS]
    later = [imp for imp in late if (imp.module, imp.target) in LEFT_FOR_LATER]
    stray = [imp for imp in late if imp not in allowed and imp not in later]
    print(f"own-module imports inside functions: {len(late)}: {len(allowed)} with a reason (at most "
          f"{MAX_LATE_IMPORTS}), {len(later)} left for later, {len(stray)} without a reason")
    for title, group, reasons in (("with a reason", allowed, ALLOWED_LATE_IMPORTS),
                                  ("left for later", later, LEFT_FOR_LATER), ("WITHOUT A REASON", stray, {})):
        print(f"  {title}: {len(group)}")
        for imp in group:
            print(f"    {imp.module}:{imp.line} -> {imp.target}: {reasons.get((imp.module, imp.target), '-')}")
    return 0 if not circles and len(allowed) <= MAX_LATE_IMPORTS and not stray else 1


if __name__ == "__main__":
    sys.exit(main())
