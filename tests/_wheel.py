"""Build and unpack the project's wheel, for the tests that check what an installation holds.

A wheel is the installed layout: ``cavshield/shield/``, ``cavshield/env/``, ... are real subfolders of
``cavshield/`` there, whereas a source checkout maps the top-level folders onto those names with
``[tool.setuptools.package-dir]``. Tools that read the file tree (grimp for import-linter, mypy) see
the real package only in the unpacked wheel.

The wheel is built from a copy of ``pyproject.toml``, ``README.md`` and the mapped source folders in a
temporary directory, so that setuptools' ``build/`` cache in the checkout can neither leak stale files
into the wheel nor be written by two test workers at once.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the test extra installs tomli, tomllib's origin
    import tomli as tomllib

#: The repository root (the folder holding pyproject.toml).
REPO_ROOT = Path(__file__).resolve().parent.parent

#: The parsed pyproject.toml.
PYPROJECT = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())


def package_dirs() -> dict[str, str]:
    """``{import name: source folder}`` of ``[tool.setuptools.package-dir]``."""
    return dict(PYPROJECT["tool"]["setuptools"]["package-dir"])


def build_wheel(work: Path) -> Path:
    """Build the project's wheel under ``work`` with pip (no dependencies, no build isolation); its path.

    Raises:
        RuntimeError: pip failed; the message holds its output.
    """
    source = work / "source"
    source.mkdir(parents=True)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO_ROOT / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.py[cod]")
    for folder in sorted(set(package_dirs().values())):
        shutil.copytree(REPO_ROOT / folder, source / folder, ignore=ignore)
    out = work / "dist"
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out)]
    done = subprocess.run([*command, str(source)], capture_output=True, text=True, cwd=work)
    wheels = sorted(out.glob("*.whl"))
    if done.returncode != 0 or len(wheels) != 1:
        raise RuntimeError(f"pip wheel failed (exit {done.returncode}):\n{done.stdout}\n{done.stderr}")
    return wheels[0]


def unpack(wheel: Path, dest: Path) -> Path:
    """Extract ``wheel`` into ``dest`` (created); ``dest``."""
    dest.mkdir(parents=True)
    with zipfile.ZipFile(wheel) as archive:
        archive.extractall(dest)
    return dest


def dist_info(unpacked: Path) -> Path:
    """The one ``*.dist-info`` folder of an unpacked wheel."""
    (folder,) = unpacked.glob("*.dist-info")
    return folder
