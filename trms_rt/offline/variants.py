"""The plants a lab's rig may be: scale corners, structural variants and combined corners.

Each is a config overlay on ``plant:`` (the simulated rig only; the controller's model is the
config's nominal plant). The scale corners are what tune searches over; the structural variants
are forms a real TRMS has in the literature and the nominal model lacks (docs/design.md,
"Structural model error"): a motor lag, other thrust curves, a drag reaction of the main rotor on
yaw, Stribeck friction, an input dead zone, no gyroscopic term, another centre of mass,
first-order rotors. (The paper's gyroscopic term as printed, k_g F_v ω̇_t, is not among them: with
the tail's spin-up it turns the beam over within 0.4 s, a misprint rather than a rig; docs/design.md §8.) The combined corners stack the scale extremes with
a cycle of delay.
"""

from __future__ import annotations

from typing import Any

CORNERS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "inertia x0.7": {"plant": {"inertia_scale": 0.7}},
    "inertia x1.3": {"plant": {"inertia_scale": 1.3}},
    "thrust x0.8": {"plant": {"thrust_scale": 0.8}},
    "thrust x1.2": {"plant": {"thrust_scale": 1.2}},
    "delay +10 ms": {"plant": {"sensing": {"actuation_delay_s": 0.011}}},
    "delay +20 ms": {"plant": {"sensing": {"actuation_delay_s": 0.021}}},
}

STRUCTURAL: dict[str, dict[str, Any]] = {
    "motor lag 30 ms": {"plant": {"structure": {"motor_lag_s": [0.03, 0.03]}}},
    "thrust |w|^1.7": {"plant": {"structure": {"thrust_exponent": [1.7, 1.7]}}},
    "thrust |w|^2.3": {"plant": {"structure": {"thrust_exponent": [2.3, 2.3]}}},
    "main drag on yaw": {"plant": {"structure": {"main_reaction_drag_Nm_s2": 5e-8}}},
    "Stribeck x2": {"plant": {"structure": {"stribeck_ratio": [2.0, 2.0]}}},
    "dead zone 0.3 V": {"plant": {"motor_dead_zone_V": [0.3, 0.3]}},
    "gyroscopic off": {"plant": {"gyroscopic": "off"}},
    "centre of mass +0.05 rad": {"plant": {"structure": {"pitch_offset_rad": 0.05}}},
    "first-order rotors": {
        "plant": {"main_rotor": {"drag_Nm_s2_per_rad2": 0.0}, "tail_rotor": {"drag_Nm_s2_per_rad2": 0.0}}
    },
}

COMBINED: dict[str, dict[str, Any]] = {
    "inertia x1.3 thrust x0.8": {"plant": {"inertia_scale": 1.3, "thrust_scale": 0.8}},
    "inertia x1.3 thrust x0.8 +10 ms": {
        "plant": {"inertia_scale": 1.3, "thrust_scale": 0.8, "sensing": {"actuation_delay_s": 0.011}}
    },
    "inertia x0.7 thrust x1.2 +10 ms": {
        "plant": {"inertia_scale": 0.7, "thrust_scale": 1.2, "sensing": {"actuation_delay_s": 0.011}}
    },
}

PLANTS: dict[str, dict[str, Any]] = {**CORNERS, **STRUCTURAL, **COMBINED}
GROUPS: dict[str, list[str]] = {
    "corners": list(CORNERS),
    "structural": ["nominal", *STRUCTURAL],
    "combined": ["nominal", *COMBINED],
    "all": list(PLANTS),
}


def plant_names(spec: str) -> list[str]:
    """The plants a ``--plants`` value names: a group (corners, structural, combined, all) or names, comma-separated.

    Raises
    ------
    ValueError
        A name that is neither a group nor a plant (the message lists both).
    """
    if spec in GROUPS:
        return list(GROUPS[spec])
    names = [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in PLANTS]
    if unknown or not names:
        raise ValueError(
            f"--plants {spec[:80]!r}: unknown plant(s) {', '.join(repr(n) for n in unknown) or '(none given)'}; "
            f"give a group ({', '.join(GROUPS)}) or names from: {', '.join(PLANTS)}"
        )
    return names
