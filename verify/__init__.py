"""`cavshield verify`: verification runs of a shield configuration outside the test suite.

Parts (each selectable on the command line, all by default):

* ``proofs``: the machine-checked lemmas of :mod:`proofs`, instantiated with the configuration, plus the
  parameter side conditions (:mod:`cavshield.verify.config`);
* ``grid``: an exhaustive grid check of the float implementation against the bang-bang corners of the
  neighbours' acceleration bounds over one control period, sampled between control instants
  (:mod:`cavshield.verify.grid`);
* ``properties``: a hypothesis campaign of the closed-loop headway properties
  (:mod:`cavshield.verify.properties`);
* ``falsify``: random search + cross-entropy falsification of closed-loop simulator episodes with
  adversarial neighbours (:mod:`cavshield.verify.falsify`).

Every part returns a :class:`cavshield.verify.report.PartResult`; a violation carries a JSON-serialisable
counterexample that ``cavshield verify --replay FILE`` re-runs (:mod:`cavshield.verify.replay`).
"""
