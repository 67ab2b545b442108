"""The package rules of docs/ARCHITECTURE.md, checked by parsing every module's imports.

- `protocol` imports neither side; its one I/O part, `protocol/links/`, imports only
  `protocol` (and the standard and third-party libraries).
- Nothing under `protocol/` outside `protocol/links/` imports threading, socket, zenoh or
  pymavlink's mavutil: the contracts are pure.
- `companion` never imports `sitl_sim`; `sitl_sim.autopilot` and `sitl_sim.ground` (the
  stand-ins for hardware) never import `companion`.

Every import counts, also one inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
IO_MODULES = ("threading", "socket", "zenoh", "pymavlink.mavutil")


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


@pytest.mark.parametrize("package, banned", [
    ("companion", ("sitl_sim",)),
    ("sitl_sim/autopilot", ("companion",)),
    ("sitl_sim/ground", ("companion",)),
])
def test_the_stand_ins_never_import_the_companion(package, banned):
    assert _offences(_modules(package), banned) == []
