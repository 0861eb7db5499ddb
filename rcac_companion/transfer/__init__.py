"""Transfer: the learned gains in a realistic target and on PX4.

Holds the target flight (:mod:`.target`: the PX4-like cascade or the learned law on the
target plant), the gains <-> PX4 parameters mapping (:mod:`.px4_mapping`), the loops'
stability margins (:mod:`.loop_margins`), the baseline / degraded / learned comparison
(:mod:`.validate`, figures in :mod:`.plots`), RotorPy as a second target
(:mod:`.rotorpy_target`) and real PX4 flights flown in the target (:mod:`.real_flights`).

May import the shared top-level modules, :mod:`rcac_companion.learning` (the law),
:mod:`rcac_companion.records` (to read real flights) and :mod:`sim`; never the CLI.
"""
