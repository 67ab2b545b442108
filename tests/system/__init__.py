"""System tests: whole missions as real processes over localhost (real Zenoh, real UDP).

`cli_mission` runs ``relay-sim run`` once per set of arguments and process, so that the
mission test and the fast-against-real-time test can share one ~30 s mission.
"""

import atexit
import json
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

RELAY_SIM = str(Path(sys.executable).parent / "relay-sim")

_ROOT = Path(tempfile.mkdtemp(prefix="relay-system-"))
atexit.register(shutil.rmtree, _ROOT, ignore_errors=True)
_CACHE: dict[tuple[str, ...], "CliMission"] = {}


@dataclass(frozen=True)
class CliMission:
    out: Path
    returncode: int
    stderr: str
    summary: dict
    wall_s: float


def cli_mission(*args: str, timeout_s: float = 240.0) -> CliMission:
    """``relay-sim run ARGS --out DIR`` (cached per ARGS): its exit code, stderr, summary."""
    import time

    key = tuple(args)
    if key not in _CACHE:
        out = _ROOT / f"run-{len(_CACHE)}"
        t0 = time.monotonic()
        proc = subprocess.run([RELAY_SIM, "run", *args, "--out", str(out)],
                              capture_output=True, text=True, timeout=timeout_s)
        wall = time.monotonic() - t0
        summary_path = out / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        _CACHE[key] = CliMission(out, proc.returncode, proc.stderr, summary, wall)
    return _CACHE[key]


def tail(text: str, n: int = 40) -> str:
    return "\n".join(text.splitlines()[-n:])
