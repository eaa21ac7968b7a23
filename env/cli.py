"""``cavshield simulate``: run a scenario with HDVs on IDM + MOBIL and CAVs keeping lane with car following.

``--scenario`` picks a registered scenario (:mod:`cavshield.env.scenarios.registry`; ``--list-scenarios``
prints them with their geometry). CAVs propose KL at every decision (``--cav-lanes mobil``: the lane
change MOBIL would make), except that a CAV whose lane is
blocked ahead by an obstacle or a closure proposes to leave it (the forced merge of
:func:`cavshield.env.scenarios.obstacles.forced_merge`; ``cavshield evaluate --policy`` runs the other
lane policies); their longitudinal car-following acceleration (``--cav-controller``: the cooperative law of
``cavshield.env.vehicles.cooperative`` with V2V feed-forward, the default, or the HDVs' IDM) goes through the shield
hook every control step: ``cavshield.env.safety.proven_shield.ShieldedHook`` (the proven shield) when that module is
installed, else the :class:`cavshield.env.safety.hook.Unshielded` pass-through, announced as ``UNSHIELDED``.
When the shield is present its ground-truth audit counts unsafe executed actions every step, and the
control steps CAVs spend outside the shield's invariant (a start too dense for D_s is warned about:
there the shield can only brake, and its guarantee does not yet hold).

Prints a metrics table (episode means over the batch) and, with ``--json PATH``, writes the metrics
atomically (temp file + ``os.replace``) into a folder that must exist; ``--video PATH.gif|.mp4`` writes the
top-down view of episode 0 (:mod:`cavshield.env.render`), one frame per control step.


``--sweep cav_ratio=0,0.2,...`` with ``--density 0.3,0.6,0.9`` runs the grid of ``cavshield.env.sweep`` instead:
both CAV controllers side by side, mean ± standard error over ``--episodes``, the flow ceiling and the
ACCEPTANCE lines; ``--json`` / ``--csv`` write the cells.
"""

from __future__ import annotations

from cavshield.env.simulate_command import DEFAULT_STEPS, DEFAULT_SWEEP_EPISODES, DEFAULT_SWEEP_STEPS, run_simulate


def register(subparsers) -> None:
    """Add the ``simulate`` sub-command."""
    parser = subparsers.add_parser(
        "simulate",
        help="run a traffic scenario (HDVs: IDM + MOBIL; CAVs: lane keeping through the shield)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument(
        "--scenario",
        default="freeway",
        help="scenario name: freeway, lane-drop, trucks, obstacle-corner (--list-scenarios describes them)",
    )
    parser.add_argument(
        "--list-scenarios", action="store_true", help="print every scenario with its description and geometry, exit"
    )
    parser.add_argument(
        "--cav-ratio",
        type=float,
        default=None,
        help="CAVs / all vehicles, in [0, 1] (default: the scenario's, 0.5; obstacle-corner 1, the paper's all-CAV "
        "scenario)",
    )
    parser.add_argument(
        "--density",
        default=None,
        help="vehicles per 10 m of road (all lanes; default 0.3); with --sweep a comma list (default 0.3,0.6,0.9)",
    )
    parser.add_argument(
        "--cav-controller",
        default="cooperative",
        choices=["cooperative", "idm"],
        help="CAV car following: the shield-gap law with V2V feed-forward, or the HDVs' IDM (control case); "
        "a sweep always runs both",
    )
    parser.add_argument(
        "--cav-lanes",
        default=None,
        choices=["keep", "mobil"],
        help="CAV lane proposals: always KL, or MOBIL's choice (certified by the shield); "
        "default keep for one run, mobil for a sweep",
    )
    parser.add_argument(
        "--sweep",
        metavar="cav_ratio=R1,R2,...",
        default=None,
        help="run the CAV-ratio x density grid (e.g. cav_ratio=0,0.2,0.4,0.6,0.8,1) for both controllers",
    )
    parser.add_argument(
        "--episodes", type=int, default=None, help=f"episodes per sweep cell (default {DEFAULT_SWEEP_EPISODES})"
    )
    parser.add_argument("--n-vehicles", type=int, default=30, help="vehicles on the ring")
    parser.add_argument("--lanes", type=int, default=3, help="number of lanes")
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"control steps of 0.1 s (default {DEFAULT_STEPS}; {DEFAULT_SWEEP_STEPS} per sweep episode)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--batch", type=int, default=1, help="independent episodes run side by side")
    parser.add_argument(
        "--hard-brake-rate",
        type=float,
        default=0.0,
        help="stochastic HDV hard-braking events per vehicle and second (stress test)",
    )
    parser.add_argument(
        "--comfort-threshold",
        type=float,
        default=None,
        help="comfort threshold Θ on |dv/dt| [m/s^2] (default cavshield.env.metrics.COMFORT_THRESHOLD = 2)",
    )
    parser.add_argument(
        "--reward-weight",
        type=float,
        default=None,
        help="w in the reward w*v + c [s/m] (default cavshield.env.metrics.REWARD_WEIGHT = 0.1)",
    )
    parser.add_argument(
        "--unshielded", action="store_true", help="use the Unshielded pass-through even if the shield is installed"
    )
    parser.add_argument(
        "--shield-config",
        metavar="PATH|paper|realistic",
        default=None,
        help="shield configuration: a preset or a .toml/.json file of `cavshield verify`'s format (default paper)",
    )
    parser.add_argument(
        "--no-declared-brake",
        action="store_true",
        help="ignore the braking bounds CAV leaders declare over V2V (every leader brakes up to b_other)",
    )
    parser.add_argument(
        "--v2v",
        default=None,
        choices=["on", "off"],
        help="on a road with curves: line-of-sight occlusion for the CAVs' own sensors and the shield (unknown "
        "road is not free road), with (on) or without (off) shared free-space and obstacle reports; "
        "default: no occlusion (every road known free, as before)",
    )
    parser.add_argument(
        "--compare-v2v",
        action="store_true",
        help="run --v2v off and on with the same seeds for CAVs keeping lane and proposing by MOBIL, "
        "print them side by side with the ACCEPTANCE lines of issue 16",
    )
    parser.add_argument("--json", metavar="PATH", default=None, help="write the metrics as JSON")
    parser.add_argument("--csv", metavar="PATH", default=None, help="write the sweep's cells as CSV (--sweep only)")
    parser.add_argument(
        "--video", metavar="PATH", default=None, help="write a top-down video of episode 0 (.gif or .mp4)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=run_simulate)
