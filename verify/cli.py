"""`cavshield verify`: run the verification parts for one shield configuration and report.

    cavshield verify [--config FILE] [--proofs] [--grid] [--properties [N]] [--falsify [N]] [--cut-in [N]]
                     [--sensitivity [N]] [--delay-campaign [STEPS]] [--combined-campaign [STEPS]] [--budget]
                     [--trust-unsigned] [--json PATH] [--workers K] [--quick] [--replay FILE]

No part flag runs every part. Exit status: 0 if every selected part passes, 1 if any finds a violation
(or cannot run), 2 for bad input (e.g. a configuration key that does not exist). Every violating part
saves its worst counterexample as JSON (``--counterexample-dir``), which ``--replay FILE`` re-runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

#: Default sizes of the campaigns (full run / --quick).
DEFAULT_PROPERTIES = 500
QUICK_PROPERTIES = 60
DEFAULT_FALSIFY = 384
QUICK_FALSIFY = 48
DEFAULT_CUT_IN = 128
QUICK_CUT_IN = 8
#: Episodes per cell and column of ``--sensitivity`` (16 episodes = 57,600 vehicle-steps).
DEFAULT_SENSITIVITY = 16
QUICK_SENSITIVITY = 2
#: Vehicle-steps of ``--delay-campaign`` (the acceptance run of the actuation-delay issue).
DEFAULT_DELAY_CAMPAIGN = 10_000_000
QUICK_DELAY_CAMPAIGN = 20_000
#: Vehicle-steps of ``--combined-campaign`` (the acceptance run of the robustness issue: every model error at once).
DEFAULT_COMBINED_CAMPAIGN = 10_000_000
QUICK_COMBINED_CAMPAIGN = 20_000

PARTS = ("proofs", "grid", "visibility", "properties", "falsify", "cut-in")

#: What a campaign flag given without N holds (its default size); any number given is checked (>= 1).
_DEFAULT_SIZE = "default"

#: Default process count: the two cores the defaults are sized for (fewer if the machine has fewer).
DEFAULT_WORKERS = max(1, min(2, os.cpu_count() or 1))


def register(subparsers: Any) -> None:
    """Add the ``verify`` sub-command."""
    parser = subparsers.add_parser(
        "verify",
        help="verify a shield configuration: proofs, grid check, property and falsification campaigns",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", metavar="FILE", help="shield configuration (.json or .toml); default: the shield's defaults"
    )
    parser.add_argument("--proofs", action="store_true", help="run the machine-checked proofs + side conditions")
    parser.add_argument("--grid", action="store_true", help="run the exhaustive grid check")
    parser.add_argument(
        "--properties",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="N",
        help=f"run the hypothesis campaign with N examples (default {DEFAULT_PROPERTIES}, --quick {QUICK_PROPERTIES})",
    )
    parser.add_argument(
        "--falsify",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="N",
        help=f"run N falsification episodes (default {DEFAULT_FALSIFY}, --quick {QUICK_FALSIFY})",
    )
    parser.add_argument(
        "--cut-in",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="N",
        help=f"run the multi-lane cut-in campaign (scripted HDVs, V2V attackers) with N episodes "
        f"(default {DEFAULT_CUT_IN}, --quick {QUICK_CUT_IN})",
    )
    parser.add_argument(
        "--visibility",
        action="store_true",
        help="grid of the phantom obstacle at the end of the known-free road (Lemma L13), with its negative "
        "control (a shield that treats unknown road as free must fail)",
    )
    parser.add_argument(
        "--scenario",
        default="freeway",
        help="scenario of the falsification episodes (cavshield.env.scenarios.registry: freeway, lane-drop, "
        "trucks, obstacle-corner; default freeway)",
    )
    parser.add_argument(
        "--trust-unsigned",
        action="store_true",
        help="negative control of the cut-in campaign: V2V authentication off, attacker packets trusted (must fail)",
    )
    parser.add_argument(
        "--sensitivity",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="N",
        help=f"actuation delay / own-state error table, compensation on vs off, N episodes per cell "
        f"(default {DEFAULT_SENSITIVITY}, --quick {QUICK_SENSITIVITY})",
    )
    parser.add_argument(
        "--delay-campaign",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="VEHICLE_STEPS",
        help=f"long campaign at delta = 0.3 s, own error 0.5 m/s / 0.5 m, compensated, of at least VEHICLE_STEPS "
        f"vehicle-steps (default {DEFAULT_DELAY_CAMPAIGN:.0e}, --quick {QUICK_DELAY_CAMPAIGN:.0e})",
    )
    parser.add_argument(
        "--budget",
        action="store_true",
        help="the margin budget: how much extra leader braking, delay, own-state and perception error the "
        "configuration tolerates (closed form, checked by simulation just inside and just outside each limit)",
    )
    parser.add_argument(
        "--combined-campaign",
        type=int,
        nargs="?",
        const=_DEFAULT_SIZE,
        default=None,
        metavar="VEHICLE_STEPS",
        help="the combined robustness campaign (delta = 0.3 s, own error 0.5 m/s / 0.5 m, perception error at its "
        "bounds, V2V loss 50 %% latency 1 s, forged / replayed / spoofed packets, HDV braking up to b_other, "
        f"scripted cut-ins) of at least VEHICLE_STEPS vehicle-steps (default {DEFAULT_COMBINED_CAMPAIGN:.0e}, "
        f"--quick {QUICK_COMBINED_CAMPAIGN:.0e}); with --trust-unsigned its negative control",
    )
    parser.add_argument("--json", metavar="PATH", help="write the report as JSON (atomically)")
    parser.add_argument(
        "--workers",
        type=int,
        default=DEFAULT_WORKERS,
        metavar="K",
        help=f"processes for the grid and the campaigns (results are identical for any K; default {DEFAULT_WORKERS})",
    )
    parser.add_argument("--quick", action="store_true", help="small preset (CI): coarse grid, short campaigns")
    parser.add_argument("--seed", type=int, default=0, help="seed of the campaigns (default 0)")
    parser.add_argument("--replay", metavar="FILE", help="re-run the counterexample saved in FILE and exit")
    parser.add_argument(
        "--counterexample-dir",
        metavar="DIR",
        default="verify-counterexamples",
        help="where violating parts save their counterexample (default ./verify-counterexamples)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=main)


def _selected_parts(args: argparse.Namespace) -> list[str]:
    chosen = [
        name
        for name, on in (
            ("proofs", args.proofs),
            ("grid", args.grid),
            ("visibility", getattr(args, "visibility", False)),
            ("properties", args.properties is not None),
            ("falsify", args.falsify is not None),
            ("cut-in", args.cut_in is not None),
            ("sensitivity", getattr(args, "sensitivity", None) is not None),
            ("delay-campaign", getattr(args, "delay_campaign", None) is not None),
            ("combined-campaign", getattr(args, "combined_campaign", None) is not None),
            ("budget", getattr(args, "budget", False)),
        )
        if on
    ]
    return chosen or list(PARTS)


def _campaign_size(value: int | None, default: int, quick: int, use_quick: bool, flag: str) -> int:
    if value is None or value == _DEFAULT_SIZE:
        return quick if use_quick else default
    if value < 1:
        raise ValueError(f"{flag} must be >= 1, got {value}")
    return value


def main(args: argparse.Namespace) -> int:
    """Handler of ``cavshield verify``; returns the exit status."""
    import dataclasses

    from cavshield.verify import report
    from cavshield.verify.config import load_config

    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    progress = not args.no_progress
    if args.replay:
        from cavshield.verify.replay import replay_file

        return replay_file(args.replay)
    config = load_config(args.config)
    if args.quick:
        # A configuration's own grid table wins only for the keys it sets; --quick shrinks the rest.
        config = dataclasses.replace(config, grid=_quick_grid(config.grid))
    parts = _selected_parts(args)
    n_properties = _campaign_size(args.properties, DEFAULT_PROPERTIES, QUICK_PROPERTIES, args.quick, "--properties")
    n_falsify = _campaign_size(args.falsify, DEFAULT_FALSIFY, QUICK_FALSIFY, args.quick, "--falsify")
    args.n_cut_in = _campaign_size(args.cut_in, DEFAULT_CUT_IN, QUICK_CUT_IN, args.quick, "--cut-in")
    args.n_sensitivity = _campaign_size(
        getattr(args, "sensitivity", None), DEFAULT_SENSITIVITY, QUICK_SENSITIVITY, args.quick, "--sensitivity"
    )
    args.n_delay_campaign = _campaign_size(
        getattr(args, "delay_campaign", None),
        DEFAULT_DELAY_CAMPAIGN,
        QUICK_DELAY_CAMPAIGN,
        args.quick,
        "--delay-campaign",
    )
    args.n_combined_campaign = _campaign_size(
        getattr(args, "combined_campaign", None),
        DEFAULT_COMBINED_CAMPAIGN,
        QUICK_COMBINED_CAMPAIGN,
        args.quick,
        "--combined-campaign",
    )

    print(
        f"cavshield verify: parts {', '.join(parts)}; workers {args.workers}{'; --quick' if args.quick else ''}",
        file=sys.stderr,
    )
    if config.shield.allow_unsound:
        print(
            "warning: allow_unsound = true: the shield's side conditions are not enforced (planted-bug run)",
            file=sys.stderr,
        )
    began = time.perf_counter()
    results: list[report.PartResult] = []
    for part in parts:
        result = _run_part(part, config, args, n_properties, n_falsify, progress)
        results.append(result)
        print(
            f"{part}: {result.cases:,} cases, {result.violations} violations, {result.seconds:.1f} s"
            + (f" (error: {result.error})" if result.error else ""),
            file=sys.stderr,
            flush=True,
        )
    total = time.perf_counter() - began

    print()
    print(report.format_table(results))
    print(f"total time {total:.1f} s")
    for result in results:
        if result.error:
            print(f"{result.part}: ERROR: {result.error}")
        if result.part == "proofs" and result.details.get("lemmas"):
            from cavshield.verify.proof_part import format_lemma_table

            failed = [row for row in result.details["lemmas"] if not row["passed"]]
            passed = len(result.details["lemmas"]) - len(failed)
            print(
                f"proofs: {passed}/{len(result.details['lemmas'])} lemmas passed "
                f"({', '.join(result.details['solvers'])}, parameters of this configuration)"
            )
            if failed:
                print(format_lemma_table(failed))
        if result.part == "cut-in" and result.details.get("counts"):
            from cavshield.verify.cut_in import format_counts

            print(format_counts(result))
        if result.part == "sensitivity" and result.details.get("rows"):
            from cavshield.verify.sensitivity import format_table

            print(format_table(result))
        if result.part == "delay-campaign" and result.details.get("counts"):
            from cavshield.verify.sensitivity import format_counts as format_delay_counts

            print(format_delay_counts(result))
        if result.part == "budget" and result.details.get("rows"):
            from cavshield.verify.budget import format_table as format_budget

            print(format_budget(result))
        if result.part == "combined-campaign" and result.details.get("counts"):
            from cavshield.verify.combined import format_counts as format_combined_counts

            print(format_combined_counts(result))
    saved = {}
    for result in results:
        if result.counterexample is not None:
            os.makedirs(args.counterexample_dir, exist_ok=True)
            path = os.path.join(args.counterexample_dir, f"{result.part}.json")
            report.write_json_atomic(path, report.sanitize(result.counterexample))
            saved[result.part] = path
            print(f"{result.part}: counterexample saved to {path} (reproduce: cavshield verify --replay {path})")
            summary = result.details.get("counterexample_summary")
            if summary:
                print(f"  {summary}")
    ok = all(result.ok for result in results)
    if args.json:
        report.write_json_atomic(
            args.json,
            report.sanitize(
                {
                    "ok": ok,
                    "parts": [r.to_dict() for r in results],
                    "config": config.to_dict(),
                    "counterexample_files": saved,
                    "total_seconds": total,
                    "workers": args.workers,
                    "quick": bool(args.quick),
                    "seed": args.seed,
                }
            ),
        )
    print("verify: PASS" if ok else "verify: FAIL")
    return 0 if ok else 1


def _quick_grid(grid: Any) -> Any:
    import dataclasses

    from cavshield.verify.config import QUICK_GRID, GridSpec

    default = GridSpec()
    changes = {
        f.name: getattr(QUICK_GRID, f.name)
        for f in dataclasses.fields(GridSpec)
        if getattr(grid, f.name) == getattr(default, f.name)
    }
    return dataclasses.replace(grid, **changes)


def _run_part(
    part: str, config: Any, args: argparse.Namespace, n_properties: int, n_falsify: int, progress: bool
) -> Any:
    from cavshield.verify.report import PartResult

    began = time.perf_counter()
    try:
        if part == "proofs":
            from cavshield.verify.proof_part import run_proofs_part

            return run_proofs_part(config, quick=args.quick, progress=progress)
        if part == "grid":
            from cavshield.verify.grid import run_grid

            return run_grid(config, workers=args.workers, progress=progress)
        if part == "visibility":
            from cavshield.verify.visibility_grid import run_visibility

            return run_visibility(config, quick=args.quick, progress=progress)
        if part == "properties":
            from cavshield.verify.properties import run_properties

            return run_properties(config, n_properties, workers=args.workers, seed=args.seed, progress=progress)
        if part == "falsify":
            from cavshield.env.scenarios import registry
            from cavshield.verify.falsify import EpisodeSpec, run_falsify

            scenario = getattr(args, "scenario", "freeway")
            registry.get_scenario(scenario)  # ValueError naming the known scenarios
            spec = EpisodeSpec(scenario=scenario)
            return run_falsify(config, n_falsify, workers=args.workers, seed=args.seed, progress=progress, spec=spec)
        if part == "cut-in":
            from cavshield.verify.cut_in import CutInSpec, run_cut_in

            spec = CutInSpec(authenticate=not args.trust_unsigned)
            return run_cut_in(config, args.n_cut_in, workers=args.workers, seed=args.seed, progress=progress, spec=spec)
        if part == "sensitivity":
            from cavshield.verify.sensitivity import run_sensitivity

            return run_sensitivity(config, args.n_sensitivity, workers=args.workers, seed=args.seed, progress=progress)
        if part == "delay-campaign":
            from cavshield.verify.sensitivity import run_delay_campaign

            return run_delay_campaign(
                config, args.n_delay_campaign, workers=args.workers, seed=args.seed, progress=progress
            )
        if part == "budget":
            from cavshield.verify.budget import run_budget

            return run_budget(config, progress=progress)
        if part == "combined-campaign":
            from cavshield.verify.combined import CombinedSpec, run_combined_campaign

            spec = CombinedSpec(authenticate=not args.trust_unsigned)
            return run_combined_campaign(
                config, args.n_combined_campaign, workers=args.workers, seed=args.seed, progress=progress, spec=spec
            )
    except ImportError as error:
        return PartResult(part, 0, 0, float("nan"), time.perf_counter() - began, error=f"cannot run: {error}")
    raise ValueError(f"unknown part {part!r}")
