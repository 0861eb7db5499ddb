"""Flight records: the MCAP recorder, readers of MCAP and PX4 ULog flights, error metrics,
replay and reports, and the live Rerun view.

May import the top-level shared modules of :mod:`rcac_companion` (errors, paths, missions,
gains) and :mod:`sim`; never the CLI, the flight or the learning stages.
"""
