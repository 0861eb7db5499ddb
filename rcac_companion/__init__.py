"""rcac-companion: learn multirotor P-PI gains with CT-RCAC and carry them to PX4.

Modules, one idea each:

- :mod:`rcac_companion.rcac`: the CT-RCAC update (any number of gains, any strictly proper G_f)
- :mod:`rcac_companion.controller`: the paper's cascaded P-PI law and force-to-attitude
- :mod:`rcac_companion.learn`: closed loop of the ideal model, the law and CT-RCAC; the fast
  integrator and the scipy reference
- :mod:`rcac_companion.missions`: mission files and reference trajectories
- :mod:`rcac_companion.hyperparameters`: CT-RCAC hyperparameter files and presets
- :mod:`rcac_companion.gains`: the 18-gain file format
- :mod:`rcac_companion.learning_plots`: the paper's figure set
- :mod:`rcac_companion.cli`: the ``rcac-companion`` command
"""

__version__ = "0.1.0"
