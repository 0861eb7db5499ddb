"""rcac-companion: learn multirotor P-PI gains with CT-RCAC and carry them to PX4.

The stages, one subpackage each, in the order a user meets them:

- :mod:`rcac_companion.learning`: the CT-RCAC update, the paper's cascaded P-PI law, the
  learning run of the ideal 12-dof model, hyperparameters, the paper's figures
- :mod:`rcac_companion.transfer`: the realistic target flight, the PX4 mapping, validate,
  predicting real PX4 flights
- :mod:`rcac_companion.tuning`: the hyperparameter search
- :mod:`rcac_companion.flight`: the companion app over MAVLink (MAVSDK): connect, upload
  parameters, fly offboard
- :mod:`rcac_companion.records`: flight recordings (MCAP), PX4 ULog reading, replay, reports,
  the live Rerun view
- :mod:`rcac_companion.cli`: the ``rcac-companion`` command, one module per command

At the top only what every stage shares: :mod:`~rcac_companion.gains` (the 18-gain file),
:mod:`~rcac_companion.missions`, :mod:`~rcac_companion.paths`, :mod:`~rcac_companion.errors`,
:mod:`~rcac_companion.progress` and :mod:`~rcac_companion.fitted_tables` (terminal tables that
never cut a number). The world the stages fly in (plant, vehicles, sensors, wind, the
simulated MAVLink vehicle) is :mod:`sim`.
"""

__version__ = "0.1.0"
