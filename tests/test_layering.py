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
# Modules over MAX_MODULE_LINES that are being split right now, exempt until then: each
# entry goes once its module is split (test_split_pending_modules_are_still_too_long).
_SPLIT_PENDING = {"companion/daemon/core.py"}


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
            if n > MAX_MODULE_LINES and path not in _SPLIT_PENDING]
    assert long == [], (f"over {MAX_MODULE_LINES} lines, split by concept (one concept per "
                        f"module): {'; '.join(long)}")


def test_split_pending_modules_are_still_too_long():
    counts = _line_counts()
    for path in sorted(_SPLIT_PENDING):
        assert path in counts, f"{path} (in _SPLIT_PENDING) does not exist: remove it there"
        assert counts[path] > MAX_MODULE_LINES, (
            f"{path} is {counts[path]} lines now: remove it from _SPLIT_PENDING")


@pytest.mark.parametrize("package, banned", [
    ("companion", ("sitl_sim",)),
    ("sitl_sim/autopilot", ("companion",)),
    ("sitl_sim/ground", ("companion",)),
])
def test_the_stand_ins_never_import_the_companion(package, banned):
    assert _offences(_modules(package), banned) == []
