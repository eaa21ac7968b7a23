"""Static checks of the tree, run as tests so that the README's one test command runs them in CI.

* ``ruff check`` and ``ruff format --check`` over the checkout (config: ``[tool.ruff]``);
* ``lint-imports`` (``[tool.importlinter]``: the layering of the parts, the shield's forbidden imports) and
  ``mypy -p cavshield.shield`` (``[tool.mypy]``), both on the unpacked wheel: in a source checkout the parts
  are top-level folders mapped by ``package-dir``, which grimp and mypy cannot follow, while the wheel holds
  the real ``cavshield/`` tree;
* ``deptry`` (``[tool.deptry]``): every declared dependency is imported somewhere, every import is declared.

Each check is paired with a planted defect that it must report, so that none of them passes vacuously
(a wrong working directory, a config that is not read, a package that is not found). On failure the
tool's own output is the assertion message.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests._wheel import REPO_ROOT

PYPROJECT = REPO_ROOT / "pyproject.toml"


def _tool(name: str) -> str:
    """The executable ``name`` of the running interpreter's environment (else the first on PATH)."""
    local = Path(sys.executable).parent / name
    found = str(local) if local.is_file() else shutil.which(name)
    assert found, f"{name} is not installed (pip install -e '.[test]')"
    return found


def _run(command: list[str], cwd: Path, pythonpath: Path | None = None) -> tuple[int, str]:
    """Run ``command`` in ``cwd``; ``(exit status, stdout + stderr)``. ``pythonpath``: the only PYTHONPATH entry."""
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    output = f"$ {' '.join(command)}  (in {cwd})\n{done.stdout}{done.stderr}"
    print(output)
    return done.returncode, output


# ---------------------------------------------------------------------------------------------- ruff


def test_ruff_check():
    """``ruff check .`` reports nothing."""
    status, output = _run([_tool("ruff"), "check", "--no-cache", "."], REPO_ROOT)
    assert status == 0, output


def test_ruff_format():
    """``ruff format --check .``: every file is formatted."""
    status, output = _run([_tool("ruff"), "format", "--check", "--no-cache", "."], REPO_ROOT)
    assert status == 0, output


def test_ruff_reports_planted_defects(tmp_path):
    """With the project's config, an unused import fails ``ruff check`` and a mis-formatted line fails
    ``ruff format --check``."""
    planted = tmp_path / "planted.py"
    planted.write_text('"""Planted."""\n\nimport os\n\nx = {  "a":1 }\n')
    config = ["--config", str(PYPROJECT), "--no-cache"]
    status, output = _run([_tool("ruff"), "check", *config, str(planted)], tmp_path)
    assert status != 0 and "F401" in output, output
    status, output = _run([_tool("ruff"), "format", "--check", *config, str(planted)], tmp_path)
    assert status != 0 and "planted.py" in output, output


# -------------------------------------------------------------------------------------- import-linter


def _lint_imports(root: Path) -> tuple[int, str]:
    """``lint-imports`` with the project's contracts on the ``cavshield/`` tree under ``root``."""
    return _run([_tool("lint-imports"), "--config", str(PYPROJECT), "--no-cache"], root, pythonpath=root)


def test_import_contracts(unpacked_wheel):
    """Every ``[tool.importlinter]`` contract is kept by the installed tree."""
    status, output = _lint_imports(unpacked_wheel)
    assert status == 0, output
    assert "0 broken" in output, output


@pytest.mark.parametrize(
    ("module", "planted", "contract"),
    [
        ("params.py", "import cavshield.planner", "Each part imports only the layers below it"),
        ("reachability.py", "import torch", "The shield library stays free of learning and solver stacks"),
        ("priority.py", "from cavshield.verify import config", "Each part imports only the layers below it"),
    ],
    ids=["shield-imports-planner", "shield-imports-torch", "shield-imports-verify"],
)
def test_import_contracts_report_a_planted_violation(unpacked_wheel, tmp_path, module, planted, contract):
    """A copy of the wheel whose shield module imports a higher layer (or torch) breaks the named contract."""
    shutil.copytree(unpacked_wheel / "cavshield", tmp_path / "cavshield")
    with open(tmp_path / "cavshield" / "shield" / module, "a") as source:
        source.write(f"\n{planted}  # planted\n")
    status, output = _lint_imports(tmp_path)
    assert status != 0, output
    assert f"{contract} BROKEN" in output, output


# ----------------------------------------------------------------------------------------------- mypy


def _mypy(root: Path) -> tuple[int, str]:
    """``mypy -p cavshield.shield`` with the project's config on the tree under ``root`` (cache: the repo's
    ``.mypy_cache``, so that the numpy stubs are analysed once, not per session)."""
    command = [_tool("mypy"), "--config-file", str(PYPROJECT), "--cache-dir", str(REPO_ROOT / ".mypy_cache")]
    return _run([*command, "-p", "cavshield.shield"], root, pythonpath=root)


def test_mypy_shield(unpacked_wheel):
    """The shield library type-checks."""
    status, output = _mypy(unpacked_wheel)
    assert status == 0, output


def test_mypy_reports_a_planted_type_error(unpacked_wheel, tmp_path):
    """A copy of the wheel's shield (cut to ``actions.py``, which imports numpy alone, to keep it quick) with a
    str assigned to an int fails, naming that module."""
    for name in ("__init__.py", "shield/__init__.py", "shield/actions.py"):
        (tmp_path / "cavshield" / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(unpacked_wheel / "cavshield" / name, tmp_path / "cavshield" / name)
    with open(tmp_path / "cavshield" / "shield" / "actions.py", "a") as source:
        source.write('\n_PLANTED: int = "not an int"  # planted\n')
    status, output = _mypy(tmp_path)
    assert status != 0, output
    assert "cavshield/shield/actions.py" in output and "[assignment]" in output, output


# --------------------------------------------------------------------------------------------- deptry


def test_dependencies_declared_and_used():
    """``deptry .``: no import of an undeclared module, no declared dependency left unused."""
    status, output = _run([_tool("deptry"), ".", "--no-ansi"], REPO_ROOT)
    assert status == 0, output


def test_deptry_reports_planted_dependency_errors(tmp_path):
    """With numpy dropped from the dependencies and an unused ``six`` declared in its place, deptry fails on both."""
    text = PYPROJECT.read_text()
    assert text.count('"numpy>=1.26",') == 1
    (tmp_path / "pyproject.toml").write_text(text.replace('"numpy>=1.26",', '"six>=1.0",'))
    status, output = _run([_tool("deptry"), ".", "--no-ansi", "--config", str(tmp_path / "pyproject.toml")], REPO_ROOT)
    assert status != 0, output
    assert "'numpy' imported but" in output and "DEP002 'six'" in output, output
