"""The shipped Foxglove layout (``foxglove/trms.json``), built with foxglove-sdk's layout API.

Regenerate with ``python -m trms_rt.logs.live_layout > foxglove/trms.json``; a test checks that the
shipped file is this output and that every plotted path exists in the log's schemas.
"""

from __future__ import annotations

import sys
from typing import Any


def series(path: str, label: str) -> Any:
    from foxglove.layouts import PlotSeries

    return PlotSeries(value=path, label=label, timestamp_method="receiveTime")


def plot(title: str, *paths: tuple[str, str], x_index: bool = False) -> Any:
    from foxglove.layouts import PlotConfig, PlotPanel

    return PlotPanel(
        title=title,
        config=PlotConfig(
            paths=[series(p, label) for p, label in paths],
            show_legend=True,
            x_axis_val="index" if x_index else "timestamp",
        ),
    )


def layout_json() -> str:
    """The layout as Foxglove's JSON."""
    from foxglove.layouts import (
        IndicatorConfig,
        IndicatorPanel,
        IndicatorRule,
        Layout,
        RawMessagesConfig,
        RawMessagesPanel,
        SplitContainer,
        SplitItem,
        StateTransitionsConfig,
        StateTransitionsPanel,
        StateTransitionsSeries,
        TabContainer,
        TabItem,
    )

    c = "/trms/cycle."
    angles = plot(
        "angles vs references (rad)",
        (c + "angles_rad.yaw", "yaw"),
        (c + "reference_rad.yaw", "yaw raw reference"),
        (c + "learning_reference_rad.yaw", "yaw learning reference"),
        (c + "angles_rad.pitch", "pitch"),
        (c + "reference_rad.pitch", "pitch raw reference"),
        (c + "learning_reference_rad.pitch", "pitch learning reference"),
    )
    actuators = plot(
        "voltages (V) and rotor speeds (rad/s ÷ 100)",
        (c + "command.tail", "tail V"),
        (c + "command.main", "main V"),
        (c + "rotor_speed_rad_s.tail", "tail ω"),
        (c + "rotor_speed_rad_s.main", "main ω"),
    )
    estimate = plot(
        "disturbance estimate φ̂ and feedforward μ (rad/s²)",
        (c + "disturbance_estimate.yaw", "φ̂ yaw"),
        (c + "disturbance_estimate.pitch", "φ̂ pitch"),
        (c + "feedforward.yaw", "μ yaw"),
        (c + "feedforward.pitch", "μ pitch"),
    )
    per_trial = plot(
        "per trial: RMS error against the raw reference (rad)",
        ("/trms/trial_summary.rms_rad.yaw", "RMS yaw"),
        ("/trms/trial_summary.rms_rad.pitch", "RMS pitch"),
        ("/trms/trial_summary.learning_rms_rad.yaw", "learning RMS yaw"),
        ("/trms/trial_summary.learning_rms_rad.pitch", "learning RMS pitch"),
        x_index=True,
    )
    timing = plot("loop: compute time (µs)", (c + "compute_us", "compute"))
    fresh = IndicatorPanel(
        title="measurement",
        config=IndicatorConfig(
            path=c + "flags.fresh",
            style="background",
            rules=[
                IndicatorRule(raw_value="true", operator="=", color="#2e7d32", label="fresh"),
                IndicatorRule(raw_value="false", operator="=", color="#c62828", label="held / missing"),
            ],
        ),
    )
    states = StateTransitionsPanel(
        title="supervision",
        config=StateTransitionsConfig(
            paths=[
                StateTransitionsSeries(value=c + "flags.frame_status", label="frame status"),
                StateTransitionsSeries(value=c + "flags.overrun", label="overrun"),
                StateTransitionsSeries(value=c + "flags.saturated_tail", label="tail saturated"),
                StateTransitionsSeries(value=c + "flags.saturated_main", label="main saturated"),
            ]
        ),
    )
    events = RawMessagesPanel(title="events", config=RawMessagesConfig(topic_path="/trms/event", expansion="all"))

    def column(*panels: Any) -> Any:
        return SplitContainer(direction="column", items=[SplitItem(content=p) for p in panels])

    content = TabContainer(
        tabs=[
            TabItem(
                title="trial",
                content=SplitContainer(
                    direction="row",
                    items=[
                        SplitItem(proportion=2, content=column(angles, actuators, estimate)),
                        SplitItem(proportion=1, content=column(fresh, states, events)),
                    ],
                ),
            ),
            TabItem(title="learning", content=column(per_trial, timing)),
        ]
    )
    return str(Layout(content=content).to_json())


if __name__ == "__main__":  # pragma: no cover
    sys.stdout.write(layout_json() + "\n")
