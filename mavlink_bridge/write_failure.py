"""A recording's file that cannot be written any more (disk full, file-size limit): noticed and named.

The foxglove SDK's MCAP writer does not raise from a log call whose write failed: it warns on a
logger of its own for that and every later message. `WriteFailureWatch` turns the first warning
into one call and silences the rest; `write_cause` names the likely cause for the user.
"""

from __future__ import annotations

import logging
import resource
import shutil
from collections.abc import Callable
from pathlib import Path

SDK_LOGGER = "foxglove.log_sink_set"
"""The logger on which the foxglove SDK's writer warns about messages it could not write."""
_PREFIX = "error logging message: "


class WriteFailureWatch(logging.Filter):
    """A filter for `SDK_LOGGER`: a failed-write warning calls `on_failure(detail)` and is not printed."""

    def __init__(self, on_failure: Callable[[str], None]):
        super().__init__()
        self.on_failure = on_failure

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if not message.startswith(_PREFIX):
            return True
        self.on_failure(message.removeprefix(_PREFIX))
        return False


def write_cause(path: Path, detail: str, chunk_bytes: int) -> str:
    """Why a write of `path` failed, as far as this process can tell (`detail`: the writer's words)."""
    limit, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    try:
        size = path.stat().st_size
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return f"the file cannot be written ({detail})"
    if limit != resource.RLIM_INFINITY and size + chunk_bytes >= limit:
        return f"the file-size limit of this process is reached ({limit} bytes, ulimit -f)"
    if free < chunk_bytes:
        return f"the disk is full ({free} bytes free)"
    return f"a write of the file failed ({detail})"
