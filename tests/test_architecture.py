"""The import rules of docs/architecture.md: each package imports only from
the layers below it, and no module takes part in an import circle (imports
inside functions count: a lazy import hides a circle, it does not remove it)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = {"rigctl", "rigctl.errors", "rigctl.signals", "rigctl.jsonsafe"}
ALLOWED = {
    "rigctl.errors": set(),
    "rigctl.signals": {"rigctl.errors"},
    "rigctl.jsonsafe": {"rigctl.errors"},
    "rigctl.config": CORE,
    "drivers": CORE | {"rigctl.config"},
    "rigctl.dsp": CORE,
    "rigctl.io": CORE,
    "rigctl.vehicle": CORE | {"rigctl.config"},
    "rigctl.road": CORE | {"rigctl.dsp", "rigctl.vehicle"},
    "rigctl.runtime": CORE | {"rigctl.config", "drivers", "rigctl.io"},
    "rigctl.monitoring": CORE | {"rigctl.config", "rigctl.io", "rigctl.runtime"},
    "rigctl.iteration": CORE
    | {"rigctl.config", "drivers", "rigctl.dsp", "rigctl.io", "rigctl.vehicle", "rigctl.runtime"},
    "rigctl.assess": CORE
    | {"rigctl.config", "rigctl.dsp", "rigctl.io", "rigctl.vehicle", "rigctl.runtime"},
    "rigctl.service": CORE
    | {
        "rigctl.config",
        "drivers",
        "rigctl.io",
        "rigctl.runtime",
        "rigctl.monitoring",
        "rigctl.iteration",
    },
    "rigctl.client": CORE | {"rigctl.config", "rigctl.monitoring"},
    "rigctl.programme": CORE
    | {
        "rigctl.config",
        "drivers",
        "rigctl.dsp",
        "rigctl.io",
        "rigctl.vehicle",
        "rigctl.road",
        "rigctl.runtime",
        "rigctl.monitoring",
        "rigctl.iteration",
        "rigctl.assess",
    },
}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in ("rigctl", "drivers"):
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = f
    return mods


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for m, f in mods.items():
        deps = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                deps |= {resolve(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    deps.add(resolve(full) if full in mods else resolve(node.module))
        graph[m] = {d for d in deps if d and d != m}
    return graph


def _layer(module: str) -> str:
    if module.startswith("drivers"):
        return "drivers"
    return ".".join(module.split(".")[:2])


def test_every_package_imports_only_the_layers_below_it():
    graph = _imports(_modules())
    wrong = []
    for m, deps in sorted(graph.items()):
        layer = _layer(m)
        if layer not in ALLOWED:  # rigctl.cli and rigctl itself may use everything
            continue
        for d in sorted(deps):
            if _layer(d) != layer and _layer(d) not in ALLOWED[layer] and d not in ALLOWED[layer]:
                wrong.append(f"{m} imports {d}")
    assert not wrong, "imports against docs/architecture.md:\n" + "\n".join(wrong)


def test_no_module_takes_part_in_an_import_circle():
    graph = _imports(_modules())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not circles, f"import circles: {circles}"


def test_the_rule_check_sees_a_forbidden_import(tmp_path):
    # the checker itself: a driver importing the runtime would be caught
    graph = {"drivers.x": {"rigctl.runtime.loop"}}
    layer = _layer("drivers.x")
    assert not ({_layer(d) for d in graph["drivers.x"]} <= ALLOWED[layer])


#: Most lines a module under rigctl/ or drivers/ may have: a module that grows
#: past it holds more than one responsibility (split it along a real seam).
MAX_MODULE_LINES = 500


def _line_counts(root: Path = ROOT) -> dict[str, int]:
    return {
        f.relative_to(root).as_posix(): len(f.read_text().splitlines())
        for pkg in ("rigctl", "drivers")
        for f in sorted((root / pkg).rglob("*.py"))
    }


def _too_long(counts: dict[str, int]) -> dict[str, int]:
    return {p: n for p, n in counts.items() if n > MAX_MODULE_LINES}


def test_no_module_is_longer_than_the_limit():
    long = _too_long(_line_counts())
    assert not long, f"modules over {MAX_MODULE_LINES} lines: " + ", ".join(
        f"{p} ({n})" for p, n in sorted(long.items())
    )


def test_the_line_limit_sees_a_long_module(tmp_path):
    # the check itself: a 501-line module is reported, a 500-line one is not
    (tmp_path / "drivers").mkdir()
    (tmp_path / "rigctl").mkdir()
    (tmp_path / "drivers" / "big.py").write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    (tmp_path / "drivers" / "full.py").write_text("x = 1\n" * MAX_MODULE_LINES)
    counts = _line_counts(tmp_path)
    assert counts["drivers/big.py"] == MAX_MODULE_LINES + 1
    assert _too_long(counts) == {"drivers/big.py": MAX_MODULE_LINES + 1}
