"""The wheel holds exactly the project: one import name, every source module, numpy as its only requirement.

The wheel is built once per session from the checkout (fixture ``unpacked_wheel``, ``tests/conftest.py``).
A subpackage folder missing from ``[tool.setuptools] packages`` is left out of the wheel silently by
setuptools; :func:`test_every_source_module_is_in_the_wheel` is what catches it.
"""

from __future__ import annotations

import configparser
import email
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import cavshield
from tests._wheel import PYPROJECT, REPO_ROOT, dist_info, package_dirs

#: Import names of the requirements outside the shield's own (numpy): none may load with cavshield.shield.
HEAVY_IMPORTS = ("torch", "z3", "cvc5", "casadi", "osqp", "cvxpy", "numba", "gymnasium", "pettingzoo")


def _python(code: str, unpacked: Path) -> subprocess.CompletedProcess:
    """Run ``code`` with the unpacked wheel as the only PYTHONPATH entry and as the working directory."""
    env = {**os.environ, "PYTHONPATH": str(unpacked)}
    return subprocess.run([sys.executable, "-c", code], cwd=unpacked, env=env, capture_output=True, text=True)


def _requirement_name(requirement: str) -> str:
    """The normalised distribution name at the head of a PEP 508 requirement (``"numpy>=1.26"`` -> numpy)."""
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    assert match, requirement
    return re.sub(r"[-_.]+", "-", match.group(1)).lower()


def test_the_only_import_name_is_cavshield(unpacked_wheel):
    """Top level of the wheel (and of its RECORD): ``cavshield/`` and the ``.dist-info`` folder, nothing else."""
    info = dist_info(unpacked_wheel)
    assert {p.name for p in unpacked_wheel.iterdir()} == {"cavshield", info.name}
    record = (info / "RECORD").read_text().splitlines()
    assert {line.split("/", 1)[0] for line in record if line} == {"cavshield", info.name}
    assert (info / "top_level.txt").read_text().split() == ["cavshield"]


def test_package_dir_maps_every_part():
    """``package-dir`` maps ``cavshield`` and each of :data:`cavshield.PARTS` onto its top-level folder."""
    expected = {"cavshield": "cavshield"} | {part: part.split(".", 1)[1] for part in cavshield.PARTS}
    assert package_dirs() == expected


def test_every_source_module_is_in_the_wheel(unpacked_wheel):
    """The ``.py`` files of the wheel's ``cavshield/`` are exactly those of the mapped source folders."""
    expected = set()
    for name, folder in package_dirs().items():
        target = Path(*name.split("."))
        for path in (REPO_ROOT / folder).rglob("*.py"):
            if "__pycache__" not in path.parts:
                expected.add((target / path.relative_to(REPO_ROOT / folder)).as_posix())
    in_wheel = {p.relative_to(unpacked_wheel).as_posix() for p in (unpacked_wheel / "cavshield").rglob("*.py")}
    assert not expected - in_wheel, (
        f"missing from the wheel ([tool.setuptools] packages?): {sorted(expected - in_wheel)}"
    )
    assert not in_wheel - expected, f"in the wheel but not in the source: {sorted(in_wheel - expected)}"


def test_shield_config_presets_are_in_the_wheel(unpacked_wheel):
    """Every preset of ``cavshield.shield.config.PRESETS`` is in the wheel, byte-identical to the source file."""
    from cavshield.shield.config import PRESETS

    for name in PRESETS:
        source = REPO_ROOT / "shield" / "presets" / f"{name}.toml"
        packaged = unpacked_wheel / "cavshield" / "shield" / "presets" / f"{name}.toml"
        assert packaged.is_file(), f"preset {name!r} missing from the wheel ([tool.setuptools.package-data]?)"
        assert packaged.read_bytes() == source.read_bytes()


def test_metadata_requires_numpy_alone_and_names_every_extra(unpacked_wheel):
    """Unconditional ``Requires-Dist``: numpy only; ``Provides-Extra``: every extra of pyproject.toml, and every
    self-reference ``cavshield[a,b]`` inside an extra names extras that exist."""
    metadata = email.message_from_string((dist_info(unpacked_wheel) / "METADATA").read_text())
    requires = metadata.get_all("Requires-Dist") or []
    unconditional = [r for r in requires if not re.search(r";.*\bextra\s*==", r)]
    assert sorted(_requirement_name(r) for r in unconditional) == ["numpy"], unconditional
    extras = set(PYPROJECT["project"]["optional-dependencies"])
    assert set(metadata.get_all("Provides-Extra") or []) == extras
    for extra, requirements in PYPROJECT["project"]["optional-dependencies"].items():
        for requirement in requirements:
            named = re.fullmatch(r"cavshield\[([^\]]+)\]", requirement.strip())
            if named:
                missing = {e.strip() for e in named.group(1).split(",")} - extras
                assert not missing, f"extra {extra!r} names unknown extras {sorted(missing)}"


def _shield_imports(root: Path, walk: bool) -> dict:
    """Import ``cavshield.shield`` (``walk``: and every module under it) from ``root`` alone in a fresh
    interpreter; ``{"file": its __init__, "tops": top-level names of the modules it loaded, "third_party": those
    outside the standard library}``. The modules loaded at start-up (site-packages' .pth files) do not count."""
    code = f"""
import importlib, json, pkgutil, sys
before = set(sys.modules)
import cavshield.shield
if {walk}:
    for info in pkgutil.walk_packages(cavshield.shield.__path__, "cavshield.shield."):
        importlib.import_module(info.name)
tops = sorted({{name.split(".")[0] for name in set(sys.modules) - before}})
print(json.dumps({{"file": cavshield.shield.__file__, "tops": tops,
                  "third_party": [t for t in tops if t not in sys.stdlib_module_names and not t.startswith("_")]}}))
"""
    done = _python(code, root)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.splitlines()[-1])
    assert Path(result["file"]).is_relative_to(root), result["file"]
    print("modules loaded by cavshield.shield:", result["tops"])
    return result


@pytest.mark.parametrize("walk", [False, True], ids=["package", "every-module"])
def test_the_shield_imports_numpy_alone(unpacked_wheel, walk):
    """``import cavshield.shield`` (and, walked, every one of its modules) from the wheel alone loads none of
    :data:`HEAVY_IMPORTS` and no third-party module but numpy."""
    result = _shield_imports(unpacked_wheel, walk)
    heavy = sorted(set(result["tops"]) & set(HEAVY_IMPORTS))
    assert not heavy, f"cavshield.shield loads {heavy}"
    assert set(result["third_party"]) <= {"cavshield", "numpy"}, result["third_party"]


def test_a_planted_heavy_import_is_seen(unpacked_wheel, tmp_path):
    """The check above can fail: a copy of the wheel whose shield imports numba is reported as loading it."""
    shutil.copytree(unpacked_wheel / "cavshield", tmp_path / "cavshield")
    with open(tmp_path / "cavshield" / "shield" / "__init__.py", "a") as init:
        init.write("\nimport numba  # planted\n")
    result = _shield_imports(tmp_path, walk=False)
    assert "numba" in result["tops"] and "numba" in result["third_party"]


def test_console_script_target_resolves(unpacked_wheel):
    """``[console_scripts] cavshield = cavshield.cli:main`` imports from the wheel and is callable; ``--help``
    exits 0 and lists every sub-command."""
    entry_points = configparser.ConfigParser()
    entry_points.read(dist_info(unpacked_wheel) / "entry_points.txt")
    target = entry_points["console_scripts"]["cavshield"]
    assert target == "cavshield.cli:main"
    module, attr = target.split(":")
    code = f"""
import importlib, sys
target = getattr(importlib.import_module({module!r}), {attr!r})
assert callable(target), target
print(sys.modules[{module!r}].__file__)
try:
    target(["--help"])
except SystemExit as stop:
    sys.exit(stop.code)
"""
    done = _python(code, unpacked_wheel)
    assert done.returncode == 0, done.stderr
    assert Path(done.stdout.splitlines()[0]).is_relative_to(unpacked_wheel)
    for command in ("simulate", "train", "evaluate", "verify", "perception"):
        assert command in done.stdout
