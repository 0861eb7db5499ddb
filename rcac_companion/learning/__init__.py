"""Learning: the 18 P-PI gains from zero in one CT-RCAC run of the ideal 12-dof model.

Holds the CT-RCAC update (:mod:`.rcac`), the paper's cascaded P-PI law (:mod:`.controller`),
the closed loop and its integrators (:mod:`.learn`), hyperparameter files and presets
(:mod:`.hyperparameters`), the learning run's start and RCAC reading (:mod:`.setup`), the
paper's table (:mod:`.paper`) and figure set (:mod:`.plots`).

May import the shared top-level modules (errors, paths, progress, gains, missions) and
:mod:`sim`; never another stage or the CLI.
"""
