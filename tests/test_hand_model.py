"""The hand-landmarker bundle: locate, verify, rebuild from the mediapipe 0.10.21 wheel."""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path

import pytest

from ved_data.errors import ModelNotFoundError
from ved_data.perception import hand_model
from ved_data.perception.hand_model import (
    BUNDLE_MEMBERS,
    default_model_path,
    install_hand_model,
    require_hand_model,
    verify_hand_model,
)

LOCAL_WHEEL = Path("/tmp/lr/mp21/mediapipe-0.10.21-cp312-cp312-manylinux_2_28_x86_64.whl")


@pytest.fixture
def bundle() -> Path:
    """The bundle this machine uses (built by the setup step; the same one the landmark tests use)."""
    return require_hand_model()


def test_default_path_honours_env_and_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("VED_DATA_HAND_MODEL", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_model_path() == tmp_path / "xdg" / "ved-data" / "models" / "hand_landmarker.task"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_model_path() == Path.home() / ".cache" / "ved-data" / "models" / "hand_landmarker.task"
    monkeypatch.setenv("VED_DATA_HAND_MODEL", str(tmp_path / "elsewhere.task"))
    assert default_model_path() == tmp_path / "elsewhere.task"


def test_built_bundle_verifies_and_holds_the_two_known_models(bundle):
    assert verify_hand_model(bundle) == bundle
    with zipfile.ZipFile(bundle) as archive:
        assert sorted(archive.namelist()) == sorted(m.bundle_name for m in BUNDLE_MEMBERS)
        for member in BUNDLE_MEMBERS:
            assert hashlib.sha256(archive.read(member.bundle_name)).hexdigest() == member.sha256
            assert archive.getinfo(member.bundle_name).compress_type == zipfile.ZIP_STORED


def test_missing_or_corrupt_bundle_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setenv("VED_DATA_HAND_MODEL", str(tmp_path / "absent.task"))
    with pytest.raises(ModelNotFoundError, match=r"python -m ved_data\.perception\.hand_model install"):
        require_hand_model()
    broken = tmp_path / "broken.task"
    broken.write_bytes(b"not a zip")
    with pytest.raises(ModelNotFoundError, match="not a valid"):
        verify_hand_model(broken)
    tampered = tmp_path / "tampered.task"
    with zipfile.ZipFile(tampered, "w") as archive:
        for member in BUNDLE_MEMBERS:
            archive.writestr(member.bundle_name, b"weights")
    with pytest.raises(ModelNotFoundError, match="sha256"):
        verify_hand_model(tampered)


def test_rebuild_from_local_wheel_is_valid_atomic_and_idempotent(tmp_path, bundle):
    wheel = LOCAL_WHEEL
    if not wheel.is_file():                      # fetch it with pip (registry access is allowed)
        wheel = hand_model.download_source_wheel(tmp_path)
    dest = tmp_path / "models" / "hand_landmarker.task"
    assert install_hand_model(dest, wheel) == dest
    verify_hand_model(dest)
    with zipfile.ZipFile(dest) as built, zipfile.ZipFile(bundle) as reference:
        for member in BUNDLE_MEMBERS:
            assert built.read(member.bundle_name) == reference.read(member.bundle_name)
    assert [p.name for p in dest.parent.iterdir()] == [dest.name]        # no temp file left behind
    stamp = dest.stat().st_mtime_ns
    install_hand_model(dest, wheel=tmp_path / "does-not-exist.whl")      # valid: skipped, wheel unused
    assert dest.stat().st_mtime_ns == stamp
    dest.write_bytes(b"corrupt")                                         # invalid: rebuilt
    install_hand_model(dest, wheel)
    verify_hand_model(dest)


def test_a_wrong_wheel_is_refused_and_leaves_no_file(tmp_path):
    fake = tmp_path / "mediapipe-0.10.21-fake.whl"
    with zipfile.ZipFile(fake, "w") as archive:
        for member in BUNDLE_MEMBERS:
            archive.writestr(member.wheel_path, b"something else")
    dest = tmp_path / "out" / "hand_landmarker.task"
    with pytest.raises(ModelNotFoundError, match="sha256"):
        install_hand_model(dest, fake)
    assert not dest.exists()


def test_cli_verify_and_install(tmp_path, bundle, capsys):
    assert hand_model.main(["verify", "--path", str(bundle)]) == 0
    assert "OK" in capsys.readouterr().out
    assert hand_model.main(["verify", "--path", str(tmp_path / "none.task")]) == 1
    assert "install" in capsys.readouterr().err
    if LOCAL_WHEEL.is_file():
        dest = tmp_path / "cli.task"
        assert hand_model.main(["install", "--dest", str(dest), "--wheel", str(LOCAL_WHEEL)]) == 0
        verify_hand_model(dest)
