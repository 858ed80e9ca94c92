"""The lock: what the README's install put in this environment is exactly uv.lock, and a
pyproject.toml that no longer matches its lock fails CI's check in one line naming the fix."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UV = Path(sys.executable).with_name("uv")
LOCK_FILES = (
    "pyproject.toml",
    "uv.lock",
    "README.md",
    "scripts/lock.sh",
    "deploy/requirements.txt",
)


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _locked_versions() -> dict[str, set[str]]:
    """Name -> its versions in the lock: one, or one per Python range where the newest
    release needs a newer Python than 3.11 (numpy 2.5, say)."""
    with (ROOT / "uv.lock").open("rb") as f:
        lock = tomllib.load(f)
    out: dict[str, set[str]] = {}
    for package in lock["package"]:
        out.setdefault(_canonical(package["name"]), set()).add(package["version"])
    return out


def test_every_installed_package_that_the_lock_names_has_a_locked_version() -> None:
    locked = _locked_versions()
    installed = {_canonical(d.metadata["Name"]): d.version for d in metadata.distributions()}
    wrong = {
        name: (version, sorted(locked[name]))
        for name, version in installed.items()
        if name in locked and version not in locked[name]
    }
    assert not wrong, f"installed (version, locked versions): {wrong}"
    # the runtime and dev packages of this platform are all there (uv.lock also holds the
    # packages of other platforms and Pythons, which are not installed here)
    for name in ("numpy", "eclipse-zenoh", "mypy", "ruff", "pytest-xdist", "uv"):
        assert installed.get(name) in locked[name], name


def test_uv_finds_this_environment_in_sync_with_the_lock() -> None:
    """The exact check, markers and all: nothing to add, remove or change."""
    done = subprocess.run(
        [UV, "sync", "--locked", "--extra", "dev", "--check", "--offline"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr


def test_the_pinned_uv_is_the_same_everywhere() -> None:
    """README's first command and .ci/run install uv by version before the lock exists for
    them; that version is the lock's and the one [tool.uv] requires."""
    with (ROOT / "pyproject.toml").open("rb") as f:
        required = tomllib.load(f)["tool"]["uv"]["required-version"]
    (version,) = _locked_versions()["uv"]
    assert required == f"=={version}"
    for path in ("README.md", ".ci/run"):
        pins = set(re.findall(r"uv==([0-9][0-9.]*)", (ROOT / path).read_text()))
        assert pins == {version}, path


def _copy_project(tmp_path: Path) -> Path:
    for name in LOCK_FILES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, tmp_path / name)
    return tmp_path


def _check(project: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "scripts/lock.sh", "--check"],
        cwd=project,
        capture_output=True,
        text=True,
        env={"UV": str(UV), "UV_OFFLINE": "1", "PATH": "/usr/bin:/bin"},
        timeout=120,
    )


def test_the_lock_matches_pyproject(tmp_path: Path) -> None:
    done = _check(_copy_project(tmp_path))
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize(
    ("edit", "names"),
    [
        (lambda s: s.replace('"numpy>=1.26"', '"numpy>=1.27"'), "uv.lock"),
        (lambda s: s.replace('"tomli-w>=1.0",', '"tomli-w>=1.0", "six>=1.16",'), "uv.lock"),
    ],
    ids=["a-range-changed", "a-dependency-added"],
)
def test_a_pyproject_change_without_its_lock_fails_in_one_line(
    tmp_path: Path, edit: Callable[[str], str], names: str
) -> None:
    project = _copy_project(tmp_path)
    pyproject = project / "pyproject.toml"
    changed = edit(pyproject.read_text())
    assert changed != pyproject.read_text()
    pyproject.write_text(changed)
    done = _check(project)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert names in lines[0] and "run scripts/lock.sh" in lines[0]


def test_a_stale_runtime_export_fails_in_one_line(tmp_path: Path) -> None:
    project = _copy_project(tmp_path)
    requirements = project / "deploy/requirements.txt"
    requirements.write_text(requirements.read_text().replace("numpy==", "numpy==0.", 1))
    done = _check(project)
    assert done.returncode == 1
    assert done.stderr.strip() == (
        "deploy/requirements.txt does not match uv.lock: run scripts/lock.sh and commit it"
    )
