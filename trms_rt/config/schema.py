"""The config schema: frozen dataclasses, each field with its unit, range or choices in ``metadata``.

:func:`spec` declares a field; :func:`describe` says in words what a field allows (messages and
the rendered template use it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

Pair = tuple[float, float]


def spec(
    default: Any,
    *,
    unit: str = "",
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    lo_open: bool = False,
) -> Any:
    """Declare a config field with its unit and allowed values (lo/hi inclusive unless ``lo_open``)."""
    meta = {"unit": unit, "lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: default, metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- plant


@dataclass(frozen=True)
class RotorConfig:
    """DC motor + propeller: J_r ω̇ = k_t (G u − k_v ω)/R − b ω − d |ω| ω (Tastemirov et al. 2017)."""

    resistance_ohm: float = spec(8.0, unit="Ω", lo=0.0, lo_open=True)
    torque_constant_Nm_per_A: float = spec(0.0202, unit="N·m/A", lo=1e-6)
    back_emf_V_s_per_rad: float = spec(0.0202, unit="V·s/rad", lo=0.0)
    input_gain: float = spec(8.5, unit="V/V (amplifier)", lo=1e-3)  # smaller is no amplifier; 5e-324 divided by 0
    inertia_kgm2: float = spec(1.72e-4, unit="kg·m²", lo=0.0, lo_open=True)
    viscous_Nm_s_per_rad: float = spec(4.2e-6, unit="N·m·s/rad", lo=0.0)
    drag_Nm_s2_per_rad2: float = spec(4.78e-7, unit="N·m·s²/rad²", lo=0.0)
    thrust_pos_N_s2_per_rad2: float = spec(1.62e-5, unit="N·s²/rad² (k_f·p, eq. 9-10)", lo=0.0, lo_open=True)
    thrust_neg_N_s2_per_rad2: float = spec(1.08e-5, unit="N·s²/rad² (k_f·n, eq. 9-10)", lo=0.0, lo_open=True)


def _main_rotor() -> RotorConfig:
    return RotorConfig()


def _tail_rotor() -> RotorConfig:
    return RotorConfig(
        input_gain=6.5,
        inertia_kgm2=3.22e-5,
        viscous_Nm_s_per_rad=3.25e-6,
        drag_Nm_s2_per_rad2=9.8e-8,
        thrust_pos_N_s2_per_rad2=1.84e-6,
        thrust_neg_N_s2_per_rad2=2.2e-7,
    )


@dataclass(frozen=True)
class SensingConfig:
    """Encoders, tachometers and transport delay of the I/O node."""

    encoder_counts_per_rev: int = spec(4096, unit="counts/rev (0 = no quantisation)", lo=0, hi=1 << 24)
    angle_noise_rad: float = spec(0.0, unit="rad (1σ)", lo=0.0, hi=0.1)
    tacho_noise_rad_s: float = spec(1.0, unit="rad/s (1σ)", lo=0.0, hi=100.0)
    actuation_delay_s: float = spec(
        0.001, unit="s, command to motor (several cycles allowed; whole integration steps)", lo=0.0, hi=0.05
    )
    measurement_delay_s: float = spec(
        0.0, unit="s, rig to the reported sample (whole control periods, rounded)", lo=0.0, hi=0.05
    )
    tacho_bias_rad_s: Pair = spec(
        (0.0, 0.0), unit="rad/s [tail, main] added to the tachometer readings", lo=-50.0, hi=50.0
    )


@dataclass(frozen=True)
class StructureConfig:
    """Structure a real TRMS may have and the nominal model lacks (the simulated rig's only; the controller
    never sees it). All off by default; docs/design.md, "Structural model error", names the sources."""

    motor_lag_s: Pair = spec(
        (0.0, 0.0),
        unit="s [tail, main]: first-order lag of the motor voltage (armature L/R, amplifier); 0 = none",
        lo=0.0,
        hi=0.2,
    )
    thrust_exponent: Pair = spec(
        (2.0, 2.0),
        unit="[tail, main]: thrust ∝ |ω|^n, equal to the model's at structure.thrust_match_speed_rad_s; 2 = the model's ω|ω|",
        lo=1.0,
        hi=3.0,
    )
    thrust_match_speed_rad_s: Pair = spec(
        (150.0, 250.0), unit="rad/s [tail, main] where another thrust curve meets the model's", lo=1.0, hi=2000.0
    )
    main_reaction_drag_Nm_s2: float = spec(
        0.0,
        unit="N·m·s²/rad²: yaw torque k ω_m|ω_m| cos θ from the main rotor's drag (the model has only k_m ω̇_m); 0 = none",
        lo=0.0,
        hi=1e-3,
    )
    stribeck_ratio: Pair = spec(
        (1.0, 1.0),
        unit="[yaw, pitch]: friction at rest over the Coulomb friction (Stribeck); 1 = Coulomb only",
        lo=1.0,
        hi=10.0,
    )
    stribeck_speed_rad_s: Pair = spec(
        (0.05, 0.05), unit="rad/s [yaw, pitch] over which the static friction decays", lo=1e-4, hi=10.0
    )
    pitch_offset_rad: float = spec(
        0.0,
        unit="rad: the beam's centre of mass turned by this about the pitch axis (another hover pitch)",
        lo=-0.5,
        hi=0.5,
    )


MAX_MASS_KG = 100.0  # a laboratory rig's parts, with room to spare: far beyond them the physics overflows
MAX_LENGTH_M = 10.0


@dataclass(frozen=True)
class FmuConfig:
    """The rig's dynamics from an FMU (FMI 2.0 or 3.0 co-simulation, run with fmpy) instead of the built-in model.

    The FMU takes the two motor voltages and gives the angles and rotor speeds; it is stepped at
    ``plant.integration_rate_hz``, and the sensing (delays, noise, quantisation, tacho bias) and the
    motor dead zone act on top as on the built-in plant (docs/design.md, "The lab's own plant model").
    """

    file: str = spec("", unit="path of the .fmu (relative: to the config file); empty = the built-in model")
    input_tail: str = spec("u_tail", unit="the FMU's input variable for the tail motor voltage, V")
    input_main: str = spec("u_main", unit="the FMU's input variable for the main motor voltage, V")
    output_yaw: str = spec("yaw", unit="the FMU's output variable for the yaw angle, rad")
    output_pitch: str = spec("pitch", unit="the FMU's output variable for the pitch angle, rad")
    output_tail: str = spec("omega_tail", unit="the FMU's output variable for the tail rotor speed, rad/s")
    output_main: str = spec("omega_main", unit="the FMU's output variable for the main rotor speed, rad/s")
    start_yaw: str = spec(
        "yaw0", unit="the FMU's parameter set to a trial's start yaw, rad, before its initialisation (empty = none)"
    )
    start_pitch: str = spec("pitch0", unit="the FMU's parameter set to a trial's start pitch, rad (empty = none)")


@dataclass(frozen=True)
class PlantConfig:
    """TRMS Euler-Lagrange model, eq. 1-11, 41-43 and the appendix table."""

    # appendix table (Feedback Instruments 33-220)
    m_b_kg: float = spec(0.022, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_cb_kg: float = spec(0.068, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_m_kg: float = spec(0.014, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_mr_kg: float = spec(0.236, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_ms_kg: float = spec(0.219, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_t_kg: float = spec(0.015, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_tr_kg: float = spec(0.221, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_ts_kg: float = spec(0.119, unit="kg", lo=0.0, hi=MAX_MASS_KG)
    m_h_kg: float = spec(0.0, unit="kg (J3 = m_h h²/3; not in the paper's table)", lo=0.0, hi=MAX_MASS_KG)
    r_ms_m: float = spec(0.155, unit="m", lo=0.0, hi=MAX_LENGTH_M)
    r_ts_m: float = spec(0.10, unit="m", lo=0.0, hi=MAX_LENGTH_M)
    h_m: float = spec(0.06, unit="m", lo=0.0, hi=MAX_LENGTH_M)
    g_m_s2: float = spec(9.8, unit="m/s²", lo=0.0, hi=100.0)
    l_t_m: float = spec(0.282, unit="m", lo=0.0, lo_open=True, hi=MAX_LENGTH_M)
    l_m_m: float = spec(0.246, unit="m", lo=0.0, lo_open=True, hi=MAX_LENGTH_M)
    l_b_m: float = spec(0.29, unit="m", lo=0.0, hi=MAX_LENGTH_M)
    l_cb_m: float = spec(0.276, unit="m", lo=0.0, hi=MAX_LENGTH_M)
    k_g: float = spec(0.2, unit="gyroscopic constant", lo=0.0)
    k_m: float = spec(2e-4, unit="N·m·s²/rad (main-rotor reaction on yaw)", lo=0.0)
    k_t: float = spec(2.6e-5, unit="N·m·s²/rad (tail-rotor reaction on pitch)", lo=0.0)
    # eq. 41 friction and eq. 42 cable
    friction_yaw_viscous_Nm_s: float = spec(0.03, unit="N·m·s/rad", lo=0.0)
    friction_yaw_coulomb_Nm: float = spec(3e-4, unit="N·m", lo=0.0)
    friction_pitch_viscous_Nm_s: float = spec(0.0024, unit="N·m·s/rad", lo=0.0)
    friction_pitch_coulomb_Nm: float = spec(5.69e-4, unit="N·m", lo=0.0)
    cable_stiffness_Nm_per_rad: float = spec(0.0016, unit="N·m/rad", lo=0.0)
    cable_offset_rad: float = spec(0.0002, unit="rad", lo=-1.0, hi=1.0)
    # rotors (docs/design.md §4)
    main_rotor: RotorConfig = field(default_factory=_main_rotor)
    tail_rotor: RotorConfig = field(default_factory=_tail_rotor)
    sensing: SensingConfig = field(default_factory=SensingConfig)
    structure: StructureConfig = field(default_factory=StructureConfig)
    fmu: FmuConfig = field(default_factory=FmuConfig)
    # model choices (docs/design.md §8)
    gyroscopic: str = spec("yaw_rate", choices=("yaw_rate", "paper_literal", "off"))
    coriolis: str = spec("christoffel", choices=("christoffel", "paper_literal"))
    actuator: str = spec("rotor", choices=("rotor", "ideal_torque"))
    # robustness knobs: plant value = nominal × scale
    inertia_scale: float = spec(1.0, unit="×", lo=0.1, hi=10.0)
    thrust_scale: float = spec(1.0, unit="×", lo=0.1, hi=10.0)
    friction_scale: float = spec(1.0, unit="×", lo=0.0, hi=10.0)
    rotor_inertia_scale: float = spec(1.0, unit="× on both rotors' inertia (their time constants)", lo=0.1, hi=10.0)
    reverse_thrust_scale: float = spec(1.0, unit="× on reverse thrust only (thrust asymmetry)", lo=0.1, hi=10.0)
    motor_dead_zone_V: Pair = spec(
        (0.0, 0.0), unit="V [tail, main]: |u| below gives no torque, above is reduced by it", lo=0.0, hi=2.0
    )
    integration_rate_hz: float = spec(1000.0, unit="Hz", lo=1000.0, hi=100000.0)
    seed: int = spec(1, unit="RNG seed of the sensor noise", lo=0)


# --------------------------------------------------------------------------- control


@dataclass(frozen=True)
class EstimatorConfig:
    """Disturbance estimate, eq. 24, and how rates are obtained from angles."""

    mode: str = spec("filtered", choices=("filtered", "paper_literal"))
    rate_filter_hz: Pair = spec(
        (9.494, 6.569), unit="Hz [yaw, pitch] (2nd-order state-variable filter)", lo=0.1, hi=50.0
    )
    disturbance_filter_hz: Pair = spec(
        (0.1003, 0.1739), unit="Hz [yaw, pitch] (1st-order low-pass of φ̂; 0 = off)", lo=0.0, hi=50.0
    )
    applied_torque: str = spec(
        "measured",
        unit="torque φ̂ counts as applied: measured speeds through eq. 9-10, through the map the speed "
        "target inverts (no steady error at a hold; docs/design.md §7), or the command",
        choices=("measured", "measured_regularised", "commanded"),
    )
    reaction_compensation: str = spec(
        "none",
        choices=("none", "pitch", "both"),
        unit="which axes' estimate may cancel the other rotor's reaction torque",
    )


@dataclass(frozen=True)
class ActuatorConfig:
    """Torque → rotor-speed target (inverse of eq. 9-10) → motor voltage."""

    voltage_limit_V: float = spec(2.5, unit="V", lo=0.0, lo_open=True, hi=24.0)
    output: str = spec("voltage", choices=("voltage", "torque"))
    speed_gain_V_s_per_rad: Pair = spec((0.03433, 0.03542), unit="V·s/rad [tail, main]", lo=0.0, hi=10.0)
    thrust_linear_speed_rad_s: Pair = spec(
        (106.2, 0.0), unit="rad/s [tail, main]: ω0 of the inverse of F = k(|ω|+ω0)ω", lo=0.0, hi=1000.0
    )
    speed_rate_limit_rad_s2: Pair = spec((214.7, 1043.0), unit="rad/s² [tail, main] while |ω| falls (0 = off)", lo=0.0)
    reverse_rate_scale: Pair = spec((1.0, 1.0), unit="× on both rate limits while ω < 0 [tail, main]", lo=0.1, hi=10.0)
    speed_rise_rate_limit_rad_s2: Pair = spec(
        (249.1, 982.6), unit="rad/s² [tail, main] while |ω| rises (0 = off)", lo=0.0
    )
    feedforward_rate_limit_rad_s2: Pair = spec(
        (0.0, 0.0),
        unit="rad/s² [tail, main]: two-degree-of-freedom speed target, 0 = off; the speed that the torque "
        "on the learning reference needs changes at up to this, and the speed-rate limits act only on the "
        "feedback's deviation from it (docs/design.md §6)",
        lo=0.0,
        hi=20000.0,
    )
    voltage_rate_limit_V_s: Pair = spec(
        (100.0, 100.0),
        unit="V/s [tail, main] slew limit on the motor command, a safety guard that the speed-rate limits keep inactive in normal runs (≤ 70 V/s seen); 0 = off",
        lo=0.0,
    )


@dataclass(frozen=True)
class ControlConfig:
    """Inner loop, 100 Hz: compensator τ = M̄ (μ − φ̂) (eq. 14 with nominal input gain)."""

    sample_time_s: float = spec(0.01, unit="s", lo=1e-4, hi=0.1)
    gamma1: Pair = spec((0.937, 2.128), unit="1/s² diag Γ1 [yaw, pitch]", lo=0.0, lo_open=True)
    gamma2: Pair = spec((1.671, 4.922), unit="1/s diag Γ2 [yaw, pitch]", lo=0.0, lo_open=True)
    input_gain_kgm2: Pair = spec((0.062, 0.065), unit="kg·m² diag M̄ [yaw, pitch]; [1, 1] = paper", lo=0.0, lo_open=True)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)


@dataclass(frozen=True)
class IlcConfig:
    """Outer loop, between trials (eq. 29-35 and beyond)."""

    law: str = spec("norm_optimal", choices=("p_type", "norm_optimal"))
    period_s: float = spec(0.1, unit="s (outer-loop sample period; multiple of Ts)", lo=1e-4, hi=1.0)
    learning_gain: Pair = spec((100.0, 100.0), unit="1/s² diag K of eq. 30 (p_type)", lo=0.0, hi=1e6)
    shift: int = spec(1, unit="samples from μ(i) to the error e(i+shift) it learns from; 1 = eq. 33-35", lo=1, hi=10)
    error_weight: float = spec(1.0, unit="Q of norm-optimal ILC", lo=1e-9, hi=1e9)
    learn_after_s: Pair = spec(
        (3.13, 0.0), unit="s [yaw, pitch]: error before this time has weight 0 (time-varying Q)", lo=0.0
    )
    change_weight: Pair = spec(
        (0.000995, 0.000219), unit="S of norm-optimal ILC (Δμ penalty) [yaw, pitch]", lo=1e-12, hi=1e9
    )
    q_filter_s: Pair = spec(
        (1.131, 0.2029), unit="s [yaw, pitch] (σ of zero-phase Gaussian Q-filter; 0 = off)", lo=0.0, hi=10.0
    )
    q_filter_steps: str = spec(
        "across",
        choices=("across", "split"),
        unit="across = one Q-filter over the trial; split = none across a step that follows a judged one "
        "(trial.step_bounds), so that step's feedforward is not smoothed into the seconds when the step "
        "before must stay settled (docs/design.md §6)",
    )
    initial_feedforward: str = spec("model_inverse", choices=("zero", "model_inverse"))
    saturation_aware: bool = spec(True)
    feedforward_limit: Pair = spec((20.0, 20.0), unit="rad/s² |μ| bound [yaw, pitch]", lo=0.0, lo_open=True)
    reject_margin: float = spec(0.05, unit="fraction over the best trial's error", lo=0.0, hi=10.0)
    max_saturation_share: float = spec(
        0.6,
        unit="fraction of a trial's samples with a saturated rotor (either) above which the trial is not learned from (normal runs ≤ 0.28; 1 = off)",
        lo=0.0,
        hi=1.0,
    )


@dataclass(frozen=True)
class ReferenceConfig:
    """Reference trajectories (section IV: square, 0.4 rad, 30 s, 50 %)."""

    kind: str = spec("square", choices=("square", "sine", "smoothed_square", "csv"))
    amplitude_rad: Pair = spec((0.4, 0.4), unit="rad [yaw, pitch]", lo=0.0, hi=1.5)
    offset_rad: Pair = spec((0.0, 0.0), unit="rad [yaw, pitch]", lo=-1.5, hi=1.5)
    period_s: float = spec(30.0, unit="s", lo=0.1, lo_open=True)
    duty: float = spec(0.5, unit="fraction high", lo=0.0, hi=1.0, lo_open=True)
    transition_s: Pair = spec(
        (4.651, 2.497), unit="s of a step's transition [yaw, pitch] (smoothed_square / learn_on feasible)", lo=0.0
    )
    transition_accel_fraction: Pair = spec(
        (0.0, 0.0),
        unit="fraction of transition_s [yaw, pitch] over which a step's speed rises, then holds; "
        "0 with transition_decel_fraction 0 = the quintic (docs/design.md §6)",
        lo=0.0,
        hi=1.0,
    )
    transition_decel_fraction: Pair = spec(
        (0.0, 0.0),
        unit="fraction of transition_s [yaw, pitch] over which a step's speed falls at its end",
        lo=0.0,
        hi=1.0,
    )
    start_transition_s: float = spec(
        6.0, unit="s quintic from the start pose to the reference (learn_on feasible)", lo=0.0
    )
    csv_file: str = spec("", unit="path, columns t_s,yaw_rad,pitch_rad (kind csv)")
    learn_on: str = spec("feasible", choices=("raw", "feasible"))


@dataclass(frozen=True)
class StepBound:
    """Minimum-time settling bound of one reference step (docs/design.md, minimum-time bounds)."""

    t_s: float = spec(0.0, unit="s, time of the step in the trial", lo=0.0)
    axis: str = spec("pitch", choices=("yaw", "pitch"))
    bound_s: float = spec(1.0, unit="s", lo=0.0, lo_open=True)


def _default_bounds() -> tuple[StepBound, ...]:
    return (StepBound(0.0, "pitch", 4.4), StepBound(15.0, "yaw", 2.2), StepBound(15.0, "pitch", 2.2))


@dataclass(frozen=True)
class TrialConfig:
    """One trial of the repeated experiment."""

    duration_s: float = spec(30.0, unit="s", lo=0.1, lo_open=True)
    initial_angles_rad: Pair = spec((0.4, -0.5), unit="rad [yaw, pitch]", lo=-3.0, hi=3.0)
    start: str = spec("rest", choices=("rest", "continue"))
    yaw_limit_rad: float = spec(2.0, unit="rad |yaw| soft limit → abort", lo=0.0, lo_open=True)
    pitch_limit_rad: float = spec(1.2, unit="rad |pitch| soft limit → abort", lo=0.0, lo_open=True)
    max_error_rad: Pair = spec(
        (1.0, 0.6),
        unit="rad [yaw, pitch]: |learning reference − angle| above this aborts the trial with a safe stop (normal runs stay under 0.51 / 0.33, robustness corners included)",
        lo=0.0,
        lo_open=True,
    )
    settle_band: float = spec(0.02, unit="fraction of the step", lo=0.0, lo_open=True, hi=0.5)
    step_bounds: tuple[StepBound, ...] = field(default_factory=_default_bounds)


@dataclass(frozen=True)
class HomeConfig:
    """Homing: before each trial the loop brings the rig to trial.initial_angles_rad and holds it there."""

    max_s: float = spec(
        0.0,
        unit="s homing may take; then the trial starts from where the rig is, and the log says so (0 = off: no homing)",
        lo=0.0,
        hi=600.0,
    )
    move_s: float = spec(3.0, unit="s of the quintic from where the rig is to the start pose", lo=0.0, hi=60.0)
    band_rad: Pair = spec(
        (0.01, 0.01), unit="rad [yaw, pitch]: |start pose − angle| that counts as there", lo=0.0, lo_open=True
    )
    settle_s: float = spec(1.0, unit="s the rig must stay within band_rad before the trial starts", lo=0.0, hi=60.0)


@dataclass(frozen=True)
class SettlePlanConfig:
    """Settle planning: the yaw μ around each yaw step planned on the rig model between trials (docs/design.md §6)."""

    after_trial: int = spec(
        0, unit="trials of the ordinary learning before the first plan (0 = off: no planning)", lo=0, hi=1000000
    )
    before_s: float = spec(3.0, unit="s before each yaw step where the plan may change μ", lo=0.0, hi=60.0)
    after_s: float = spec(6.0, unit="s after each yaw step where the plan may change μ", lo=0.0, lo_open=True, hi=60.0)
    piece_s: float = spec(
        0.2, unit="s μ is held per planned value (a multiple of ilc.period_s)", lo=0.0, lo_open=True, hi=5.0
    )
    horizon_s: float = spec(
        1.0,
        unit="s after a window's last piece that its residual still reads, at most to the next yaw step "
        "(the plan sees what its last pieces do after the window)",
        lo=0.0,
        hi=60.0,
    )
    settle_s: float = spec(
        3.0, unit="s after a step from which yaw is planned to hold its final value", lo=0.0, lo_open=True, hi=60.0
    )
    move_weight: float = spec(0.3, unit="weight of |yaw − learning reference| before settle_s", lo=0.0)
    hold_weight: float = spec(8.0, unit="weight of |yaw − final value| from settle_s", lo=0.0)
    overshoot_weight: float = spec(
        0.0,
        unit="weight of yaw past the step's final value, in the step's direction, from the step to the window's end (0 = off)",
        lo=0.0,
    )
    pitch_weight: float = spec(3.0, unit="weight of |pitch − learning reference| in the windows", lo=0.0)
    change_weight: float = spec(0.02, unit="weight of the planned change of μ (rad/s²)", lo=0.0)
    damping: float = spec(
        30.0, unit="initial Levenberg–Marquardt λ (raised ×4 when a step does not help)", lo=0.0, lo_open=True
    )
    probe_rad_s2: float = spec(0.1, unit="rad/s² of the central differences", lo=0.0, lo_open=True, hi=10.0)
    iterations: int = spec(
        1, unit="Levenberg–Marquardt steps per plan on the model, each with a new Jacobian", lo=1, hi=20
    )
    trust_margin: float = spec(
        0.0,
        unit="fraction by which a trial's measured cost may exceed the cost the plan before predicted for it for the next plan to take settle_plan.iterations steps; a first plan, or one after a miss, takes one (0 = off: always iterations)",
        lo=0.0,
        hi=10.0,
    )
    bias_memory: float = spec(
        0.5, unit="fraction of the previous model error kept (0 = the last trial's only)", lo=0.0, hi=0.99
    )
    reject_margin: float = spec(
        0.25,
        unit="fraction by which a planned trial's settling ratios (summed worst per step) may exceed the kept trial's before its windows are dropped for the kept ones",
        lo=0.0,
        hi=10.0,
    )
    max_rejections: int = spec(
        3,
        unit="plans in a row dropped so before planning stops for the run (the model is not this rig's)",
        lo=1,
        hi=1000,
    )
    workers: int = spec(2, unit="processes that simulate the model (the loop's core is not one of them)", lo=1, hi=64)


@dataclass(frozen=True)
class BusConfig:
    """The CAN bus to the I/O node (python-can), and the protocol from the DBC."""

    interface: str = spec(
        "remote", unit="python-can interface: socketcan (lab PC), remote (loopback hub), virtual (one process)"
    )
    channel: str = spec("ws://127.0.0.1:54701/", unit="python-can channel: can0, vcan0, or the hub's ws:// address")
    interface_options: dict = spec({}, unit="extra keyword arguments for can.Bus (e.g. bitrate: 1000000)")
    dbc_file: str = spec("trms.dbc", unit="path, relative to this config file")
    receive_timeout_s: float = spec(
        0.008,
        unit="s to wait for the measurement frames of a cycle (real time; leaves 2 ms of the 10 ms cycle)",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    frame_age_limit_s: Pair = spec(
        (0.008, 0.008),
        unit="s [MEAS_ANGLES, MEAS_ROTOR], real time: SYNC sent → frame received; an older frame is stale, never used (≤ receive_timeout_s; heartbeats: node_heartbeat_timeout_s)",
        lo=0.0,
        lo_open=True,
        hi=1.0,
    )
    lockstep_timeout_s: float = spec(2.0, unit="s to wait for the node in lockstep mode", lo=0.0, lo_open=True, hi=60.0)
    send_timeout_s: float = spec(0.001, unit="s a send may block before it is counted as failed", lo=0.0, hi=0.1)
    heartbeat_period_s: float = spec(
        0.0,
        unit="s between controller heartbeats; 0 = HB_CONTROLLER's GenMsgCycleTime in the DBC (a node supervises it against that)",
        lo=0.0,
        hi=10.0,
    )
    reset_ack_timeout_s: float = spec(
        0.5,
        unit="s to wait for EMU_RESET_ACK before a trial (emulation); none then: warned once, not awaited again (a real node ignores EMU_RESET); 0 = never wait",
        lo=0.0,
        hi=60.0,
    )
    node_wait_s: float = spec(5.0, unit="s to wait for the I/O node's heartbeat at start", lo=0.1, hi=600.0)
    measurement_hold_cycles: int = spec(
        2,
        unit="cycles a missing/invalid measurement is held (flagged); one more in a row is a fault → 0 V",
        lo=0,
        hi=100,
    )
    node_heartbeat_timeout_s: float = spec(
        0.35, unit="s without a valid node heartbeat → fault (node gone)", lo=0.05, hi=60.0
    )
    max_lost_frames: int = spec(2, unit="frames a counter may skip and still be OK_SOME_LOST", lo=0, hi=14)
    e2e_window_cycles: int = spec(
        20, unit="cycles in each measurement frame kind's E2E window (AUTOSAR E2E_SM style)", lo=1, hi=64
    )
    e2e_max_errors: int = spec(
        5,
        unit="cycles without a usable frame of a kind within the window; more → that kind is invalid → fault (catches intermittent loss that never reaches measurement_hold_cycles in a row)",
        lo=0,
        hi=64,
    )
    e2e_min_ok: int = spec(
        1,
        unit="usable cycles within the window before a kind is valid (arming needs both measurement kinds valid)",
        lo=1,
        hi=64,
    )


@dataclass(frozen=True)
class FaultConfig:
    """One fault the emulator injects (hil/)."""

    kind: str = spec(
        "drop",
        choices=(
            "drop",
            "delay",
            "duplicate",
            "reorder",
            "corrupt_crc",
            "stale_counter",
            "bad_value",
            "nan_value",
            "reboot",
            "silence",
            "deaf",
            "reject_next",
            "early_timeout",
            "no_boot_latch",
            "counter_lax",
        ),
        unit="deaf: the node ignores commands (its own timeout then zeroes the outputs); reject_next: it also "
        "rejects the valid command after each rejected one; early_timeout: its command timeout is one cycle "
        "short; no_boot_latch: it arms without a Disarmed command after its boot; counter_lax: it accepts "
        "any CMD counter step but a repeat",
    )
    frame: str = spec("angles", choices=("angles", "rotor", "heartbeat", "measurements"))
    at_cycle: int = spec(100, unit="first SYNC cycle affected", lo=0)
    count: int = spec(1, unit="consecutive cycles affected (burst)", lo=1)
    every: int = spec(0, unit="repeat period in cycles (0 = once)", lo=0)
    probability: float = spec(0.0, unit="> 0: random instead of at_cycle, per cycle", lo=0.0, hi=1.0)
    delay_s: float = spec(0.02, unit="s (kind delay)", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class EmulatorConfig:
    """The plant emulator acting as the CAN I/O node (hil/)."""

    mode: str = spec(
        "lockstep",
        choices=("lockstep", "realtime"),
        unit="lockstep: one Ts per SYNC; realtime: wall clock, plant at integration_rate_hz",
    )
    hub_port: int = spec(54701, unit="TCP port of the loopback hub on 127.0.0.1", lo=1024, hi=65535)
    heartbeat_period_s: float = spec(0.1, unit="s between node heartbeats", lo=0.01, hi=10.0)
    sched_priority: int = spec(
        70,
        unit="SCHED_FIFO priority of the emulator and the hub in realtime mode, below the controller's loop.sched_priority (0 = leave SCHED_OTHER); memory locked and collections held between trials as for the loop",
        lo=0,
        hi=99,
    )
    faults: tuple[FaultConfig, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class LogConfig:
    """MCAP logging (``--log``; ``serve`` logs to its LogsDirectory)."""

    on_error: str = spec(
        "continue", choices=("continue", "stop"), unit="disk full / I/O error: continue without log, or safe stop"
    )
    queue_size: int = spec(
        8192, unit="records buffered for the writer thread (full → dropped and counted)", lo=64, hi=1_000_000
    )
    flush_period_s: float = spec(1.0, unit="s between chunk flushes: the most a killed process loses", lo=0.05, hi=10.0)


@dataclass(frozen=True)
class LoopConfig:
    """The real-time loop of ``run`` and ``serve`` (the rate is control.sample_time_s)."""

    overrun_limit: int = spec(5, unit="overruns within overrun_window_s → safe stop", lo=1, hi=100000)
    overrun_window_s: float = spec(1.0, unit="s", lo=0.01, hi=3600.0)
    grace_s: float = spec(1.0, unit="s after start in which overruns are counted but never stop", lo=0.0, hi=600.0)
    spin_us: float = spec(
        100.0,
        unit="µs before each deadline spent spinning instead of sleeping (hides the kernel's wake-up latency; 0 = sleep only)",
        lo=0.0,
        hi=5000.0,
    )
    pause_s: float = spec(
        2.0, unit="s between trials (0 V, node disarmed; the ILC update runs here)", lo=0.0, hi=3600.0
    )
    warmup_s: float = spec(
        0.3,
        unit="s of disarmed 0 V cycles before the first trial of a run: the link proves itself (E2E windows valid, start-up transients of the processes over) before anything is armed",
        lo=0.0,
        hi=60.0,
    )
    safe_stop_ramp_s: float = spec(0.5, unit="s to ramp the voltages to 0 on a safe stop", lo=0.0, hi=10.0)
    sched_priority: int = spec(
        80, unit="SCHED_FIFO priority of the control thread (0 = leave SCHED_OTHER)", lo=0, hi=99
    )
    lock_memory: bool = spec(True, unit="mlockall(MCL_CURRENT | MCL_FUTURE) after start-up")
    timer_slack_ns: int = spec(
        1, unit="ns prctl(PR_SET_TIMERSLACK) of the control thread (0 = leave)", lo=0, hi=1_000_000
    )
    cpu_dma_latency_us: int = spec(
        -1, unit="µs to hold /dev/cpu_dma_latency at while running (-1 = off)", lo=-1, hi=10000
    )
    cpu: int = spec(
        -1,
        unit="CPU the control thread is pinned to; the process's other threads go to the other CPUs (-1 = leave)",
        lo=-1,
        hi=1023,
    )
    gil_switch_interval_s: float = spec(
        0.0005, unit="s sys.setswitchinterval: longest the log thread can hold the GIL", lo=1e-5, hi=0.1
    )


@dataclass(frozen=True)
class ServiceConfig:
    """``trms-rt serve``: where state, logs and the control socket live."""

    state_dir: str = spec("", unit="learned feedforward; empty = $STATE_DIRECTORY (systemd) or ./state")
    log_dir: str = spec("", unit="MCAP logs; empty = $LOGS_DIRECTORY (systemd) or ./logs")
    control_socket: str = spec(
        "", unit="Unix socket of `trms-rt ctl`; empty = $RUNTIME_DIRECTORY/control.sock or /run/trms-rt/control.sock"
    )
    socket_mode: str = spec("0660", choices=("0600", "0660"), unit="permission bits of the control socket")


@dataclass(frozen=True)
class NodeCheckConfig:
    """``trms-rt node-check``: the conformance check of an I/O node (docs/protocol.md)."""

    test_voltage_V: float = spec(
        0.5, unit="V: the only non-zero voltage the check commands, both rotors forward (at most 1 V)", lo=0.05, hi=1.0
    )


@dataclass(frozen=True)
class Config:
    """The whole trms-rt configuration."""

    control: ControlConfig = field(default_factory=ControlConfig)
    ilc: IlcConfig = field(default_factory=IlcConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)
    home: HomeConfig = field(default_factory=HomeConfig)
    settle_plan: SettlePlanConfig = field(default_factory=SettlePlanConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    log: LogConfig = field(default_factory=LogConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    node_check: NodeCheckConfig = field(default_factory=NodeCheckConfig)
    source: str = field(default="<defaults>", compare=False)


def describe(meta: dict[str, Any], kind: str) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(meta["choices"])
    parts = [kind]
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None:
        parts.append(("> " if meta.get("lo_open") else ">= ") + f"{lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:g}")
    unit = meta.get("unit")
    return " ".join(parts) + (f" [{unit}]" if unit else "")


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters: a message never echoes a whole file."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
