"""Where numba keeps the compiled kernels (``cache=True``), so that a run loads them.

Theory of operation. Every kernel is compiled once (tens of seconds for all of them)
and then loaded from numba's cache in milliseconds. numba looks for a writable cache
folder beside the source (``__pycache__``), then in the user's cache folder
(``$XDG_CACHE_HOME/numba``, ``~/.cache/numba``); when neither is writable, as in a
read-only install run by an account without a home (a service, a container), it
refuses to define a cached kernel at all: the import fails with "no locator
available". `ensure_cache_dir`, run before any kernel is defined by each package that
has kernels (``companion/__init__.py``, ``sitl_sim/ground/drive.py``) with its own
folder, leaves numba's choice alone wherever numba has one, and otherwise points
``NUMBA_CACHE_DIR`` at a private folder in the temporary directory
(``relay-uav-numba-<uid>``, mode 0700, used only if this user owns it and nobody else
may write it: a cache is machine code this process will run).
``NUMBA_CACHE_DIR`` set by the user always wins.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["ensure_cache_dir", "choose_cache_dir", "writable"]


def writable(folder: Path) -> bool:
    """numba's test of a cache folder: it can be made, and a file written in it."""
    try:
        os.makedirs(folder, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _user_cache_dir() -> Path:
    """numba's user-wide cache folder (numba.misc.appdirs, without importing numba)."""
    if sys.platform == "win32":
        return Path(os.environ.get("LOCALAPPDATA", Path.home() / "AppData" / "Local")) / \
            "numba"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "numba"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "numba"


def _private_temp_dir() -> Path | None:
    """``<tmp>/relay-uav-numba-<uid>``, made 0700; None if another user could write it."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    folder = Path(tempfile.gettempdir()) / f"relay-uav-numba-{uid}"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
    except OSError:
        return None
    if hasattr(os, "getuid") and (st.st_uid != uid or st.st_mode & 0o022 or
                                  folder.is_symlink()):
        return None
    return folder


def choose_cache_dir(package_dir: Path, *, user_dir: Path,
                     probe: Callable[[Path], bool] = writable,
                     temp_dir: Callable[[], Path | None] = _private_temp_dir) -> Path | None:
    """The NUMBA_CACHE_DIR to set, or None where numba has a cache folder of its own
    (``package_dir/__pycache__`` or ``user_dir`` writable): a private temporary folder,
    or a fresh one when that is unsafe."""
    if probe(package_dir / "__pycache__") or probe(user_dir):
        return None
    return temp_dir() or Path(tempfile.mkdtemp(prefix="relay-uav-numba-"))


def ensure_cache_dir(package_dir: Path) -> None:
    """Set NUMBA_CACHE_DIR where numba would find no cache folder for the kernels of the
    package in ``package_dir`` (module docstring)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    try:
        user = _user_cache_dir()
    except RuntimeError:  # Path.home() without a home
        user = Path(tempfile.gettempdir()) / "nonexistent-home" / "numba"
    folder = choose_cache_dir(Path(package_dir), user_dir=user)
    if folder is None:
        return
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba read its environment already
        config.CACHE_DIR = str(folder)
