"""Fit the rig's robustness knobs from logged runs by equation error; pure (arrays in, fit out).

Every logged cycle holds the angles, the rotor speeds and the voltages sent. Derivatives come
from a Savitzky-Golay filter (cubic, ``window`` samples), and the model's equations, evaluated
on the measured signals, are linear in the unknown scales:

* rotors: ω̇ = (k_c u(t − D) − k_v ω − b|ω|ω) / (s_r J_r), for both rotors with one
  ``rotor_inertia_scale`` s_r, and the total delay D (command → measured speed) chosen by the
  best fit on a grid of whole substeps;
* beam (eq. 3–10): s_J (M q̈ + C q̇) = s_F (τ_F+ + s_R τ_F−) + τ_reaction(ω̇) − s_f friction − k_c
  (yaw + offset) − G for ``inertia_scale`` s_J, ``thrust_scale`` s_F, ``reverse_thrust_scale``
  s_R (τ_F− is the thrust of a rotor turning backwards), ``friction_scale`` s_f and the cable
  stiffness k_c, yaw and pitch rows stacked; s_R and k_c only when the data excites them (the
  tail in reverse for 2 s, yaw over 0.3 rad), else they stay nominal. M̄ follows from s_J.

Both are ordinary least squares; the 95 % intervals come from the residual variance. The split
of D into actuation and measurement delay is not observable from commands and measurements
alone: the measurement delay is reported as D minus the configured actuation delay.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from trms_rt.config import PlantConfig
from trms_rt.control.controller import nominal_plant
from trms_rt.control.model import derive_parameters
from trms_rt.errors import IdentifyError

Z95 = 1.96
REVERSE_MIN_SPEED_RAD_S = 100.0  # tail speeds below −this count as running in reverse
MIN_EXCITED_SAMPLES = 200  # samples (2 s at 100 Hz) of reverse tail before its thrust is fitted
MIN_CABLE_YAW_SPAN_RAD = 0.3  # yaw range before the cable stiffness is fitted
MIN_ROTOR_ACCEL_SPAN_RAD_S2 = 50.0  # rotor accelerations must span this for a fit (a trial spans > 1000)
# a fitted knob outside these ranges is not a rig but a fit gone wrong (the config's own ranges)
PLAUSIBLE = {
    "inertia_scale": (0.1, 10.0),
    "thrust_scale": (0.1, 10.0),
    "rotor_inertia_scale": (0.1, 10.0),
    "friction_scale": (0.0, 10.0),
    "reverse_thrust_scale": (0.1, 10.0),
}


@dataclass(frozen=True)
class LoggedRun:
    """One logged trial: sample period ``ts_s`` and per-cycle arrays, shape (n,) each."""

    ts_s: float
    yaw_rad: np.ndarray
    pitch_rad: np.ndarray
    omega_tail_rad_s: np.ndarray
    omega_main_rad_s: np.ndarray
    u_tail_V: np.ndarray
    u_main_V: np.ndarray


@dataclass(frozen=True)
class Estimate:
    """One fitted quantity with its 95 % interval."""

    value: float
    ci95: float  # half width

    def __str__(self) -> str:
        return f"{self.value:.4g} ± {self.ci95:.2g}"


@dataclass(frozen=True)
class RigFit:
    """What :func:`fit_rig` found; ``rms_*`` are the equation residuals with the nominal and the fitted plant."""

    inertia_scale: Estimate
    thrust_scale: Estimate
    rotor_inertia_scale: Estimate
    total_delay_s: float
    measurement_delay_s: float
    samples: int
    rms_rotor_nominal: float  # rad/s², rotor equation residual
    rms_rotor_fitted: float
    rms_beam_nominal: float  # kg·m²·rad/s² (M q̈ + C q̇), beam equation residual
    rms_beam_fitted: float
    friction_scale: Estimate = Estimate(1.0, 0.0)
    reverse_thrust_scale: Estimate = Estimate(1.0, 0.0)  # held at 1 unless ``reverse_excited``
    cable_stiffness_Nm_per_rad: Estimate | None = None  # None: yaw did not span enough to fit it
    input_gain_kgm2: tuple[float, float] = (0.0, 0.0)  # M̄ [yaw, pitch] of this rig: s_J × nominal M at pitch 0
    reverse_excited: bool = False

    def overlay(self) -> dict[str, dict[str, object]]:
        """The config overlay (``plant:`` keys) that makes the simulated rig this one."""
        plant: dict[str, object] = {
            "inertia_scale": round(self.inertia_scale.value, 4),
            "thrust_scale": round(self.thrust_scale.value, 4),
            "rotor_inertia_scale": round(self.rotor_inertia_scale.value, 4),
            "friction_scale": round(max(0.0, self.friction_scale.value), 4),
        }
        if self.reverse_excited:
            plant["reverse_thrust_scale"] = round(self.reverse_thrust_scale.value, 4)
        if self.cable_stiffness_Nm_per_rad is not None:
            plant["cable_stiffness_Nm_per_rad"] = float(f"{max(0.0, self.cable_stiffness_Nm_per_rad.value):.4g}")
        plant["sensing"] = {"measurement_delay_s": round(self.measurement_delay_s, 4)}
        return {"plant": plant}


def _derivatives(x: np.ndarray, ts_s: float, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from scipy.signal import savgol_filter

    return (
        savgol_filter(x, window, 3),
        savgol_filter(x, window, 3, deriv=1, delta=ts_s),
        savgol_filter(x, window, 3, deriv=2, delta=ts_s),
    )


def _ols(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least squares y ≈ a @ θ: θ, the 95 % half widths, the residual RMS."""
    theta, *_ = np.linalg.lstsq(a, y, rcond=None)
    r = y - a @ theta
    dof = max(1, len(y) - a.shape[1])
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(a.T @ a)
    return theta, Z95 * np.sqrt(np.diag(cov)), math.sqrt(float(r @ r) / len(y))


def _shifted(u: np.ndarray, delay_s: float, ts_s: float) -> np.ndarray:
    """``u`` held (ZOH) and seen ``delay_s`` later: u(t − delay), linear between samples of the hold."""
    whole, frac = divmod(delay_s / ts_s, 1.0)
    k = int(whole)
    held = np.concatenate([np.zeros(k + 1), u])[: len(u) + 1]
    return (1.0 - frac) * held[1:] + frac * held[:-1]


def _rotor_rows(p: Any, sig: list, delay_s: float, trim: int) -> tuple[np.ndarray, np.ndarray]:
    """(k_c u(t − D) − k_v ω − b|ω|ω) / J0 and ω̇ of both rotors of every run, stacked."""
    xs, ys = [], []
    for run, w, _ in sig:
        for i, (r, u) in enumerate(zip((p.tail, p.main), (run.u_tail_V, run.u_main_V))):
            kc = r.torque_constant * r.input_gain / r.resistance_ohm
            kv = r.torque_constant * r.back_emf / r.resistance_ohm + r.viscous
            om, omd = w[i][0][trim:-trim], w[i][1][trim:-trim]
            # u(k) acts from sample k on (zero-order hold): at sample times the derivative sees
            # it half a period later than the physical delay
            rhs = kc * _shifted(u, delay_s + run.ts_s / 2, run.ts_s)[trim:-trim] - kv * om - r.drag * np.abs(om) * om
            xs.append(rhs / r.inertia_kgm2)
            ys.append(omd)
    return np.concatenate(xs), np.concatenate(ys)


def _fit_rotors(
    p: Any, signals: list, narrow: list, trim: int, max_delay_s: float
) -> tuple[int, Estimate, float, float]:
    """Delay (ms), rotor-inertia scale and the rotor equations' RMS error at nominal and fitted.

    ω̇ = (1/s_r) x for the delay that fits best (1 ms grid; the wide window is steadier there),
    then the slope again from the narrow window, which flattens the transients less.
    """
    fits = []
    for d_ms in range(0, int(round(max_delay_s * 1000)) + 1):
        x, y = _rotor_rows(p, signals, d_ms / 1000.0, trim)
        fits.append((_ols(x[:, None], y)[2], d_ms))
    d_ms = min(fits)[1]
    x, y = _rotor_rows(p, narrow, d_ms / 1000.0, trim)
    if not np.all(np.isfinite(x)) or float(np.ptp(y)) < MIN_ROTOR_ACCEL_SPAN_RAD_S2:
        raise IdentifyError(
            "the rotors hardly changed speed in these logs (nothing to fit); log trials from rest "
            "or `trms-rt experiment ident`, with the rotors driven"
        )
    theta_r, ci_r, rms_rotor = _ols(x[:, None], y)
    inv_s, inv_ci = float(theta_r[0]), float(ci_r[0])
    rms_rotor_nominal = math.sqrt(float(np.mean((y - x) ** 2)))
    return d_ms, Estimate(1.0 / inv_s, inv_ci / inv_s**2), rms_rotor_nominal, float(rms_rotor)


def _smoothed(runs: list[LoggedRun], window: int, rotor_window: int) -> tuple[list[tuple], list[tuple]]:
    """Per run (run, rotor speeds' derivatives, angles' derivatives), Savitzky-Golay: over ``window``,
    and again with the rotor speeds over the narrower ``rotor_window`` (it flattens their fast
    transients less); the angles are smoothed once, for both.
    """
    wide, narrow = [], []
    for run in runs:
        speeds = (run.omega_tail_rad_s, run.omega_main_rad_s)
        q = [_derivatives(x, run.ts_s, window) for x in (run.yaw_rad, run.pitch_rad)]
        wide.append((run, [_derivatives(x, run.ts_s, window) for x in speeds], q))
        narrow.append((run, [_derivatives(x, run.ts_s, rotor_window) for x in speeds], q))
    return wide, narrow


def _check_runs(runs: list[LoggedRun], trim: int, window: int) -> None:
    """IdentifyError unless every run is finite, of one length and longer than the filter's edges."""
    if not runs:
        raise IdentifyError("no runs to fit")
    for k, run in enumerate(runs):
        arrays = (run.yaw_rad, run.pitch_rad, run.omega_tail_rad_s, run.omega_main_rad_s, run.u_tail_V, run.u_main_V)
        if not all(np.all(np.isfinite(a)) for a in arrays) or len({len(a) for a in arrays}) != 1:
            raise IdentifyError(f"run {k + 1}: its arrays must be finite and of one length")
        if len(run.yaw_rad) <= 2 * trim + window:
            raise IdentifyError(f"run {k + 1}: {len(run.yaw_rad)} samples; give at least {2 * trim + window + 1}")


def _beam_rows(p: Any, w: list, q: list, trim: int) -> tuple[np.ndarray, np.ndarray]:
    """Regressors and dependent side of the yaw and pitch equations of one run, stacked.

    M q̈ + C q̇ = (τ_reaction − G + s_F τ_F+ + s_F s_R τ_F− − s_f friction − k_c (yaw + offset)) / s_J,
    linear in θ = (1, s_F, s_F s_R, s_f, k_c) / s_J. ``w`` and ``q`` are the (value, derivative,
    ...) tuples of the rotor speeds and the angles.
    """
    yaw, wy, ay = (v[trim:-trim] for v in q[0])
    pitch, wp, ap = (v[trim:-trim] for v in q[1])
    wt, wdt = w[0][0][trim:-trim], w[0][1][trim:-trim]
    wm, wdm = w[1][0][trim:-trim], w[1][1][trim:-trim]
    c, sn = np.cos(pitch), np.sin(pitch)
    a1, a2 = p.m_T1 * p.l_T1, p.m_T2 * p.l_T2
    hh = p.h * p.h * (p.m_T1 + p.m_T2) + p.J3
    m11 = p.J1 * c * c + p.J2 * sn * sn + hh
    m12 = p.h * (a1 * sn - a2 * c)
    m22 = np.full_like(c, p.J1 + p.J2)
    cs = (p.J2 - p.J1) * sn * c
    if p.coriolis == "christoffel":
        cq1 = 2.0 * cs * wp * wy + p.h * (a1 * c + a2 * sn) * wp * wp
    else:
        cq1 = 2.0 * cs * wp * wy + p.h * a1 * c * wp
    cq2 = -cs * wy * wy
    fh_pos = np.where(wt >= 0, p.tail.thrust_pos * wt * wt, 0.0)
    fh_neg = np.where(wt < 0, -p.tail.thrust_neg * wt * wt, 0.0)
    fv_pos = np.where(wm >= 0, p.main.thrust_pos * wm * wm, 0.0)
    fv_neg = np.where(wm < 0, -p.main.thrust_neg * wm * wm, 0.0)
    gyro = p.k_g * wy * c if p.gyroscopic == "yaw_rate" else 0.0
    fric_y = p.fric_yaw_visc * wy + p.fric_yaw_coul * np.sign(wy)
    fric_p = p.fric_pitch_visc * wp + p.fric_pitch_coul * np.sign(wp)
    # the inertia side (from q̈, the noisiest signal) is the dependent variable, so its noise
    # does not bias the slopes
    a_yaw = np.column_stack([p.k_m * wdm * c, p.l_t * fh_pos * c, p.l_t * fh_neg * c, -fric_y, -(yaw + p.cable_offset)])
    a_pitch = np.column_stack(
        [p.k_t * wdt - p.g * (a1 * c + a2 * sn), p.l_m * fv_pos + gyro * fv_pos, p.l_m * fv_neg + gyro * fv_neg]
        + [-fric_p, np.zeros_like(c)]
    )
    return np.vstack([a_yaw, a_pitch]), np.concatenate([m11 * ay + m12 * ap + cq1, m12 * ay + m22 * ap + cq2])


def _check_plausible(**found: float) -> None:
    """IdentifyError when a fitted scale is outside its :data:`PLAUSIBLE` range."""
    wrong = [f"{k} {v:.3g}" for k, v in found.items() if not PLAUSIBLE[k][0] <= v <= PLAUSIBLE[k][1]]
    if wrong:
        raise IdentifyError(
            f"the fit is not a plausible rig ({', '.join(wrong)}; each must be within the config's range): "
            "the logs excite the rig too little; log trials from rest or `trms-rt experiment ident`"
        )


def fit_rig(
    runs: list[LoggedRun],
    plant: PlantConfig,
    window: int = 15,
    rotor_window: int = 7,
    max_delay_s: float = 0.05,
    trim: int = 10,
    min_reverse_samples: int = MIN_EXCITED_SAMPLES,
    min_cable_span_rad: float = MIN_CABLE_YAW_SPAN_RAD,
) -> RigFit:
    """Fit inertia, thrust and rotor-inertia scales and the command → measurement delay.

    Parameters
    ----------
    runs : list of LoggedRun
        At least a few seconds with the rotors moving (a trial from rest is enough).
    plant : PlantConfig
        The nominal plant (its robustness knobs are ignored: they are what is fitted).
    window, rotor_window : int
        Savitzky-Golay windows for the angles and the rotor speeds, samples (odd): wider smooths
        the encoders' quantisation, narrower flattens the rotors' fast transients less.
    max_delay_s : float
        Largest total delay tried, s (grid of 1 ms).
    trim : int
        Samples dropped at each end of a run (the filter's edges).
    min_reverse_samples, min_cable_span_rad : optional
        Excitation below which the reverse thrust (samples of the tail faster than 100 rad/s
        backwards) and the cable (yaw range, rad) are held at nominal.

    Raises
    ------
    IdentifyError
        Runs that are not finite or too short, or that excite the rig too little for a fit.
    """
    _check_runs(runs, trim, window)
    p = derive_parameters(nominal_plant(plant))
    signals, narrow = _smoothed(runs, window, rotor_window)
    d_ms, rotor_scale, rms_rotor_nominal, rms_rotor = _fit_rotors(p, signals, narrow, trim, max_delay_s)

    # beam, yaw and pitch rows: M q̈ + C q̇ = (τ_reaction − G + s_F τ_F+ + s_F s_R τ_F− − s_f friction
    # − k_c (yaw + offset)) / s_J, linear in θ = (1, s_F, s_F s_R, s_f, k_c) / s_J
    rows = [_beam_rows(p, w, q, trim) for _, w, q in signals]
    a, yb = np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
    reverse_samples = sum(int(np.count_nonzero(w[0][0][trim:-trim] < -REVERSE_MIN_SPEED_RAD_S)) for _, w, _ in signals)
    yaw_all = np.concatenate([q[0][0][trim:-trim] for _, _, q in signals])
    # a regressor the data does not excite is held at its nominal value: the tail must run in
    # reverse for a while, and yaw must span a range, for the reverse thrust and the cable to show
    free = [True, True, reverse_samples >= min_reverse_samples, True, float(np.ptp(yaw_all)) >= min_cable_span_rad]
    nominal_theta = np.array([1.0, 1.0, 1.0, 1.0, p.cable_k])
    fixed = ~np.array(free)
    yf = yb - a[:, fixed] @ nominal_theta[fixed]  # held terms at their nominal coefficient (s_J = 1 there)
    theta_f, ci_f, rms_beam = _ols(a[:, free], yf)
    theta, ci = nominal_theta.copy(), np.zeros(5)
    theta[free], ci[free] = theta_f, ci_f
    inv_j = float(theta[0])
    if not math.isfinite(inv_j) or inv_j <= 0.0:
        raise IdentifyError(
            "the beam's equation gives no positive inertia (the angles hardly moved, or the logs are not "
            "of this rig); log trials from rest or `trms-rt experiment ident`"
        )
    s_j = 1.0 / inv_j

    def ratio(k: int) -> Estimate:
        """θ_k / θ_0 with its first-order interval."""
        v = float(theta[k]) * s_j
        return Estimate(v, math.hypot(float(ci[k]) * s_j, v * float(ci[0]) * s_j))

    s_f = ratio(1)
    rev = ratio(2)
    s_r = Estimate(rev.value / s_f.value, rev.ci95 / abs(s_f.value)) if free[2] else Estimate(1.0, 0.0)
    rms_beam_nominal = math.sqrt(float(np.mean((yb - a @ nominal_theta) ** 2)))
    total = d_ms / 1000.0
    _check_plausible(
        inertia_scale=s_j,
        thrust_scale=s_f.value,
        rotor_inertia_scale=rotor_scale.value,
        friction_scale=ratio(3).value,
        reverse_thrust_scale=s_r.value,
    )
    return RigFit(
        Estimate(s_j, float(ci[0]) * s_j * s_j),
        s_f,
        rotor_scale,
        total,
        max(0.0, total - plant.sensing.actuation_delay_s),
        len(yb),
        rms_rotor_nominal,
        rms_rotor,
        rms_beam_nominal,
        rms_beam,
        friction_scale=ratio(3),
        reverse_thrust_scale=s_r,
        cable_stiffness_Nm_per_rad=ratio(4) if free[4] else None,
        input_gain_kgm2=(s_j * (p.J1 + p.h * p.h * (p.m_T1 + p.m_T2) + p.J3), s_j * (p.J1 + p.J2)),
        reverse_excited=free[2],
    )


def replay_rms(
    runs: list[LoggedRun], plant: PlantConfig, total_delay_s: float, window_s: float = 1.0, rate_hz: float = 1000.0
) -> ReplayError:
    """RMS of (angles rad, rotor speeds rad/s) when ``plant`` replays the logged voltages, and per signal.

    Each run is cut into windows of ``window_s``; each window starts from the logged (smoothed)
    state and is integrated with the logged voltages, ``total_delay_s`` late, to its end. Short
    windows: yaw integrates any torque error, so a whole-run open-loop replay would measure drift.
    """
    from trms_rt.sim.plant import PlantState, advance

    p = derive_parameters(plant)
    err_q: list[float] = []
    err_w: list[float] = []
    for run in runs:
        q = [_derivatives(x, run.ts_s, 15) for x in (run.yaw_rad, run.pitch_rad)]
        substeps = round(rate_hz * run.ts_s)
        dt = 1.0 / rate_hz
        whole, part = divmod(round(total_delay_s * rate_hz), substeps)
        n = max(1, round(window_s / run.ts_s))
        u = list(zip(run.u_tail_V.tolist(), run.u_main_V.tolist()))
        for k0 in range(whole + 1, len(u) - n, n):
            s = PlantState(
                float(q[0][0][k0]),
                float(q[1][0][k0]),
                float(q[0][1][k0]),
                float(q[1][1][k0]),
                float(run.omega_tail_rad_s[k0]),
                float(run.omega_main_rad_s[k0]),
                0.0,
                0.0,
                0.0,
            )
            for k in range(k0, k0 + n):
                s = advance(p, s, u[k - whole - 1], u[k - whole], dt, substeps, part, False)
            end = k0 + n
            err_q += [s.yaw - float(run.yaw_rad[end]), s.pitch - float(run.pitch_rad[end])]
            err_w += [s.omega_tail - float(run.omega_tail_rad_s[end]), s.omega_main - float(run.omega_main_rad_s[end])]
    rms = lambda e: math.sqrt(sum(x * x for x in e) / len(e)) if e else float("nan")
    return ReplayError(rms(err_q), rms(err_w), rms(err_q[0::2]), rms(err_q[1::2]), rms(err_w[0::2]), rms(err_w[1::2]))


class ReplayError(NamedTuple):
    """RMS of a replay's window ends: angles rad and rotor speeds rad/s, together and each signal alone."""

    angles_rad: float
    speeds_rad_s: float
    yaw_rad: float
    pitch_rad: float
    tail_rad_s: float
    main_rad_s: float


# What a plant of the model's own structure replays to after the fit (the noise, the smoothing of the
# window's start state and the fit's statistics): 1.35x the worst of five such plants (scales, a delay;
# 90 s `experiment ident`, seed 3: yaw 0.0062, pitch 0.0073 rad, tail 1.25, main 1.18 rad/s). A fit that
# replays a signal worse does not explain it (docs/design.md, "Identifying a rig").
FITS_WITHIN = ReplayError(0.0, 0.0, 0.0085, 0.010, 1.7, 1.6)


def fit_verdict(after: ReplayError, floor: ReplayError = FITS_WITHIN) -> tuple[bool, list[str]]:
    """Whether the fitted model explains the logs, and for each signal that it does not, a sentence saying so.

    Pure: the replay error of the fitted plant against what a rig of the model's structure replays to.
    """
    words = []
    for name, unit, got, limit in (
        ("yaw", "rad", after.yaw_rad, floor.yaw_rad),
        ("pitch", "rad", after.pitch_rad, floor.pitch_rad),
        ("tail rotor speed", "rad/s", after.tail_rad_s, floor.tail_rad_s),
        ("main rotor speed", "rad/s", after.main_rad_s, floor.main_rad_s),
    ):
        if not got <= limit:  # NaN: nothing to replay is no fit either
            words.append(
                f"{name} replays to {got:.3g} {unit}, {got / limit:.1f}x what a rig of the model's structure "
                f"replays to ({limit:g} {unit})"
            )
    return not words, words


@dataclass(frozen=True)
class Identification:
    """A fit with its judgement: the replay error before (nominal) and after (fitted), and the verdict."""

    fit: RigFit
    fitted_plant: PlantConfig  # the config's plant with the fitted knobs
    before: ReplayError
    after: ReplayError
    fits: bool  # the model's structure explains the logs (:func:`fit_verdict`)
    misfits: list[str]  # a sentence per signal it does not explain

    @property
    def input_gain_scale(self) -> float:
        """How much larger this rig's M̄ is than the nominal one: inertia over thrust scale (eq. 14)."""
        return self.fit.inertia_scale.value / self.fit.thrust_scale.value


def identify_runs(runs: list[LoggedRun], plant: PlantConfig) -> Identification:
    """Fit ``runs`` against the nominal ``plant`` and judge the fit by replaying the logs on both."""
    fit = fit_rig(runs, plant)
    before = replay_rms(runs, plant, plant.sensing.actuation_delay_s + plant.sensing.measurement_delay_s)
    fitted = dataclasses.replace(
        plant,
        inertia_scale=fit.inertia_scale.value,
        thrust_scale=fit.thrust_scale.value,
        rotor_inertia_scale=fit.rotor_inertia_scale.value,
        friction_scale=max(0.0, fit.friction_scale.value),
        reverse_thrust_scale=fit.reverse_thrust_scale.value,
        cable_stiffness_Nm_per_rad=(
            plant.cable_stiffness_Nm_per_rad
            if fit.cable_stiffness_Nm_per_rad is None
            else max(0.0, fit.cable_stiffness_Nm_per_rad.value)
        ),
    )
    after = replay_rms(runs, fitted, fit.total_delay_s)
    fits, misfits = fit_verdict(after)
    return Identification(fit, fitted, before, after, fits, misfits)
