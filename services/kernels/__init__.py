"""The maths: numpy arrays in, numpy arrays out, compiled by numba and cached on disk.

Where the compiled code is cached (decided here, before any kernel module
imports numba):

1. ``NUMBA_CACHE_DIR`` when it is set (a systemd unit sets it to its
   ``CacheDirectory``, see ``deploy/systemd/aca@.service``);
2. else numba's own choice: ``__pycache__`` beside the sources when that is
   writable (a checkout, an editable install), else the user's cache folder
   (``~/.cache/numba``: a non-editable install into a read-only
   site-packages);
3. else, where neither is writable (a service user with no home), a folder
   of this user's in the temporary directory, so a kernel is still compiled
   once per boot rather than failing to import.
"""

from __future__ import annotations

import functools
import os
import sys
import tempfile
from pathlib import Path


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (made if missing): tried, since root ignores mode bits."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def cache_dir(package_dir: Path, user_cache: Path, temp: Path, uid: int,
              writable=_writable) -> Path | None:
    """The folder to give numba as ``NUMBA_CACHE_DIR``; None where numba's own locators will do."""
    if writable(package_dir / "__pycache__") or writable(user_cache):
        return None
    return temp / f"uav-aca-numba-{uid}"


def _user_cache() -> Path:
    """Where numba's user-wide locator puts its cache (numba uses appdirs' user cache dir)."""
    try:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    except RuntimeError:  # no home directory at all
        return Path("/nonexistent")
    return Path(base) / "numba"


def configure() -> Path:
    """Set ``NUMBA_CACHE_DIR`` where numba's own locators have nowhere to write; where the cache is."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen:
        return Path(chosen)
    package, user, writable = Path(__file__).parent, _user_cache(), functools.cache(_writable)
    folder = cache_dir(package, user, Path(tempfile.gettempdir()), os.getuid(), writable)
    if folder is None:
        return package / "__pycache__" if writable(package / "__pycache__") else user
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:  # imported before us: make it read the variable again
        from numba.core import config

        config.reload_config()
    return folder


CACHE_LOCATION = configure()
"""Where this process's compiled kernels are cached (for messages)."""
