"""The workspace layout, in one place: every path a stage reads or writes is built here.

    <workspace>/
      workspace.json                      # raw root, task, resolved recipe (WorkspaceState)
      episodes/<episode>/<stage>/<key>/   # one artifact folder per episode, stage and cache key
        manifest.json                     # key, params, counters, files (written last)
        ...                               # the stage's files (layouts in schemas/artifacts.md)
      episodes/<episode>/<stage>.failed.json   # why the stage failed for this episode
      datasets/<name>/<stage>/<key>/      # dataset-level stages (export)
      lerobot/<org>/<name>                # the current dataset of each repo id: a stable path
                                          # (symlink to the export artifact's dataset/, or a copy)
      workspace.lock, workspace.lock.json # held by the one run writing here (who holds it: pid, host)

Artifacts are content-addressed by their cache key, so switching a parameter back (or building
the four ablation variants from one ingest) finds the earlier result instead of recomputing it;
`ved-data clean` drops what is no longer wanted. Because a content-addressed path changes with
every setting, `canonicalize` also points `lerobot/<repo_id>` at the dataset it just made: the layout
of LeRobot's own cache (`HF_LEROBOT_HOME/<repo_id>`), so users find it where LeRobot users look.

An artifact folder is trusted only if its manifest exists. Artifacts are built in a temporary
sibling folder and renamed into place, so a crash or Ctrl-C never leaves a half-written artifact
that a later run would trust.

Only one run writes a workspace at a time (`workspace_lock`: an OS file lock, released by the
kernel when its process dies, so a killed run never leaves a stale lock). Temporary names carry
their creator's pid and host, so start-up clean-up removes only leftovers no live process owns.
"""

from __future__ import annotations

import errno
import hashlib
import json
import logging
import os
import re
import shutil
import socket
import sys
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from ved_data.errors import VedError

WORKSPACE_FILE = "workspace.json"
EPISODES_DIR = "episodes"
DATASETS_DIR = "datasets"
LEROBOT_DIR = "lerobot"
LINK_INFO_SUFFIX = ".ved-data.json"
REPO_ID_PART = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
MANIFEST_FILE = "manifest.json"
FAILURE_SUFFIX = ".failed.json"
TMP_MARKER = ".tmp-"
TRASH_MARKER = ".trash-"
DEFAULT_WORKSPACE = Path("ved-work")
LOCK_FILE = "workspace.lock"
LOCK_OWNER_FILE = "workspace.lock.json"

logger = logging.getLogger(__name__)


def _host_tag() -> str:
    """A short, filename-safe tag of this machine (hostnames may hold characters paths should not)."""
    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]


def temporary_name(name: str) -> str:
    """`<name>.tmp-<pid>_<host>_<random>`: a temporary sibling of `name` that says who made it."""
    return f"{name}{TMP_MARKER}{os.getpid()}_{_host_tag()}_{uuid.uuid4().hex[:8]}"


def _trash_name(name: str) -> str:
    return f"{name}{TRASH_MARKER}{os.getpid()}_{_host_tag()}_{uuid.uuid4().hex[:8]}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def owned_by_live_run(name: str) -> bool:
    """Whether a temporary/trash entry was made by a process that is still running on this host.

    Names without an owner (older versions) and entries from a dead process are leftovers. An
    entry made on another host cannot be checked from here; it is treated as a leftover only
    because the caller holds the workspace lock, which no live run elsewhere could share.
    """
    marker = TMP_MARKER if TMP_MARKER in name else TRASH_MARKER
    owner = name.rsplit(marker, 1)[-1].split("_")
    if len(owner) != 3 or not owner[0].isdigit():
        return False
    pid, host = int(owner[0]), owner[1]
    return host == _host_tag() and pid != os.getpid() and _pid_alive(pid)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to `path` via a temporary file and a rename (readers never see half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(temporary_name(path.name))
    try:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_json(path: Path) -> Any:
    return json.loads(path.read_text())


@dataclass(frozen=True)
class Workspace:
    """Paths of one workspace folder."""

    root: Path

    @property
    def state_file(self) -> Path:
        return self.root / WORKSPACE_FILE

    @property
    def episodes_root(self) -> Path:
        return self.root / EPISODES_DIR

    def episode_dir(self, episode: str) -> Path:
        return self.episodes_root / episode

    def stage_root(self, episode: str, stage: str) -> Path:
        """Folder holding every cached artifact (one sub-folder per key) of `stage` for `episode`."""
        return self.episode_dir(episode) / stage

    def failure_file(self, episode: str, stage: str) -> Path:
        return self.episode_dir(episode) / f"{stage}{FAILURE_SUFFIX}"

    def dataset_stage_root(self, dataset: str, stage: str) -> Path:
        return self.root / DATASETS_DIR / dataset / stage

    @property
    def datasets_root(self) -> Path:
        return self.root / DATASETS_DIR

    @property
    def lerobot_root(self) -> Path:
        """Stable dataset paths by repo id, laid out like LeRobot's HF_LEROBOT_HOME."""
        return self.root / LEROBOT_DIR

    def dataset_link(self, repo_id: str) -> Path:
        """`<workspace>/lerobot/<org>/<name>`: where the current dataset of `repo_id` is shown."""
        return self.lerobot_root.joinpath(*repo_id_parts(repo_id))

    def episode_names(self) -> list[str]:
        if not self.episodes_root.is_dir():
            return []
        return sorted(p.name for p in self.episodes_root.iterdir() if p.is_dir())


def read_manifest(artifact_dir: Path) -> dict | None:
    """The artifact's manifest, or None when the artifact is absent or was never completed."""
    path = artifact_dir / MANIFEST_FILE
    if not path.is_file():
        return None
    try:
        return read_json(path)
    except (OSError, json.JSONDecodeError):
        return None


@contextmanager
def atomic_artifact(final_dir: Path) -> Iterator[Path]:
    """Yield a fresh temporary folder; on success it replaces `final_dir` whole.

    On an exception (or KeyboardInterrupt) the temporary folder is removed and `final_dir` is
    left as it was. The swap renames the old folder aside first, so even a crash between the two
    renames leaves no folder with a manifest that does not belong to its files.
    """
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = final_dir.with_name(temporary_name(final_dir.name))
    tmp.mkdir()
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    trash = None
    if final_dir.exists():
        trash = final_dir.with_name(_trash_name(final_dir.name))
        os.replace(final_dir, trash)
    os.replace(tmp, final_dir)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


def remove_leftovers(folder: Path) -> int:
    """Delete temporary and trash entries an interrupted run left behind; returns how many.

    Entries a live process on this host is still writing are left alone (`owned_by_live_run`).
    """
    removed = 0
    if not folder.is_dir():
        return removed
    for path in list(folder.rglob("*")):
        if (TMP_MARKER in path.name or TRASH_MARKER in path.name) and path.exists() and not owned_by_live_run(path.name):
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed += 1
    return removed


def completed_keys(stage_root: Path) -> list[str]:
    """Keys of the completed artifacts under a stage root (folders with a manifest)."""
    if not stage_root.is_dir():
        return []
    return sorted(p.name for p in stage_root.iterdir() if p.is_dir() and (p / MANIFEST_FILE).is_file())


def folder_size(folder: Path) -> int:
    """Bytes of every file under `folder` (0 if absent)."""
    if not folder.is_dir():
        return 0
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def repo_id_parts(repo_id: str) -> tuple[str, ...]:
    """`org/name` (or `name`) split into path parts, refusing anything that could leave the folder."""
    parts = tuple(repo_id.split("/"))
    if not 1 <= len(parts) <= 2 or not all(REPO_ID_PART.match(part) and ".." not in part for part in parts):
        raise VedError(f"repo id {repo_id!r} must look like ORG/NAME (letters, digits, '.', '_', '-')")
    return parts


def is_dataset_dir(path: Path) -> bool:
    """A LeRobot dataset folder: it has meta/info.json."""
    return (path / "meta" / "info.json").is_file()


def show_dataset_at(link: Path, target: Path) -> str:
    """Make `link` show the dataset folder `target`; returns how: "symlink" or "copy".

    A relative symlink where the filesystem has them (moving the workspace keeps it valid), else a
    copy (hard links where possible). Replaced atomically: a reader sees the old dataset or the new
    one, never a mix. `link + ".ved-data.json"` says which artifact it shows, so an up-to-date copy
    is not copied again.
    """
    link.parent.mkdir(parents=True, exist_ok=True)
    _remove_marked(link.parent)
    relative = os.path.relpath(target, link.parent)
    info_path = link.with_name(link.name + LINK_INFO_SUFFIX)
    info = {"artifact": relative}
    if link.is_symlink() and os.readlink(link) == relative:
        return "symlink"
    tmp = link.with_name(temporary_name(link.name))
    try:
        os.symlink(relative, tmp, target_is_directory=True)
        how = "symlink"
    except (OSError, NotImplementedError):
        how = "copy"
    if how == "copy":
        if link.is_dir() and not link.is_symlink() and info_path.is_file() and read_json(info_path) == {**info, "how": how}:
            return how
        with atomic_artifact(link) as folder:
            shutil.copytree(target, folder, dirs_exist_ok=True, copy_function=_link_or_copy)
    else:
        if link.is_dir() and not link.is_symlink():  # a copy made earlier (or by hand): swap it out whole
            trash = link.with_name(_trash_name(link.name))
            os.replace(link, trash)
            os.replace(tmp, link)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, link)
    write_json_atomic(info_path, {**info, "how": how})
    return how


def _link_or_copy(source: str, destination: str) -> None:
    try:
        os.link(source, destination)
    except OSError:
        shutil.copy2(source, destination)


def _remove_marked(folder: Path) -> None:
    """Temporary or trash entries left in `folder` by an interrupted swap (not recursive)."""
    for path in folder.iterdir():
        if (TMP_MARKER in path.name or TRASH_MARKER in path.name) and not owned_by_live_run(path.name):
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)


class WorkspaceBusyError(VedError):
    """Another live run holds the workspace's lock."""


def check_workspace_path(root: Path) -> None:
    """A workspace is a folder: refuse a path that is a file (or lies under one) with one line."""
    for part in (root, *root.parents):
        if part.exists():
            if not part.is_dir():
                raise VedError(f"{part}: is a file, not a folder; pass --workspace a folder (it is created if missing)")
            return


def _lock_owner_text(owner_file: Path) -> str:
    try:
        owner = read_json(owner_file)
    except (OSError, json.JSONDecodeError):
        return "another run"
    started = time.strftime("%H:%M:%S", time.localtime(owner.get("started", 0)))
    return f"`{owner.get('command', 'ved-data')}` (pid {owner.get('pid')} on {owner.get('host')}, since {started})"


@contextmanager
def workspace_lock(root: Path, command: str, wait: bool = False) -> Iterator[None]:
    """Hold the workspace's exclusive lock for a writing run (`ingest`, `canonicalize`, `clean`).

    Refuses at once with one line naming the holder, or with `wait` logs that line and blocks until
    the holder ends. The kernel releases the lock when its process dies (even on SIGKILL), so a
    stale lock is reclaimed by simply acquiring it; the owner record is then overwritten.
    Read-only commands (`status`, `view`) take no lock.
    """
    from filelock import FileLock, Timeout

    check_workspace_path(root)
    root.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(root / LOCK_FILE), thread_local=False)
    owner_file = root / LOCK_OWNER_FILE
    try:
        lock.acquire(timeout=0)
    except Timeout:
        holder = _lock_owner_text(owner_file)
        if not wait:
            raise WorkspaceBusyError(
                f"{root}: workspace is in use by {holder}; wait for it to finish or re-run with --wait"
            ) from None
        logger.warning("%s: workspace is in use by %s; waiting for it to finish", root, holder)
        lock.acquire()
    try:
        write_json_atomic(owner_file, {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
                                       "started": time.time(), "argv": sys.argv})
        yield
    finally:
        owner_file.unlink(missing_ok=True)
        lock.release()


def describe_os_error(error: OSError) -> str:
    """One line for an OS error: the path, the problem and what to do about it."""
    where = error.filename or "a file"
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"{where}: no space left on the device; free some space (or point --workspace at a bigger disk) "
                "and re-run: finished artifacts are kept")
    if error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{where}: {error.strerror}; check that you may write there, or choose another --workspace/--output"
    return f"{where}: {error.strerror or error}"
