"""Writing result files so that a crash never leaves a half-written one behind."""

import os
import tempfile
from pathlib import Path


def write_atomically(path: str | Path, text: str) -> Path:
    """
    Write ``text`` to ``path`` all at once: into a temporary file in the same folder, then ``os.replace`` onto
    ``path``. A reader (or a resumed run) sees the old file or the new one, never a truncated one.

    :return: The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, partial = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    try:
        os.chmod(partial, 0o644)  # mkstemp makes it private; a result file is as readable as any other
        with os.fdopen(descriptor, "w", newline="") as file:
            file.write(text)
            file.flush()
            os.fsync(file.fileno())
        os.replace(partial, path)
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise
    return path
