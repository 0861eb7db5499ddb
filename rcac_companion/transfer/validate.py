"""The transfer comparison: baseline, degraded, learned-as-PX4 and learned-P-PI in a target.

On the same mission, vehicle and seeds:

- ``baseline``: PX4 v1.15 defaults plus the airframe's overrides, through the PX4-like cascade;
- ``degraded``: every default gain (sim.px4_parameters.GAIN_PARAMETERS) x 0.5;
- ``learned_px4``: the learned gains mapped to PX4 parameters (matched mapping by default,
  brought into PX4's ranges with compensation, every change reported);
- ``learned_ppi``: the paper's own law with the learned gains (its Simulink transfer).

Scores are RMS over t >= settle_s (default 10 s) of the true state: position error per axis
and horizontal, yaw error, thrust and each torque component; mean and spread over seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rcac_companion.gains import GainSet
from rcac_companion.transfer.px4_mapping import (
    DEFAULT_PHASE_MARGIN_DEG,
    Mapping,
    Px4Mapping,
    gains_to_px4,
    sign_warnings,
    with_phase_margin,
)
from rcac_companion.transfer.target import (
    ControllerKind,
    TargetController,
    TargetRun,
    TargetScenario,
    fly_target,
)
from sim.px4_parameters import GAIN_PARAMETERS, PX4_RELEASE, px4_defaults

CONTROLLERS = ("baseline", "degraded", "learned_px4", "learned_ppi")
METRICS = ("x", "y", "z", "horizontal", "yaw", "thrust", "tau_x", "tau_y", "tau_z")


@dataclass
class Comparison:
    """Runs per controller (one per seed), the mapping used, and summary statistics."""

    scenario: TargetScenario
    seeds: tuple[int, ...]
    runs: dict[str, list[TargetRun]]
    mapping: Px4Mapping
    controllers: dict[str, TargetController] = field(default_factory=dict)

    def stable(self, label: str) -> bool:
        return all(r.stable for r in self.runs[label])

    def summary(self, label: str) -> dict:
        """``{"stable": bool, "rms": {metric: mean}, "spread": {metric: std}, "unstable":
        [messages]}``; rms and spread are None if any seed was unstable."""
        runs = self.runs[label]
        if not self.stable(label):
            return {"stable": False, "rms": None, "spread": None,
                    "unstable": [f"seed {r.seed}: {r.message}" for r in runs if not r.stable]}
        m = np.array([[r.metrics()[k] for k in METRICS] for r in runs])
        return {"stable": True,
                "rms": {k: float(v) for k, v in zip(METRICS, m.mean(axis=0))},
                "spread": {k: float(v) for k, v in zip(METRICS, m.std(axis=0))},
                "unstable": []}

    def ratio_to_baseline(self, label: str, metric: str = "horizontal") -> float | None:
        a, b = self.summary(label), self.summary("baseline")
        if not (a["stable"] and b["stable"]):
            return None
        return a["rms"][metric] / b["rms"][metric]

    def as_json(self) -> dict:
        runs = {}
        for label in self.runs:
            s = self.summary(label)
            runs[label] = {"rms": s["rms"], "spread": s["spread"], "stable": s["stable"],
                           "ratio_to_baseline_horizontal": self.ratio_to_baseline(label)}
            if s["unstable"]:
                runs[label]["unstable"] = s["unstable"]
        sc = self.scenario
        return {
            "runs": runs,
            "mission": sc.mission.name,
            "vehicle": sc.vehicle.name,
            "duration_s": sc.duration_s,
            "settle_s": sc.settle_s,
            "feedforward": sc.feedforward,
            "seeds": list(self.seeds),
            "px4_release": PX4_RELEASE,
            "mapping": self.mapping.mapping.value,
            "learned_px4_parameters": self.mapping.values,
            "mapping_report": self.mapping.report(),
            "mapping_warnings": sign_warnings(self.mapping),
        }


def baseline_parameters(scenario: TargetScenario) -> dict[str, float]:
    return px4_defaults(scenario.vehicle.px4_airframe)


def degraded_parameters(scenario: TargetScenario, factor: float = 0.5) -> dict[str, float]:
    values = baseline_parameters(scenario)
    for name in GAIN_PARAMETERS:
        values[name] *= factor
    return values


def build_controllers(scenario: TargetScenario, gains: GainSet,
                      mapping: Mapping = Mapping.MATCHED,
                      min_phase_margin_deg: float = DEFAULT_PHASE_MARGIN_DEG
                      ) -> tuple[dict, Px4Mapping]:
    """The four controllers of the comparison, and the mapping used for learned_px4 (with
    the attitude loops' phase margin enforced on the scenario's vehicle and environment)."""
    from rcac_companion.errors import GainsFileError
    from rcac_companion.learning.hyperparameters import HyperparameterError, controller_options

    base = baseline_parameters(scenario)
    mapped = with_phase_margin(gains_to_px4(gains.values, scenario.vehicle, mapping, clamp=True),
                               scenario.vehicle, scenario.environment, min_phase_margin_deg)
    hp = gains.provenance.get("hyperparameters", {}) if gains.provenance else {}
    ctrl = hp.get("controller", {}) if isinstance(hp, dict) else {}
    try:  # fly the law the gains were learned with, every option included
        options = controller_options(ctrl, "gains file [provenance.hyperparameters.controller]")
    except HyperparameterError as exc:
        raise GainsFileError(str(exc)) from None
    controllers = {
        "baseline": TargetController("baseline", ControllerKind.PX4, base),
        "degraded": TargetController("degraded", ControllerKind.PX4, degraded_parameters(scenario)),
        "learned_px4": TargetController("learned_px4", ControllerKind.PX4, base | mapped.values),
        "learned_ppi": TargetController("learned_ppi", ControllerKind.PPI, gains=gains.values,
                                        options=options),
    }
    return controllers, mapped


def compare(scenario: TargetScenario, gains: GainSet, seeds: int = 5,
            mapping: Mapping = Mapping.MATCHED, progress=None, fly=fly_target,
            min_phase_margin_deg: float = DEFAULT_PHASE_MARGIN_DEG) -> Comparison:
    """Fly the four controllers on ``scenario`` for seeds 0..seeds-1.

    ``fly`` is the target: :func:`~rcac_companion.transfer.target.fly_target` (our plant) or
    :func:`~rcac_companion.transfer.rotorpy_target.fly_rotorpy`."""
    controllers, mapped = build_controllers(scenario, gains, mapping, min_phase_margin_deg)
    seed_list = tuple(range(seeds))
    runs: dict[str, list[TargetRun]] = {label: [] for label in controllers}
    total, done = len(controllers) * len(seed_list), 0
    for label, ctrl in controllers.items():
        for seed in seed_list:
            runs[label].append(fly(scenario, ctrl, seed))
            done += 1
            if progress is not None:
                progress(done / total)
    return Comparison(scenario, seed_list, runs, mapped, controllers)
