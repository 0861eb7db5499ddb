"""Published numbers of the paper (Mirtaba et al., arXiv 2410.03815) for side-by-side tables."""

from __future__ import annotations

# Table "Controller gains learned with the waypoint command and the helical trajectory
# command": [k_p1, k_p2, k_i] per loop, all learned from zero in one run each.
PAPER_GAINS: dict[str, dict[str, tuple[float, float, float]]] = {
    "waypoint": {
        "x": (0.2168, 0.4697, 0.0004),
        "y": (0.2212, 0.4877, 0.004),
        "z": (0.6114, 0.4296, 0.1753),
        "roll": (0.0597, 0.0249, 0.0471),
        "pitch": (0.0607, 0.0259, 0.0464),
        "yaw": (0.6490, 0.2902, 1.025e-9),
    },
    "helix": {
        "x": (0.2553, 0.1514, 0.0028),
        "y": (0.3489, 0.1730, 0.0007),
        "z": (0.7063, 0.4485, 0.0036),
        "roll": (0.0587, 0.0247, 0.0446),
        "pitch": (0.0561, 0.0247, 0.0436),
        "yaw": (0.6490, 0.2902, 1.7e-8),
    },
}
