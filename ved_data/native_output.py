"""Keep native libraries' console chatter (MediaPipe/LiteRT, SVT-AV1, progress bars) out of the way.

Those libraries write straight to file descriptor 2 from C++, below Python's logging, and no
environment variable silences all of them. Inside `captured_native_output`, fd 1 and fd 2 go to a
temporary file; afterwards its text is logged at DEBUG (so `--verbose` still shows everything).
When DEBUG is already enabled nothing is captured at all.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from contextlib import contextmanager
from typing import Iterator

logger = logging.getLogger(__name__)


@contextmanager
def captured_native_output(label: str) -> Iterator[None]:
    if logger.isEnabledFor(logging.DEBUG) or os.environ.get("VED_DATA_NATIVE_OUTPUT") == "show":
        yield
        return
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            text = sink.read().decode(errors="replace").strip()
            if text:
                logger.debug("%s native output:\n%s", label, text)
