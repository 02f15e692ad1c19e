"""Writing a file so that a reader sees the old contents or the new, never half of either."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

_UMASK = os.umask(0)  # read it once: os.umask can only be read by setting it
os.umask(_UMASK)


def write_atomically(path: str | Path, text: str, mode: int | None = None) -> None:
    """Write `text` to `path` through a temporary file beside it, synced, then renamed over
    it (a crash leaves the old file). `mode` (e.g. 0o600 for a file holding keys) applies
    from the temporary file's creation on, so the contents are never readable wider;
    without it the file gets the mode a plain open() would give it (the umask's)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK if mode is None else mode)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


CACHE_ENV = "HANDOVER_CACHE"


def cache_dir(kind: str) -> Path:
    """Where results that take seconds to make are kept (`kind`: a subfolder), e.g. the
    generated grasps: $HANDOVER_CACHE, else the user's cache folder."""
    root = os.environ.get(CACHE_ENV) or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "vmc-handover")
    return Path(root) / kind
