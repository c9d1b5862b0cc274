"""SODA Lab: Self-Organizing Distinctive-state Abstraction (Provost 2007), reference implementation."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__version__ = "0.1.0"


def _numba_cache_dir() -> str:
    """A numba cache folder keyed by a hash of every source file of the package.

    numba's own cache is invalidated only when the file of the compiled function itself
    changes, not when a kernel it inlines (in another module) does: an edit to ``laser.py``
    would silently keep a stale ``world.step_batch``. Keying the folder on all sources makes
    every edit start from a clean cache; unchanged trees reuse theirs.
    """
    digest = hashlib.sha1()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "soda-lab" / "numba"
    return str(base / digest.hexdigest()[:16])


# Must happen before numba is first imported (it reads the setting once, at import).
os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())

# `import soda` makes the Gymnasium ids known (soda/TMaze-v0, soda/TMaze-A1-v0, ...); only
# gymnasium is imported here, the environments load when first made.
from soda.registration import register_envs  # noqa: E402

register_envs()
