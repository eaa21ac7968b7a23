"""``cavshield reproduce``: the paper's experiments beside ours, on Ray, with a cell cache and one report.

======================  ===============================================================================
``paper``               the paper's numbers (tables, and figures' content from its text), each cited
``cells``               frozen cell configurations, their hashes, and the runners (our library only)
``grids``               the artefacts (ratio table, density figure, unsafe actions, headway, reward,
                        obstacle at corner, perception) as cell grids, per preset
``executor``            every cell a Ray task; the cache ``<out>/cells/<hash>.json``; failures kept
``report``              REPORT.md, plots, CSV / JSON, configuration and git revision
``cli``                 the ``cavshield reproduce`` sub-command
======================  ===============================================================================

It sits on top of every part (beside ``cavshield.cli``): it imports env, planner and perception.
"""
