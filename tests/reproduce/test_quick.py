"""``cavshield reproduce --quick`` end to end on a local 2-CPU Ray cluster: the report's structure, the safety
invariants, the resume, and that the invariants can fail."""

import json
import time

import pytest

from cavshield.cli import main
from cavshield.reproduce.executor import GridRun
from cavshield.reproduce.grids import PRESETS, build_artefacts
from cavshield.reproduce.report import invariants

#: Headings every report has, one per artefact.
HEADINGS = (
    "## Safety invariants",
    "## Average velocity and comfort vs CAV ratio",
    "## Traffic flow and comfort vs density",
    "## Unsafe actions executed vs density",
    "## Minimum headway",
    "## Episode reward during training",
    "## Obstacle at corner",
    "## Learning what the rules cannot",
    "## Shared vision",
    "## Failed cells",
)


def check_report(out):
    """Assert the structure of a quick report in ``out``; its text."""
    text = (out / "REPORT.md").read_text()
    for heading in HEADINGS:
        assert heading in text, heading
    for name in ("ratio", "density", "unsafe", "headway", "reward"):
        assert (out / f"{name}.png").stat().st_size > 1000, name
        assert (out / "data" / f"{name}.csv").read_text().count("\n") >= 2, name
        assert json.loads((out / "data" / f"{name}.json").read_text()), name
    assert "git revision: `" in text and "[FAIL]" not in text and text.count("[PASS]") == 3
    assert "60.06" in text and "66.15" in text  # the paper's ratio table beside ours
    assert "skipped in --quick" in text  # the perception bench is not run in quick
    assert "| criterion | world | measured |" in text and "obstacle-corner, sharing on" in text
    assert "| sharing |" in text and "not available: scenario obstacle-corner" not in text
    config = json.loads((out / "config.json").read_text())
    assert config["preset"]["name"] == "quick" and len(config["artefacts"]["ratio"]["cells"]) == 7
    ratio = json.loads((out / "data" / "ratio.json").read_text())
    assert [round(r["cav_ratio"] * 30) for r in ratio] == [0, 5, 10, 15, 20, 25, 30]
    return text


@pytest.mark.slow
def test_quick_preset_end_to_end(tmp_path, local_ray, capsys):
    """The quick preset writes the whole report with every invariant holding, exit 0; a second run reads
    every cell from the cache."""
    out = tmp_path / "quick"
    started = time.perf_counter()
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    print(f"quick preset: {time.perf_counter() - started:.1f} s")  # shown with -s; CI keeps it well under 5 min
    check_report(out)
    assert "52 computed" in capsys.readouterr().out
    assert main(["reproduce", "--quick", "--out", str(out), "--no-progress"]) == 0
    assert "(0 computed, 0 failed)" in capsys.readouterr().out


def test_invariants_fail_on_an_unsafe_shielded_run():
    """A shielded evaluation that executed an unsafe action, or a failed cell, makes the invariants fail."""
    artefacts = build_artefacts(PRESETS["quick"])
    density = next(a for a in artefacts if a.name == "density")
    from cavshield.reproduce.cells import cell_hash

    entry = next(e for e in density.entries if e.coords["policy"] == "idm-gap")
    result = {"shielded": True, "unsafe_actions": 1, "cav_at_fault_collisions": 1}
    grid = GridRun({cell_hash(entry.cell): {"status": "ok", "result": result}}, [], 0.0)
    checks = {name: ok for name, ok, _ in invariants(artefacts, grid)}
    assert checks == {
        "shielded runs execute no unsafe action": False,
        "no collision with a CAV at fault in shielded runs": False,
        "every cell ran": True,
    }
    grid.records["x"] = {"status": "failed", "label": "x", "hash": "x", "error": "boom"}
    assert not dict((n, ok) for n, ok, _ in invariants(artefacts, grid))["every cell ran"]
