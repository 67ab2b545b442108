"""Built-in scenarios shipped with the package."""

from pathlib import Path

SCENARIO_DIR = Path(__file__).resolve().parent
DEFAULT_SCENARIO = SCENARIO_DIR / "default.json"
DELFT_SCENARIO = SCENARIO_DIR / "delft.json"
