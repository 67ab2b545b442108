"""`relay-sim safety-report`: docs/SAFETY.md rendered from the figures the tests measured.

Theory of operation. Every figure in docs/SAFETY.md is measured by a test. A test
records what it measured under a name (the ``figures`` fixture of tests/conftest.py:
``figures("gps_faults.outliers.rejected", 33)``); a pytest run given ``--figures
FILE`` merges every recorded figure into FILE, a JSON object keyed by figure name:

    {"version": 1,
     "figures": {"gps_faults.outliers.rejected":
                     {"value": 33, "test": "tests/hardening/...::test_...",
                      "recorded_utc": "2025-01-01T12:00:00Z"}, ...}}

A later run replaces the figures it records and keeps the others, so one test can be
rerun alone. The template (docs/safety/SAFETY.template.md) is SAFETY.md with a
placeholder wherever a figure goes:

    {{name}}          the value as recorded (an integer with thousands separators)
    {{name:spec}}     the value through a Python format spec, e.g. {{name:.3f}}
    {{#prefix}}       how many names are recorded one level under ``prefix.`` (the
                      cases of a parametrised test, each recording ``prefix.case.x``)

This command replaces each placeholder and appends a table of every figure used, with
the test that measured it and when, so that each number can be traced. A name that was
never recorded is an error (one line, exit 2): SAFETY.md never shows a figure that no
test measured. In a table whose header has a "figure measured" column, that column
must hold no number outside a placeholder (`typed_figures` finds them; a test checks
the template), so no figure is typed by hand.

To add a row: record the figure in the test, write the row with its placeholders in
the template, run the test with ``--figures docs/safety/figures.json``, then this
command (`make safety` does all of it for every test that records a figure, then
drops the figures the template no longer uses, ``--prune``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import tempfile
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from protocol.errors import ProtocolError
from protocol.links.cli import add_subcommand

__all__ = ["FIGURES_VERSION", "NAME_RE", "check_name", "check_value", "load_figures",
           "merge_figures", "prune_figures", "render", "typed_figures", "used_names",
           "add_parser", "run"]

log = logging.getLogger(__name__)

FIGURES_VERSION = 1
NAME_RE = re.compile(r"^[a-z0-9_]+(\.[a-z0-9_]+)+$")
_PLACEHOLDER = re.compile(r"\{\{\s*(#?)([^}:]+?)\s*(?::([^}]*))?\}\}")
# A number standing on its own; a digit inside a word (p99, v1) is part of a name.
_TYPED = re.compile(r"(?<![\w.])\d")
_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_TEMPLATE = _ROOT / "docs" / "safety" / "SAFETY.template.md"
DEFAULT_FIGURES = _ROOT / "docs" / "safety" / "figures.json"
DEFAULT_OUTPUT = _ROOT / "docs" / "SAFETY.md"


def check_name(name: object) -> str:
    """A figure name: dotted lower-case words, at least two (``area.figure``)."""
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"figure name: expected dotted lower-case words such as "
                         f"'gps_faults.outliers.rejected', got {name!r}")
    return name


def check_value(name: str, value: object) -> int | float | str:
    """A figure's value: a finite number or a short string (bool and numpy scalars cast)."""
    if hasattr(value, "item") and not isinstance(value, str):
        value = value.item()  # a numpy scalar
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"figure {name}: the value must be finite, got {value!r}")
        return value
    if isinstance(value, str) and len(value) <= 200:
        return value
    raise ValueError(f"figure {name}: expected a number or a short string, got {value!r}")


def load_figures(path: Path | str) -> dict[str, dict[str, Any]]:
    """{name: {"value", "test", "recorded_utc"}} of a figures file; {} if it does not exist."""
    p = Path(path)
    if not p.exists():
        return {}
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ProtocolError(str(p), f"cannot read the figures: {exc}") from None
    if not isinstance(obj, dict) or obj.get("version") != FIGURES_VERSION \
            or not isinstance(obj.get("figures"), dict):
        raise ProtocolError(str(p), f"expected {{\"version\": {FIGURES_VERSION}, "
                                    f"\"figures\": {{...}}}}")
    out = {}
    for name, entry in obj["figures"].items():
        if not isinstance(entry, dict) or "value" not in entry:
            raise ProtocolError(f"{p}: figures.{name}", "expected an object with a value")
        try:
            check_name(name)
            check_value(name, entry["value"])
        except ValueError as exc:
            raise ProtocolError(f"{p}: figures.{name}", str(exc)) from None
        out[name] = entry
    return out


def merge_figures(path: Path | str, recorded: Mapping[str, tuple[object, str]],
                  now: datetime | None = None) -> int:
    """Write ``recorded`` {name: (value, test id)} into the figures file at ``path``,
    keeping the figures it does not name; atomic (a temporary file, then a rename)."""
    p = Path(path)
    figures = load_figures(p)
    stamp = (now or datetime.now(UTC)).strftime("%Y-%m-%dT%H:%M:%SZ")
    for name, (value, test) in recorded.items():
        figures[check_name(name)] = {"value": check_value(name, value), "test": str(test),
                                     "recorded_utc": stamp}
    _write_figures(p, figures)
    return len(recorded)


def used_names(template: str, figures: Mapping[str, Any]) -> set[str]:
    """The recorded names the template's placeholders use (a ``{{#prefix}}`` uses every
    name under its prefix)."""
    used = set()
    for m in _PLACEHOLDER.finditer(template):
        name = m.group(2).strip()
        if m.group(1):
            prefix = name.rstrip(".") + "."
            used.update(k for k in figures if k.startswith(prefix))
        elif name in figures:
            used.add(name)
    return used


def prune_figures(path: Path | str, template: str) -> list[str]:
    """Drop from the figures file every figure the template does not use (a renamed or
    removed test's leftovers); the names dropped."""
    p = Path(path)
    figures = load_figures(p)
    keep = used_names(template, figures)
    dropped = sorted(set(figures) - keep)
    if dropped:
        _write_figures(p, {k: v for k, v in figures.items() if k in keep})
    return dropped


def _write_figures(p: Path, figures: Mapping[str, Any]) -> None:
    p.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"version": FIGURES_VERSION, "figures": dict(sorted(figures.items()))},
                      indent=1) + "\n"
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=p.name, suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, p)


def _format(name: str, value: object, spec: str | None) -> str:
    if spec:
        try:
            return format(value, spec)
        except (TypeError, ValueError) as exc:
            raise ProtocolError(f"{{{{{name}:{spec}}}}}", f"cannot format {value!r}: {exc}") \
                from None
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render(template: str, figures: Mapping[str, Mapping[str, Any]], *,
           template_name: str = "the template", figures_name: str = "the figures file") -> str:
    """The document: every placeholder of ``template`` replaced, and the table of the
    figures it used appended. Raises ProtocolError naming every figure not recorded."""
    used: dict[str, Mapping[str, Any]] = {}
    missing: list[str] = []

    def one(m: re.Match) -> str:
        count, name, spec = m.group(1), m.group(2).strip(), (m.group(3) or "").strip()
        if count:
            prefix = name.rstrip(".") + "."
            hits = [k for k in figures if k.startswith(prefix)]
            if not hits:
                missing.append(f"#{name}")
            for k in hits:
                used[k] = figures[k]
            cases = {k[len(prefix):].split(".")[0] for k in hits}
            return _format(name, len(cases), spec)
        if name not in figures:
            missing.append(name)
            return m.group(0)
        used[name] = figures[name]
        return _format(name, figures[name]["value"], spec)

    body = _PLACEHOLDER.sub(one, template)
    if missing:
        shown = ", ".join(sorted(set(missing))[:8])
        more = len(set(missing)) - 8
        raise ProtocolError(figures_name, f"{len(set(missing))} figure(s) of {template_name} "
                            f"never recorded: {shown}{f' and {more} more' if more > 0 else ''}"
                            " (run their tests with --figures)")
    rows = ["| figure | value | measured by | recorded (UTC) |", "|---|---|---|---|"]
    for name in sorted(used):
        e = used[name]
        rows.append(f"| `{name}` | {_escape(_format(name, e['value'], None))} | "
                    f"`{_escape(str(e.get('test', '')))}` | {e.get('recorded_utc', '')} |")
    appendix = ["", "## Where each figure comes from", "",
                f"Every figure above, as its test recorded it ({len(used)} figures).", "",
                *rows]
    return body.rstrip("\n") + "\n" + "\n".join(appendix) + "\n"


def typed_figures(template: str) -> list[tuple[int, str]]:
    """(line number, cell) of every "figure measured" cell holding a number outside a
    placeholder: a figure typed by hand. A digit inside a word (p99, v1) is a name."""
    out = []
    column = None
    for no, line in enumerate(template.splitlines(), 1):
        if not line.startswith("|"):
            column = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if column is None:
            lowered = [c.lower() for c in cells]
            column = lowered.index("figure measured") if "figure measured" in lowered else -1
            continue
        if column < 0 or column >= len(cells) or set(line.replace("|", "").strip()) <= {"-"}:
            continue
        bare = _PLACEHOLDER.sub("", cells[column])
        if _TYPED.search(bare):
            out.append((no, cells[column]))
    return out


# -- the command ----------------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "safety-report",
                       "render docs/SAFETY.md from the figures the hardening tests measured",
                       __doc__)
    p.add_argument("--figures", type=Path, default=DEFAULT_FIGURES, metavar="FILE",
                   help=f"the recorded figures (default {DEFAULT_FIGURES.relative_to(_ROOT)})")
    p.add_argument("--template", type=Path, default=DEFAULT_TEMPLATE, metavar="FILE",
                   help=f"the template (default {DEFAULT_TEMPLATE.relative_to(_ROOT)})")
    p.add_argument("-o", "--output", type=Path, default=DEFAULT_OUTPUT, metavar="FILE",
                   help=f"where to write (default {DEFAULT_OUTPUT.relative_to(_ROOT)}; '-' "
                        "for stdout)")
    p.add_argument("--prune", action="store_true",
                   help="also drop from the figures file every figure the template does not "
                        "use (what a renamed or removed test left behind)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the output file differs from the rendering")
    return p


def run(args: argparse.Namespace) -> int:
    try:
        template = args.template.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProtocolError("--template", f"cannot read {args.template}: {exc.strerror}") \
            from None
    typed = typed_figures(template)
    if typed:
        no, cell = typed[0]
        raise ProtocolError("--template", f"{args.template}:{no}: a figure typed by hand in "
                                          f"the 'figure measured' column: {cell[:80]!r} "
                                          f"({len(typed)} such cell(s))")
    if not args.figures.exists():
        raise ProtocolError("--figures", f"{args.figures} does not exist; record the figures "
                                         "first (make safety)")
    figures = load_figures(args.figures)
    text = render(template, figures, template_name=str(args.template),
                  figures_name=str(args.figures))
    if args.prune and not args.check:
        dropped = prune_figures(args.figures, template)
        if dropped:
            print(f"dropped {len(dropped)} figure(s) the template does not use from "
                  f"{args.figures}: {', '.join(dropped[:5])}{' ...' if len(dropped) > 5 else ''}")
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is not the rendering of {args.template} with "
                  f"{args.figures}; run relay-sim safety-report")
            return 1
        print(f"{args.output} is up to date")
        return 0
    if str(args.output) == "-":
        print(text, end="")
        return 0
    args.output.write_text(text, encoding="utf-8")
    print(f"wrote {args.output} ({len(figures)} figures recorded, from {args.figures})")
    return 0
