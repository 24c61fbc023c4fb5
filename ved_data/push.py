"""`ved-data push`: publish an exported dataset to the Hugging Face hub, with a card saying how it was made.

The upload itself is lerobot's (`LeRobotDataset.push_to_hub`: create the repo, upload the folder,
push the card, tag the codebase version), so a pushed ved-data dataset is what lerobot expects to
find on the hub. ved-data adds, before anything is sent:

- a dataset card that says how the data was made (ved-data version, recipe and its hash,
  variant, CER design, counts, the point-cloud and action layouts), from `meta/ved_data.json`,
  passed through lerobot's card template (`dataset_description`);
- one clear error per failure, raised before any upload where it can be: no token, the repo
  already exists (without `--force`), the hub unreachable.

Nothing in the local dataset folder is written: the dataset is opened read-only under the
requested repo id (a v3 dataset's files do not store their repo id, so `--repo-id` may differ
from the id it was exported with) and lerobot uploads the folder as it is.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from ved_data.errors import VedError

logger = logging.getLogger(__name__)

DEFAULT_LICENSE = "apache-2.0"
VED_DATA_TAGS = ("ved-data", "point-cloud", "embodiment-canonicalization")
PROVENANCE_FILE = Path("meta") / "ved_data.json"
INFO_FILE = Path("meta") / "info.json"
# lerobot's push_to_hub never uploads these (image frames are re-encoded into videos/).
LEROBOT_IGNORED_DIRS = ("images",)
REPO_ID_PATTERN = re.compile(r"^[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*$")


class PushError(VedError):
    """The dataset could not be pushed (no token, repo exists, hub unreachable, hub refused)."""


@dataclass(frozen=True)
class PushResult:
    """What was pushed: where, which local files, and the ved-data part of the card."""

    repo_id: str
    url: str
    branch: str | None
    private: bool
    files: list[str]
    card_description: str


def read_provenance(dataset: Path) -> dict[str, Any]:
    """The dataset's `meta/ved_data.json`; a clear error when the folder is not a ved-data export."""
    dataset = Path(dataset)
    if not (dataset / INFO_FILE).is_file():
        raise PushError(f"{dataset}: not a LeRobot dataset (no {INFO_FILE}); pass the folder `ved-data canonicalize` printed")
    if not (dataset / PROVENANCE_FILE).is_file():
        raise PushError(f"{dataset}: no {PROVENANCE_FILE}; only datasets exported by ved-data can be pushed with their card")
    return json.loads((dataset / PROVENANCE_FILE).read_text())


def files_to_upload(dataset: Path) -> list[str]:
    """Relative paths (sorted, '/'-separated) of the files lerobot's push uploads from `dataset`."""
    dataset = Path(dataset)
    files = []
    for path in sorted(p for p in dataset.rglob("*") if p.is_file()):
        relative = path.relative_to(dataset)
        if relative.parts[0] in LEROBOT_IGNORED_DIRS:
            continue
        files.append(relative.as_posix())
    return files


def _bullets(rows: Iterable[tuple[str, Any]]) -> str:
    return "\n".join(f"- **{name}:** {value}" for name, value in rows)


def card_description(provenance: dict[str, Any], repo_id: str) -> str:
    """The markdown that goes in the card's "Dataset Description": how the data was made and its layout."""
    recipe = provenance.get("recipe", {})
    counts = provenance.get("counts", {})
    camera = provenance.get("camera", {})
    crop = provenance.get("workspace_crop", {})
    task = recipe.get("task", {})
    made = _bullets([
        ("ved-data version", provenance.get("ved_data_version", "unknown")),
        ("recipe", f"`{task.get('name', '?')}` (hash `{provenance.get('recipe_hash', '?')}`): {task.get('description', '')}"),
        ("variant", f"`{provenance.get('variant', '?')}` (mask+cer: hand removed and CER added; mask: removed only; cer: CER only; vanilla: neither)"),
        ("CER design", f"`{provenance.get('cer_design', '?')}`"),
        ("observation.state", f"`{provenance.get('state', '?')}`"),
        ("voxel size", f"{provenance.get('voxel_size', '?')} m"),
        ("workspace crop (camera frame, m)", f"min {crop.get('min')} · max {crop.get('max')}"),
        ("camera", f"{camera.get('width')}×{camera.get('height')}, fx {camera.get('fx')}, fy {camera.get('fy')}, cx {camera.get('cx')}, cy {camera.get('cy')}"),
    ])
    numbers = _bullets([
        ("episodes", counts.get("episodes", "?")),
        ("source episodes", counts.get("source_episodes", "?")),
        ("frames", counts.get("frames", "?")),
        ("fps", counts.get("fps", "?")),
        ("points per cloud", counts.get("num_points", "?")),
        ("frames whose cloud was subsampled", counts.get("frames_subsampled", "?")),
    ])
    action_names = ", ".join(provenance.get("action_names", []))
    recipe_json = json.dumps(recipe, indent=2, sort_keys=True)
    return f"""Human RGB-D demonstrations turned into robot-ready data by ved-data with **embodiment
canonicalization**: in each frame's point cloud the human hand and forearm are removed and a canonical
end-effector representation (CER) — a pseudo-gripper point cloud posed at the gripper frame and opened to
the gripper width — is put in their place.

### How it was made

{made}

### Counts

{numbers}

### Layout

- `point_cloud`: {provenance.get('point_cloud_layout', 'flattened (N, 6) xyz + rgb')}
- `action` (10 floats, camera frame): [{action_names}] — gripper origin, first two columns of the rotation, width
- `phase`: 0 approach, 1 grasp, 2 transport, 3 release, 4 retreat · `recovery_eligible`: bool

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("{repo_id}", delta_timestamps={{"action": [i / {counts.get('fps', 10)} for i in range(20)]}})
cloud = ds[0]["point_cloud"].reshape(-1, 6)
```

With ved-data installed, `from ved_data.export.lerobot_reading import install; install()` before
building the dataset makes 20-step action chunks read ~40x faster on lerobot 0.6 (a backport of
lerobot PR #4314 plus zero-copy numeric rows); `lerobot-train` takes
`--dataset.discover_packages_path=ved_data.export.lerobot_plugin` for the same.

<details><summary>Full recipe</summary>

```json
{recipe_json}
```

</details>
"""


def _network_errors() -> tuple[type[BaseException], ...]:
    """The exceptions the hub client raises for connection and HTTP failures (httpx and requests)."""
    import httpx
    import requests
    from huggingface_hub.errors import HfHubHTTPError, OfflineModeIsEnabled

    return (HfHubHTTPError, OfflineModeIsEnabled, httpx.HTTPError, requests.exceptions.RequestException, ConnectionError, TimeoutError)


def _network_failure(repo_id: str, error: BaseException, while_doing: str) -> PushError:
    return PushError(
        f"could not reach the Hugging Face hub while {while_doing} {repo_id} ({type(error).__name__}: {error}); "
        "check your network connection (and HF_ENDPOINT / proxy settings), then re-run the same command"
        + (" with --force, since the repo may now exist" if while_doing == "pushing to" else "")
    )


def push_dataset(
    dataset: Path,
    repo_id: str,
    *,
    private: bool = False,
    tags: Iterable[str] = (),
    license: str = DEFAULT_LICENSE,
    branch: str | None = None,
    force: bool = False,
) -> PushResult:
    """Push the exported dataset at `dataset` to the hub as `repo_id` (a dataset repo).

    Checks, in order and before any upload: the folder is a ved-data export, `repo_id` looks like
    ORG/NAME, a token exists, the repo does not exist yet (unless `force`). Raises `PushError`
    with one message for each failure; the local folder is never written.
    """
    import huggingface_hub

    dataset = Path(dataset).resolve()
    provenance = read_provenance(dataset)
    if not REPO_ID_PATTERN.match(repo_id):
        raise PushError(f"--repo-id must look like ORG/NAME (letters, digits, '-', '_', '.'), got {repo_id!r}")
    if huggingface_hub.get_token() is None:
        raise PushError("no Hugging Face token found: run `hf auth login` (or set HF_TOKEN) and try again; nothing was pushed")
    network_errors = _network_errors()
    api = huggingface_hub.HfApi()
    try:
        exists = api.repo_exists(repo_id, repo_type="dataset")
    except network_errors as error:
        raise _network_failure(repo_id, error, "checking") from error
    if exists and not force:
        raise PushError(
            f"dataset repo {repo_id} already exists on the hub; pass --force to push this dataset over it "
            "(a new commit), or choose another --repo-id; nothing was pushed"
        )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    lerobot_dataset = LeRobotDataset(repo_id, root=dataset)
    # Opened from a local root, the revision is lerobot's codebase-version tag, which a new repo does
    # not have yet: create --branch from the default branch's head instead.
    lerobot_dataset.revision = None
    description = card_description(provenance, repo_id)
    all_tags = list(dict.fromkeys([*VED_DATA_TAGS, *tags]))
    logger.info("pushing %s to %s (%s%s)", dataset, repo_id, "private" if private else "public", f", branch {branch}" if branch else "")
    try:
        lerobot_dataset.push_to_hub(
            branch=branch,
            tags=all_tags,
            license=license,
            private=private,
            dataset_description=description,
        )
    except network_errors as error:
        raise _network_failure(repo_id, error, "pushing to") from error
    except ValueError as error:  # the hub's card validation (e.g. an unknown --license)
        raise PushError(f"the hub refused the dataset card for {repo_id}: {error}") from error
    url = f"https://huggingface.co/datasets/{repo_id}" + (f"/tree/{branch}" if branch else "")
    return PushResult(repo_id, url, branch, private, files_to_upload(dataset), description)
