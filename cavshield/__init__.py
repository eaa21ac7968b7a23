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
"""

from __future__ import annotations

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
