"""One small family of errors, so the CLI can catch them once and print one clear line.

Every error names *where* (file, frame) and *what* (the problem), because a user staring at a
failed run over hundreds of episodes needs to find the bad file without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class VedError(Exception):
    """Base of every error ved-data raises on purpose (bad input, missing model, bad recipe)."""


class CaptureError(VedError):
    """A raw capture breaks its contract (`schemas/capture.schema.json`).

    Raised per episode: the pipeline stops that episode, carries on with the others and lists
    the failure in the final summary and in `ved-data status`.
    """

    def __init__(self, problem: str, *, path: Path | str | None = None, frame: int | None = None):
        self.problem = problem
        self.path = Path(path) if path is not None else None
        self.frame = frame
        where = []
        if self.path is not None:
            where.append(str(self.path))
        if frame is not None:
            where.append(f"frame {frame}")
        super().__init__(f"{': '.join(where)}: {problem}" if where else problem)


class RecipeError(VedError):
    """A task recipe (`pipelines/*.toml`) is missing or fails its schema."""


class ModelNotFoundError(VedError):
    """A model file (e.g. the MediaPipe hand-landmarker bundle) is missing or fails its checksum."""


class BackendUnavailableError(VedError):
    """An optional backend (SAM2, WiLoR, ...) was asked for but is not installed or configured."""


class StageError(VedError):
    """A stage could not produce its artifact for an episode (reason in the message)."""
