"""cavshield: shared-information safe behaviour planning for connected autonomous vehicles.

The parts, each a subpackage with a README of its own (``docs/design.md`` gives the layering):

======================  ======================================================================
``cavshield.shield``    the standalone safety shield: safe distances, reachability, Φ (numpy only)
``cavshield.proofs``    machine-checked proofs (z3, cvc5) of the shield's lemmas
``cavshield.env``       the vectorised multi-agent highway simulator, V2V, metrics, agent APIs
``cavshield.perception`` synthetic camera + LIDAR, lane net, pillar detector, fusion, pruning
``cavshield.planner``   the recurrent safe actor-critic, rule baselines, training and evaluation
``cavshield.verify``    verification runs of a shield configuration (grid, properties, falsification)
``cavshield.cli``       the ``cavshield`` command line, on top of all of them
======================  ======================================================================

Importing ``cavshield`` imports none of the parts.

In an installed wheel the parts are subfolders of this package. In a source checkout they are the
repository's top-level folders (``shield/``, ``env/``, ...; ``pyproject.toml`` maps them with
``package-dir``), and this package's search path is extended to the repository root, so that a
checkout run from its root imports its own parts even where an editable install of another checkout
is present.
"""

from __future__ import annotations

from pathlib import Path as _Path

_HERE = _Path(__file__).resolve().parent
if not (_HERE / "shield").is_dir() and (_HERE.parent / "shield" / "__init__.py").is_file():
    __path__.append(str(_HERE.parent))  # source checkout: cavshield.shield is <root>/shield

__version__ = "0.1.0"

#: The subpackages, lowest layer first (``docs/design.md``: each imports only those before it).
PARTS: tuple[str, ...] = (
    "cavshield.shield",
    "cavshield.proofs",
    "cavshield.env",
    "cavshield.perception",
    "cavshield.planner",
    "cavshield.verify",
)
