"""The package rules of docs/ARCHITECTURE.md, checked by parsing every module's imports.

- `protocol` imports neither side; its one I/O part, `protocol/links/`, imports only
  `protocol` (and the standard and third-party libraries).
- Nothing under `protocol/` outside `protocol/links/` imports threading, socket, zenoh or
  pymavlink's mavutil: the contracts are pure.
- `companion` never imports `sitl_sim`; `sitl_sim.autopilot` and `sitl_sim.ground` (the
  stand-ins for hardware) never import `companion`.
- One concept per module: no module under `companion/`, `protocol/` or `sitl_sim/` is
  over 600 lines.

Every import counts, also one inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
IO_MODULES = ("threading", "socket", "zenoh", "pymavlink.mavutil")
MAX_MODULE_LINES = 600


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports; ``from a import b`` counts as ``a`` and ``a.b``."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            out.add(node.module)
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return out


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _within(name: str, module: str) -> bool:
    return name == module or name.startswith(module + ".")


def _offences(paths: list[Path], banned: tuple[str, ...]) -> list[str]:
    return [f"{p.relative_to(ROOT)} imports {name}" for p in paths for name in sorted(_imports(p))
            if any(_within(name, b) for b in banned)]


def _in_links(path: Path) -> bool:
    return (ROOT / "protocol" / "links") in path.parents


def test_the_rules_see_the_packages():
    assert len(_modules("protocol")) > 20 and any(_in_links(p) for p in _modules("protocol"))
    links_bus = ROOT / "protocol" / "links" / "bus.py"
    assert "threading" in _imports(links_bus) and "zenoh" in _imports(links_bus)
    assert "pymavlink.mavutil" in _imports(ROOT / "protocol" / "links" / "mavlink.py")


def test_protocol_imports_neither_side():
    assert _offences(_modules("protocol"), ("companion", "sitl_sim")) == []


def test_protocol_outside_links_does_no_io():
    pure = [p for p in _modules("protocol") if not _in_links(p)]
    assert _offences(pure, IO_MODULES) == []


def test_the_links_import_only_protocol_of_the_project():
    links = [p for p in _modules("protocol") if _in_links(p)]
    assert links
    assert _offences(links, ("companion", "sitl_sim")) == []


def _line_counts() -> dict[str, int]:
    """Lines (as ``wc -l`` counts them) of every module of the three packages."""
    return {p.relative_to(ROOT).as_posix(): len(p.read_text(encoding="utf-8").splitlines())
            for package in ("companion", "protocol", "sitl_sim") for p in _modules(package)}


def test_no_module_is_over_600_lines():
    counts = _line_counts()
    assert len(counts) > 100
    long = [f"{path}: {n} lines" for path, n in sorted(counts.items())
            if n > MAX_MODULE_LINES]
    assert long == [], (f"over {MAX_MODULE_LINES} lines, split by concept (one concept per "
                        f"module): {'; '.join(long)}")


@pytest.mark.parametrize("package, banned", [
    ("companion", ("sitl_sim",)),
    ("sitl_sim/autopilot", ("companion",)),
    ("sitl_sim/ground", ("companion",)),
])
def test_the_stand_ins_never_import_the_companion(package, banned):
    assert _offences(_modules(package), banned) == []


def _in_daemon(path: Path) -> bool:
    return (ROOT / "companion" / "daemon") in path.parents


def test_the_companion_outside_its_daemon_does_no_io():
    """The core, the models and the planners are pure; only companion/daemon/ does I/O."""
    pure = [p for p in _modules("companion") if not _in_daemon(p)]
    assert len(pure) > 30
    assert _offences(pure, IO_MODULES) == []
    assert "threading" in _imports(ROOT / "companion" / "daemon" / "service.py")


def test_the_harness_never_imports_the_daemon():
    """Fast time and the benchmarks wire the pure core (companion.core), not the daemon."""
    assert _offences(_modules("sitl_sim/harness"), ("companion.daemon",)) == []


def _is_super(node: ast.AST) -> bool:
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
        node.func.id == "super"


def _calls(path: Path, names: set[str]) -> list[str]:
    """Calls of methods ``names`` in ``path``; an override's ``super().name(...)`` (its
    delegation to the core's own method) is not one."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    return [f"{path.relative_to(ROOT)}:{n.lineno} calls {n.func.attr}"
            for n in ast.walk(tree) if isinstance(n, ast.Call)
            and isinstance(n.func, ast.Attribute) and n.func.attr in names
            and not _is_super(n.func.value)]


def test_the_tick_sequence_exists_once():
    """begin_tick -> prepare_plan -> accept_plan is written in ControlCycle only; the
    daemon, fast time and the replay all drive it."""
    cycle = ROOT / "companion" / "core" / "control_cycle.py"
    steps = {"begin_tick", "prepare_plan", "accept_plan"}
    assert {c.rsplit(" ", 1)[1] for c in _calls(cycle, steps)} == steps
    # (the facade's own delegation to its Commanding is not a tick sequence)
    facade = ROOT / "companion" / "core" / "companion.py"
    elsewhere = [c for pkg in ("companion", "sitl_sim") for p in _modules(pkg) if p != cycle
                 for c in _calls(p, steps) if not (p == facade and "begin_tick" in c)]
    assert elsewhere == []
    for shell in ("companion/daemon/service.py", "sitl_sim/harness/fast_time.py",
                  "sitl_sim/harness/replay.py"):
        assert _calls(ROOT / shell, {"tick"}), f"{shell} does not drive the ControlCycle"
        assert "companion.core.ControlCycle" in _imports(ROOT / shell)


def test_nothing_patches_the_core_outside_tests():
    """No module assigns over a CompanionCore method (faults are a FaultPlan)."""
    import companion.core.companion as cc

    methods = {n for n, v in vars(cc.CompanionCore).items() if callable(v)}
    found = []
    for pkg in ("companion", "sitl_sim", "protocol"):
        for p in _modules(pkg):
            for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"), str(p))):
                targets = node.targets if isinstance(node, ast.Assign) else []
                found += [f"{p.relative_to(ROOT)}:{node.lineno} assigns .{t.attr}"
                          for t in targets if isinstance(t, ast.Attribute)
                          and t.attr in methods and t.attr != "__init__"
                          and not (isinstance(t.value, ast.Name) and t.value.id == "self")]
    assert methods >= {"on_fix", "on_peer_plan", "begin_tick", "poll"}
    assert found == []
