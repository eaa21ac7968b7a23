"""Every docstring example of every part runs and prints what it shows.

The modules are found, not listed: each part of :data:`cavshield.PARTS` is walked with
:func:`pkgutil.walk_packages` (``__main__`` modules, which run a command on import, are skipped), and each
module whose source holds a ``>>>`` prompt is one test case. The case imports the module, collects its
examples with :class:`doctest.DocTestFinder` and runs them with :class:`doctest.DocTestRunner` under
``NORMALIZE_WHITESPACE | ELLIPSIS``. A module with a ``>>>`` that doctest does not collect (an example in a
comment or in a string that is not a docstring) fails as well: its example would otherwise never run.
"""

from __future__ import annotations

import doctest
import importlib
import importlib.util
import io
import pkgutil
import types

import pytest

import cavshield

OPTIONS = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS


def part_modules() -> list[str]:
    """Every module and package of every part, ``__main__`` modules excepted, in walk order."""
    names = []
    for part in cavshield.PARTS:
        package = importlib.import_module(part)
        names.append(part)
        for info in pkgutil.walk_packages(package.__path__, f"{part}."):
            if info.name.rsplit(".", 1)[-1] != "__main__":
                names.append(info.name)
    return names


def _has_prompt(name: str) -> bool:
    """Whether the source of module ``name`` contains a ``>>>`` prompt (read from the file, not imported)."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return False
    with open(spec.origin, encoding="utf-8") as source:
        return ">>>" in source.read()


MODULES = [name for name in part_modules() if _has_prompt(name)]


def test_every_part_is_walked():
    """The walk reaches each part and the nested subpackages (env's vehicles/, sensing/, ...)."""
    names = part_modules()
    for part in cavshield.PARTS:
        assert part in names
    for nested in ("cavshield.env.vehicles.idm", "cavshield.env.safety.collision", "cavshield.env.scenarios"):
        assert nested in names
    assert not [n for n in names if n.endswith(".__main__")]
    assert "cavshield.planner.speed_gain" in MODULES


def run_doctests(module: types.ModuleType) -> tuple[int, int, int, str]:
    """Run every docstring example of ``module``; ``(examples found, attempted, failed, runner report)``."""
    tests = [t for t in doctest.DocTestFinder().find(module, module.__name__) if t.examples]
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    report = io.StringIO()
    for test in tests:
        runner.run(test, out=report.write)
    result = runner.summarize(verbose=False)
    return sum(len(t.examples) for t in tests), result.attempted, result.failed, report.getvalue()


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name):
    """The module's docstring examples all reproduce their printed output."""
    examples, attempted, failed, report = run_doctests(importlib.import_module(name))
    assert examples > 0, f"{name} has '>>>' in its source, but doctest collects no example from it"
    assert attempted == examples
    assert failed == 0, report


def test_a_wrong_example_fails():
    """The runner reports a docstring example whose output differs (and accepts ``...`` and spacing)."""
    planted = types.ModuleType("planted_doctest")
    source = (
        "def half(x):\n"
        '    """\n'
        "    >>> half(3)\n"
        "    1.5\n"
        "    >>> list(range(half(40)))\n"
        "    [0,  1, ..., 19]\n"
        "    >>> half(5)\n"
        "    2\n"
        '    """\n'
        "    return x / 2 if x % 2 else x // 2\n"
    )
    exec(compile(source, "planted_doctest.py", "exec"), planted.__dict__)
    examples, attempted, failed, report = run_doctests(planted)
    assert (examples, attempted, failed) == (3, 3, 1), report
    assert "half(5)" in report and "Expected:\n    2\nGot:\n    2.5" in report
