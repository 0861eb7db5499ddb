"""Identification: a vehicle profile fitted to flight data (``rcac-companion identify``).

What a PX4 ULog or one of the app's MCAP recordings holds for the fit is read into
:class:`~.data.IdentificationData` (:mod:`.data`); the fits are in :mod:`.fits` (thrust and
its curve, the rotational dynamics per axis with the motor lag and the delay, drag) and
:mod:`.environment_fit` (what the prediction needs beyond the airframe: delays, gyro filter,
the estimator's own accuracy); :mod:`.profile` turns them into a vehicle profile with its
provenance (a vehicle .toml in :mod:`sim.vehicle_files`' format), :mod:`.identify` runs the
whole thing and refuses bad input, :mod:`.plots` draws measured against modelled.

Only ratios are observable from commands and motion (thrust / mass, torque per unit /
inertia, damping / inertia, drag / mass): the mass is given (``--mass`` or the base profile)
and the geometry (arms, moment ratio) comes from the base profile.

May import the shared top-level modules of :mod:`rcac_companion`, :mod:`rcac_companion.records`
(reading logs) and :mod:`sim`; never the CLI, learning, transfer, tuning or flight stages.
"""
