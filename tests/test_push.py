"""`ved-data push`: what would go to the hub, the card, and one clear error per failure.

The hub is unreachable here, so only the hub client's boundary is replaced by a recorder:
`huggingface_hub.get_token`, the `huggingface_hub.HfApi` methods lerobot's `push_to_hub` calls
(`repo_exists`, `create_repo`, `create_branch`, `upload_folder`, `upload_large_folder`,
`upload_file`, `create_tag`, `delete_tag`), the module-level `upload_file` that
`huggingface_hub.DatasetCard.push_to_hub` uses for README.md, and the card's online
`RepoCard.validate` (a POST to the hub). Everything above that boundary is real: lerobot's
`LeRobotDataset.push_to_hub`, its card template, and ved-data's checks, on the dataset the
session's example build exported.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import httpx
import pytest
import requests
import torch

from conftest import tree_fingerprint
from ved_data.errors import VedError
from ved_data.push import push_dataset

torch.set_num_threads(1)

REPO_ID = "someone/pour-balls-canonical"  # on purpose not the repo id the dataset was exported with


class FakeHub:
    """Records every call the hub client would make; `fail` maps a method name to an exception."""

    def __init__(self, exists: bool = False):
        self.exists = exists
        self.calls: list[tuple[str, dict[str, Any]]] = []
        self.uploaded: dict[str, list[str]] = {}
        self.readme: str | None = None
        self.fail: dict[str, BaseException] = {}

    def _record(self, name: str, kwargs: dict[str, Any]) -> None:
        self.calls.append((name, kwargs))
        if name in self.fail:
            raise self.fail[name]

    def names(self) -> list[str]:
        return [name for name, _ in self.calls]

    def call(self, name: str) -> dict[str, Any]:
        return next(kwargs for n, kwargs in self.calls if n == name)

    def install(self, monkeypatch: pytest.MonkeyPatch, token: str | None = "hf_test") -> None:
        import huggingface_hub
        import huggingface_hub.repocard
        from huggingface_hub.utils import filter_repo_objects

        hub = self

        def repo_exists(self, repo_id, *, repo_type=None, **kwargs):
            hub._record("repo_exists", {"repo_id": repo_id, "repo_type": repo_type})
            return hub.exists

        def create_repo(self, repo_id, **kwargs):
            hub._record("create_repo", {"repo_id": repo_id, **kwargs})

        def create_branch(self, repo_id, **kwargs):
            hub._record("create_branch", {"repo_id": repo_id, **kwargs})

        def upload_folder(self, **kwargs):
            hub._record("upload_folder", kwargs)
            root = Path(kwargs["folder_path"])
            files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
            hub.uploaded[kwargs["repo_id"]] = list(filter_repo_objects(files, allow_patterns=kwargs.get("allow_patterns"), ignore_patterns=kwargs.get("ignore_patterns")))

        def upload_file(self=None, **kwargs):
            hub._record("upload_file", {k: v for k, v in kwargs.items() if k != "path_or_fileobj"})
            if kwargs.get("path_in_repo") == "README.md":
                hub.readme = Path(kwargs["path_or_fileobj"]).read_text()

        def create_tag(self, repo_id, *, tag, **kwargs):
            hub._record("create_tag", {"repo_id": repo_id, "tag": tag, **kwargs})

        def delete_tag(self, repo_id, *, tag, **kwargs):
            hub._record("delete_tag", {"repo_id": repo_id, "tag": tag, **kwargs})

        monkeypatch.setattr(huggingface_hub, "get_token", lambda: token)
        for name, fn in [("repo_exists", repo_exists), ("create_repo", create_repo), ("create_branch", create_branch),
                         ("upload_folder", upload_folder), ("upload_large_folder", upload_folder),
                         ("upload_file", upload_file), ("create_tag", create_tag), ("delete_tag", delete_tag)]:
            monkeypatch.setattr(huggingface_hub.HfApi, name, fn)
        monkeypatch.setattr(huggingface_hub.repocard, "upload_file", lambda **kwargs: upload_file(**kwargs))
        monkeypatch.setattr(huggingface_hub.repocard.RepoCard, "validate", lambda self, repo_type=None: None)


@pytest.fixture()
def dataset(example_build: dict, tmp_path: Path) -> Path:
    """A copy of the example's exported dataset (the session's copy stays untouched for other tests)."""
    copy = tmp_path / "dataset"
    shutil.copytree(example_build["result"].dataset_path, copy)
    return copy


def test_push_uploads_the_dataset_folder_with_a_card_saying_how_it_was_made(dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    hub = FakeHub()
    hub.install(monkeypatch)
    before = tree_fingerprint(dataset)
    result = push_dataset(dataset, REPO_ID, private=True, tags=["pouring", "demo"], license="mit", branch="canonical-v1")
    assert tree_fingerprint(dataset) == before, "pushing writes nothing locally"

    assert {kwargs["repo_id"] for _, kwargs in hub.calls} == {REPO_ID}
    assert hub.call("repo_exists")["repo_type"] == "dataset"
    create = hub.call("create_repo")
    assert create["private"] is True and create["repo_type"] == "dataset"
    assert hub.call("create_branch")["branch"] == "canonical-v1"
    upload = hub.call("upload_folder")
    assert Path(upload["folder_path"]) == dataset.resolve() and upload["revision"] == "canonical-v1"
    uploaded = set(hub.uploaded[REPO_ID])
    local = {p.relative_to(dataset).as_posix() for p in dataset.rglob("*") if p.is_file()}
    assert uploaded == local == set(result.files)
    assert {"meta/info.json", "meta/ved_data.json", "meta/stats.json"} <= uploaded
    assert any(f.startswith("data/") and f.endswith(".parquet") for f in uploaded)
    assert any(f.startswith("videos/") and f.endswith(".mp4") for f in uploaded)
    assert hub.call("upload_file")["revision"] == "canonical-v1"
    assert hub.call("create_tag")["revision"] == "canonical-v1"

    provenance = json.loads((dataset / "meta" / "ved_data.json").read_text())
    card = hub.readme
    assert card is not None
    front_matter = card.split("---")[1]
    assert "license: mit" in front_matter
    for tag in ("LeRobot", "ved-data", "pouring", "demo"):
        assert f"- {tag}" in front_matter
    counts = provenance["counts"]
    for fact in (
        f"**ved-data version:** {provenance['ved_data_version']}",
        f"hash `{provenance['recipe_hash']}`",
        f"**variant:** `{provenance['variant']}`",
        f"**CER design:** `{provenance['cer_design']}`",
        f"**episodes:** {counts['episodes']}",
        f"**frames:** {counts['frames']}",
        f"**fps:** {counts['fps']}",
        f'LeRobotDataset("{REPO_ID}"',
    ):
        assert fact in card, fact
    assert '"total_frames"' in card, "lerobot's own meta/info.json section is kept"


def _http_error() -> Exception:
    from huggingface_hub.errors import HfHubHTTPError

    request = httpx.Request("POST", "https://huggingface.co/api/datasets/x/commit/main")
    return HfHubHTTPError("503 Server Error: Service Unavailable", response=httpx.Response(503, request=request))


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        (lambda hub: None, "no Hugging Face token found"),
        (lambda hub: hub.fail.update(repo_exists=requests.ConnectionError("Connection refused")), "could not reach the Hugging Face hub while checking"),
        (lambda hub: hub.fail.update(upload_folder=_http_error()), "could not reach the Hugging Face hub while pushing to"),
        (lambda hub: setattr(hub, "exists", True), "already exists on the hub; pass --force"),
    ],
    ids=["no-token", "connection-error", "http-error-during-upload", "exists-without-force"],
)
def test_each_failure_is_one_clear_error_and_changes_nothing_locally(dataset: Path, monkeypatch: pytest.MonkeyPatch, setup, message: str) -> None:
    hub = FakeHub()
    no_token = message.startswith("no Hugging Face token")
    hub.install(monkeypatch, token=None if no_token else "hf_test")
    setup(hub)
    before = tree_fingerprint(dataset)
    with pytest.raises(VedError, match=message) as raised:
        push_dataset(dataset, REPO_ID)
    assert "\n" not in str(raised.value)
    assert tree_fingerprint(dataset) == before
    if no_token:
        assert hub.calls == [], "nothing is asked of the hub without a token"
    if "already exists" in message or "checking" in message:
        assert hub.names() == ["repo_exists"], "nothing is created or uploaded"


def test_force_pushes_over_an_existing_repo_and_bad_input_is_refused_early(dataset: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    hub = FakeHub(exists=True)
    hub.install(monkeypatch)
    result = push_dataset(dataset, REPO_ID, force=True)
    assert result.branch is None and "upload_folder" in hub.names()
    assert hub.call("create_repo")["exist_ok"] is True
    calls = len(hub.calls)
    with pytest.raises(VedError, match="must look like ORG/NAME"):
        push_dataset(dataset, "no-slash")
    empty = tmp_path / "not-a-dataset"
    empty.mkdir()
    with pytest.raises(VedError, match="not a LeRobot dataset"):
        push_dataset(empty, REPO_ID)
    assert len(hub.calls) == calls
