"""Tuning: the search for CT-RCAC hyperparameters whose single learning run gives good gains
(:mod:`.search`: spaces, methods, objectives, executors; figures in :mod:`.plots`).

May import the shared top-level modules, :mod:`rcac_companion.learning`,
:mod:`rcac_companion.transfer` and :mod:`sim`; never the CLI.
"""
