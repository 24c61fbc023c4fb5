"""Where a recording goes: an `.rrd` file, or a freshly spawned viewer when there is a display.

The sink is attached before anything is logged, so nothing is buffered in memory for the whole
episode. Headless machines (no `DISPLAY` / `WAYLAND_DISPLAY`) get a file by default, which
`rerun FILE.rrd` opens later on any machine.
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import rerun as rr
import rerun.blueprint as rrb

logger = logging.getLogger(__name__)

APPLICATION_ID = "ved-data"
DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY")


def has_display() -> bool:
    """Whether a native viewer could open a window here."""
    return any(os.environ.get(name) for name in DISPLAY_VARIABLES)


@contextmanager
def open_recording(name: str, blueprint: rrb.Blueprint, save: Path | None) -> Iterator[rr.RecordingStream]:
    """A recording stream writing to `save`, or to a spawned viewer when `save` is None.

    The stream is flushed and disconnected on exit, so the file is complete when the block ends.
    """
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.send_recording_name(name)
    if save is not None:
        save = Path(save)
        save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(save, default_blueprint=blueprint)
        logger.info("writing recording to %s", save)
    else:
        rec.spawn(default_blueprint=blueprint)
    try:
        yield rec
    finally:
        rec.flush()
        rec.disconnect()
