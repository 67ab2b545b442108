"""What an experiment leaves behind: CSV files, markdown tables, claim.md and RESULTS.md.

Theory of operation. Each experiment writes into DIR/<name>/ and returns an
`ExperimentReport`: the command that made it, a few lines on its set-up, tables in the
paper's form, the claims (`Claim`: the paper's statement, our figure with its spread,
whether it holds and why), the figures and the raw CSVs. `write_claim_md` renders one
report as DIR/<name>/claim.md; `write_results_md` gathers several into one document
(DIR/RESULTS.md, or docs/RESULTS.md), with every link rewritten relative to that file.
`splice_results_md` regenerates some experiments inside such a document and keeps the
others as they are: each one's section (from its "## name:" heading to the next) and
its rows of the summary table are replaced, and a line under the title says which
experiments were regenerated, by which command.

A claim "holds" only by the criterion written next to it; one that does not hold says
so, with the likely reason. Verdicts are one of HOLDS_VALUES; "vacuous" marks a claim
that could not have failed in the data at hand (e.g. every setting tied), so it is
neither a "yes" nor a "no". Every claim carries its power (`stats.Power`), which its
Holds cell states after the verdict (`holds_cell`): "**partly** (n = 30, CI includes
0; about 85 scenarios would settle it)".
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sitl_sim.harness.experiments.stats import Power

__all__ = [
    "HOLDS_VALUES",
    "Claim",
    "holds_cell",
    "Table",
    "ExperimentReport",
    "write_csv",
    "markdown_table",
    "render_report",
    "write_claim_md",
    "write_results_md",
    "splice_results_md",
]

log = logging.getLogger(__name__)

HOLDS_VALUES = ("yes", "no", "partly", "vacuous", "n/a")


@dataclass(frozen=True)
class Claim:
    """One row of a claim table."""

    id: str  # e.g. "S1-a"
    claim: str  # the paper's statement (or the question, for a beyond-the-paper row)
    paper: str  # the paper's figure, or where it says so
    ours: str  # our figure with its spread
    holds: str  # one of HOLDS_VALUES
    criterion: str  # how "holds" was decided
    note: str = ""  # likely reason when it does not hold, caveats
    power: Power = field(kw_only=True)  # the n the verdict rests on (stats.Power)

    def __post_init__(self) -> None:
        if self.holds not in HOLDS_VALUES:
            raise ValueError(f"holds: must be one of {list(HOLDS_VALUES)}, got {self.holds!r}")
        if not isinstance(self.power, Power):
            raise ValueError(f"power: must be a stats.Power, got {self.power!r}")
        if self.holds == "yes" and self.power.tested and not self.power.excludes_zero:
            raise ValueError(f"holds: {self.id} is a directional claim whose CI includes 0, "
                             "so it cannot be 'yes'")


def holds_cell(claim: Claim) -> str:
    """The Holds cell: the verdict in bold, then its power, e.g. "**yes** (n = 30, CI
    excludes 0)"."""
    return f"**{claim.holds}** ({claim.power.text()})"


@dataclass(frozen=True)
class Table:
    """A markdown table with its caption."""

    caption: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]

    def markdown(self) -> str:
        return markdown_table(self.header, self.rows)


@dataclass
class ExperimentReport:
    """Everything one experiment produced, for claim.md and RESULTS.md."""

    name: str
    title: str
    paper_ref: str  # e.g. "Fig. 9"
    command: str
    out_dir: Path
    setup: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    claims: list[Claim] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    csvs: list[Path] = field(default_factory=list)
    wall_time_s: float = math.nan


def _cell(value: object) -> str:
    if isinstance(value, float):
        text = "n/a" if not math.isfinite(value) else format(value, ".4g")
    else:
        text = str(value)
    # A pipe would end the cell; a newline would end the row.
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[object], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table; every row must have len(header) cells."""
    if len(header) == 0:
        raise ValueError("header: a table needs at least one column")
    width = len(header)
    for i, row in enumerate(rows):
        if len(row) != width:
            raise ValueError(f"rows[{i}]: expected {width} cells, got {len(row)}")
    lines = ["| " + " | ".join(_cell(h) for h in header) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(path: Path | str, header: Sequence[str], rows: Sequence[Sequence[object]]
              ) -> Path:
    """Write ``rows`` under ``header``; floats with 8 significant digits."""
    out = Path(path)
    width = len(header)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i, row in enumerate(rows):
            if len(row) != width:
                raise ValueError(f"rows[{i}]: expected {width} values, got {len(row)}")
            w.writerow([format(v, ".8g") if isinstance(v, float) else v for v in row])
    return out


def _claims_table(claims: Sequence[Claim]) -> str:
    header = ("ID", "Claim", "Paper", "Ours", "Holds", "Criterion", "Note")
    rows = [(c.id, c.claim, c.paper, c.ours, holds_cell(c), c.criterion, c.note)
            for c in claims]
    return markdown_table(header, rows)


def _link(target: Path, relative_to: Path) -> str:
    return Path(os.path.relpath(Path(target).resolve(), Path(relative_to).resolve())).as_posix()


def render_report(report: ExperimentReport, link_base: Path, heading: str = "#") -> str:
    """The markdown of one report; figure and CSV links relative to ``link_base``."""
    wall = "" if not math.isfinite(report.wall_time_s) else \
        f" Wall time {report.wall_time_s:.0f} s."
    parts = [f"{heading} {report.name}: {report.title} ({report.paper_ref})", "",
             f"Command: `{report.command}`.{wall}", ""]
    if report.setup:
        parts += [f"- {line}" for line in report.setup] + [""]
    for table in report.tables:
        parts += [f"**{table.caption}**", "", table.markdown(), ""]
    if report.claims:
        parts += ["**Claims**", "", _claims_table(report.claims), ""]
    for fig in report.figures:
        rel = _link(fig, link_base)
        parts += [f"![{Path(fig).stem}]({rel})", ""]
    if report.csvs:
        parts += ["Raw data: " + ", ".join(f"[{Path(c).name}]({_link(c, link_base)})"
                                           for c in report.csvs), ""]
    return "\n".join(parts)


def write_claim_md(report: ExperimentReport) -> Path:
    """DIR/<name>/claim.md of ``report``."""
    out = Path(report.out_dir) / "claim.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render_report(report, out.parent) + "\n", encoding="utf-8")
    return out


def write_results_md(reports: Sequence[ExperimentReport], path: Path | str, *, command: str,
                     preamble: Sequence[str] = ()) -> Path:
    """One document with every report and a summary of all claims; links relative to it."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    base = out.parent
    total = sum(r.wall_time_s for r in reports if math.isfinite(r.wall_time_s))
    parts = ["# Results: the paper's Sec. 5, reproduced and extended", "",
             f"Made by `{command}` (total wall time {total / 60.0:.1f} min).", ""]
    parts += list(preamble)
    if preamble:
        parts.append("")
    summary_rows = [(c.id, r.name, c.claim, c.ours, holds_cell(c))
                    for r in reports for c in r.claims]
    if summary_rows:
        parts += ["## Summary of the claims", "",
                  markdown_table(("ID", "Experiment", "Claim", "Ours", "Holds"), summary_rows),
                  ""]
    for r in reports:
        parts += [render_report(r, base, heading="##"), ""]
    out.write_text("\n".join(parts), encoding="utf-8")
    log.info("wrote %s (%d experiments)", out, len(reports))
    return out


_UPDATED = "Regenerated since, experiment by experiment: "


def _summary_rows(report: ExperimentReport) -> list[str]:
    return markdown_table(("ID", "Experiment", "Claim", "Ours", "Holds"),
                          [(c.id, report.name, c.claim, c.ours, holds_cell(c))
                           for c in report.claims]).splitlines()[2:]


def splice_results_md(reports: Sequence[ExperimentReport], path: Path | str, *,
                      command: str) -> Path:
    """Replace the sections and summary rows of ``reports`` in the results document at
    ``path`` (written by `write_results_md`), keep everything else; a report whose
    experiment is not in it yet is appended."""
    out = Path(path)
    lines = out.read_text(encoding="utf-8").splitlines()
    base = out.parent
    for r in reports:
        # The summary rows: | ID | name | ... |, replaced where the first one stood.
        rows = [i for i, line in enumerate(lines)
                if line.startswith("| ") and _cell_of(line, 1) == r.name]
        new_rows = _summary_rows(r)
        if rows:
            lines[rows[0]:rows[-1] + 1] = new_rows
        # The section: from its heading to the next "## " heading (or the end).
        heads = [i for i, line in enumerate(lines) if line.startswith(f"## {r.name}: ")]
        section = render_report(r, base, heading="##").splitlines()
        if heads:
            start = heads[0]
            end = next((i for i in range(start + 1, len(lines))
                        if lines[i].startswith("## ")), len(lines))
            lines[start:end] = section + ["", ""]  # as write_results_md spaces them
        else:
            lines += ["", *section]
    note = f"`{command}` ({', '.join(r.name for r in reports)})"
    at = next((i for i, line in enumerate(lines) if line.startswith(_UPDATED)), None)
    if at is None:
        made = next((i for i, line in enumerate(lines) if line.startswith("Made by ")), 0)
        lines[made + 1:made + 1] = ["", _UPDATED + note + "."]
    else:
        lines[at] = lines[at].rstrip(".") + "; " + note + "."
    out.write_text("\n".join(lines).rstrip("\n") + "\n", encoding="utf-8")
    log.info("spliced %s into %s", ", ".join(r.name for r in reports), out)
    return out


def _cell_of(line: str, k: int) -> str:
    """Cell ``k`` of a markdown table row (escaped pipes kept inside their cell)."""
    cells, cur, prev = [], "", ""
    for ch in line.strip()[1:]:
        if ch == "|" and prev != "\\":
            cells.append(cur.strip())
            cur = ""
        else:
            cur += ch
        prev = ch
    return cells[k] if k < len(cells) else ""
