"""Frequency-domain string stability: sinusoidal leader sweeps in one batched rollout.

For each controller, B = n_frequencies platoons run at once, platoon b behind a leader whose
speed is v_eq + A_b sin(2 pi f_b t) (amplitude ramped in smoothly). After a warm-up, each
vehicle's acceleration is fitted by least squares on [cos, sin, 1] at the forcing frequency
over a common analysis window, which gives its amplitude and phase; the empirical gains are

- cumulative (head to vehicle i): |A_i(f)| / |A_0(f)|, vehicle 0 = the platoon leader;
- link (predecessor to vehicle i): |A_i(f)| / |A_{i-1}(f)|.

A platoon is called string stable when max_f of every link gain is <= 1 + tolerance
(L2 predecessor-follower string stability); the cumulative gain is reported too.

Analytic references (docs/string_stability.md): every controller here is, around equilibrium,
a linear law a = f_s ds + f_v dv + f_dv d(v_p - v) + f_a a_p[k - d], with
G(s) = (f_a s^2 e^{-s d h} + f_dv s + f_s) / (s^2 + (f_dv - f_v) s + f_s) in continuous time and,
for this simulator's ballistic update (X = P A, V = Q A, P = h^2 (z + 1) / (2 (z - 1)^2),
Q = h / (z - 1)), exactly G(z) = (f_s P + f_dv Q + f_a z^-d) / (1 + f_s P + (f_dv - f_v) Q).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mixedplatoon.engines.internal import simulate
from mixedplatoon.fileio import json_safe
from mixedplatoon.physics.idm import IDMParams, idm_equilibrium_gap, idm_preset
from mixedplatoon.physics.rollout import Controller, LeaderProfiles
from mixedplatoon.units import ACCEL_MAX_MPS2, ACCEL_MIN_MPS2, DT_S, TIME_GAP_S

FALLBACK_IDM = "seta-lane2-quickfit"
DEFAULT_TOLERANCE = 1e-3  # ~4x the IDM nonlinearity error at the default amplitude (docs)
DEFAULT_CONTROLLERS = ("ctg", "ctg-ff", "acc", "idm", "idm:treiber2000")
# Noise floor: a gain point counts only where the vehicle's (and, for a link gain, its
# predecessor's) amplitude is at least this fraction of the leader's. Far down the roll-off the
# response drops below the transient / rounding floor and the ratio of two tiny amplitudes means
# nothing (measured on the linear ACC law: error vs G(z) <= 1.8e-5 above 1e-4, 2e-3 at 1e-6).
MIN_RELATIVE_AMPLITUDE = 1e-4
# A fit residual above this fraction of the fundamental's rms means the response is not
# sinusoidal (a nonlinear, e.g. mode-switching, controller): the gains are then those of the
# fundamental (a describing function) and a note says so.
DISTORTION_NOTE = 0.1

ControllerSpec = str | IDMParams | Controller | Callable[[], Controller]


@dataclass(frozen=True)
class SweepConfig:
    """Leader sweep settings. Speed amplitude at f: min(speed_amplitude, accel_amplitude / w)."""

    f_min_hz: float = 0.01
    f_max_hz: float = 1.0
    n_frequencies: int = 25
    n_followers: int = 5
    speed_mps: float = 10.0  # equilibrium speed v_eq
    speed_amplitude_mps: float = 0.1
    accel_amplitude_mps2: float = 0.05
    warmup_s: float = 150.0
    ramp_s: float = 60.0  # amplitude ramp (raised cosine) at the start of the warm-up
    window_s: float | None = None  # analysis window; default max(100 s, 2 / f_min)
    dt_s: float = DT_S
    tolerance: float = DEFAULT_TOLERANCE

    def __post_init__(self):
        checks = [
            (0 < self.f_min_hz <= self.f_max_hz, "need 0 < f_min_hz <= f_max_hz"),
            (self.f_max_hz < 0.5 / self.dt_s, f"f_max_hz must be below Nyquist {0.5 / self.dt_s}"),
            (self.n_frequencies >= 1, "n_frequencies must be >= 1"),
            (self.n_followers >= 1, "n_followers must be >= 1"),
            (self.speed_mps > 0, "speed_mps must be > 0"),
            (self.speed_amplitude_mps > 0 and self.accel_amplitude_mps2 > 0,
             "amplitudes must be > 0"),
            (self.speed_amplitude_mps < self.speed_mps,
             "speed_amplitude_mps must be below speed_mps (the leader must not stop)"),
            (self.warmup_s >= self.ramp_s >= 0, "need warmup_s >= ramp_s >= 0"),
            (self.window_s is None or self.window_s > 0, "window_s must be > 0"),
            (self.tolerance >= 0, "tolerance must be >= 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"SweepConfig: {msg} (got {self})")

    @property
    def frequencies_hz(self) -> np.ndarray:
        if self.n_frequencies == 1:
            return np.array([self.f_min_hz])
        return np.geomspace(self.f_min_hz, self.f_max_hz, self.n_frequencies)

    @property
    def analysis_window_s(self) -> float:
        return self.window_s if self.window_s is not None else max(100.0, 2.0 / self.f_min_hz)

    @property
    def n_steps(self) -> int:
        return int(round((self.warmup_s + self.analysis_window_s) / self.dt_s)) + 2

    def speed_amplitudes(self) -> np.ndarray:
        w = 2 * np.pi * self.frequencies_hz
        return np.minimum(self.speed_amplitude_mps, self.accel_amplitude_mps2 / w)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["analysis_window_s"] = self.analysis_window_s
        d["frequencies_hz"] = self.frequencies_hz.tolist()
        return d


def sinusoidal_leaders(config: SweepConfig) -> LeaderProfiles:
    """One leader per frequency: v = v_eq + A_b r(t) sin(w_b t), r a raised-cosine ramp."""
    t = np.arange(config.n_steps) * config.dt_s
    ramp = np.ones_like(t)
    if config.ramp_s > 0:
        inside = t < config.ramp_s
        ramp[inside] = 0.5 * (1.0 - np.cos(np.pi * t[inside] / config.ramp_s))
    w = 2 * np.pi * config.frequencies_hz[:, None]
    speed = config.speed_mps + config.speed_amplitudes()[:, None] * ramp * np.sin(w * t)
    ids = [f"sine-{f:.4g}Hz" for f in config.frequencies_hz]
    return LeaderProfiles.from_speeds(list(speed), ids=ids, dt_s=config.dt_s)


def fit_sinusoid(signal: np.ndarray, frequencies_hz: np.ndarray, dt_s: float, start: int,
                 stop: int | None = None):
    """Least-squares fit y ~ c cos(w t) + s sin(w t) + d per platoon and vehicle.

    signal (B, T, V), one frequency per platoon; samples [start, stop) with t = k dt.
    Returns amplitude (B, V), phase (B, V) (y ~ R cos(w t + phase)) and the relative rms
    residual (B, V) (residual rms / (R / sqrt 2); small when the response is a clean sinusoid).
    """
    y = np.asarray(signal, dtype=float)[:, start:stop]
    k = np.arange(start, start + y.shape[1])
    wt = 2 * np.pi * np.asarray(frequencies_hz)[:, None] * (k * dt_s)[None, :]
    phi = np.stack([np.cos(wt), np.sin(wt), np.ones_like(wt)], axis=-1)  # (B, K, 3)
    normal = np.einsum("bkp,bkq->bpq", phi, phi)
    rhs = np.einsum("bkp,bkv->bpv", phi, y)
    coef = np.linalg.solve(normal, rhs)  # (B, 3, V)
    fit = np.einsum("bkp,bpv->bkv", phi, coef)
    c, s = coef[:, 0], coef[:, 1]
    amp = np.hypot(c, s)
    rms = np.sqrt(np.mean((y - fit) ** 2, axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(amp > 0, rms / (amp / np.sqrt(2.0)), np.inf)
    return amp, np.arctan2(-s, c), rel


# ------------------------------------------------------------------------------ linear theory
@dataclass(frozen=True)
class LinearLaw:
    """a = f_s ds + f_v dv + f_dv d(v_p - v) + f_a a_p[k - d] around equilibrium.

    ff_delay_steps: d for followers whose predecessor is simulated; the platoon leader's
    acceleration is seen at the current step (d = 0) by follower 1 (physics.rollout).
    """

    f_s: float
    f_v: float
    f_dv: float
    f_a: float = 0.0
    ff_delay_steps: int = 1

    def continuous_gain(self, frequencies_hz, first_follower: bool = False, dt_s: float = DT_S):
        """|G(j w)| of the continuous-time law (the feed-forward delay as e^{-s d h})."""
        s = 2j * np.pi * np.asarray(frequencies_hz, dtype=float)
        d = 0 if first_follower else self.ff_delay_steps
        num = self.f_a * s**2 * np.exp(-s * d * dt_s) + self.f_dv * s + self.f_s
        return np.abs(num / (s**2 + (self.f_dv - self.f_v) * s + self.f_s))

    def discrete_gain(self, frequencies_hz, first_follower: bool = False, dt_s: float = DT_S):
        """|G(e^{j w h})| of the law in this simulator's exact ballistic discrete time."""
        z = np.exp(2j * np.pi * np.asarray(frequencies_hz, dtype=float) * dt_s)
        h = dt_s
        p = h * h * (z + 1) / (2 * (z - 1) ** 2)
        q = h / (z - 1)
        d = 0 if first_follower else self.ff_delay_steps
        num = self.f_s * p + self.f_dv * q + self.f_a * z ** (-d)
        return np.abs(num / (1 + self.f_s * p + (self.f_dv - self.f_v) * q))

    def link_gains(self, frequencies_hz, n_followers: int, discrete: bool = True,
                   dt_s: float = DT_S) -> np.ndarray:
        """(F, N) predecessor-to-vehicle gains of a homogeneous platoon."""
        fn = self.discrete_gain if discrete else self.continuous_gain
        first = fn(frequencies_hz, True, dt_s)
        rest = fn(frequencies_hz, False, dt_s)
        return np.stack([first] + [rest] * (n_followers - 1), axis=1)

    def peak(self, discrete: bool = True, dt_s: float = DT_S, f_min_hz: float = 1e-4,
             f_max_hz: float | None = None) -> tuple[float, float]:
        """(sup |G|, frequency) on a dense log grid (followers with a simulated predecessor)."""
        f = np.geomspace(f_min_hz, f_max_hz or 0.49 / dt_s, 20000)
        g = (self.discrete_gain if discrete else self.continuous_gain)(f, False, dt_s)
        i = int(np.argmax(g))
        return float(g[i]), float(f[i])


def idm_linearisation(params: IDMParams, speed_mps: float) -> LinearLaw:
    """Partial derivatives of IDM at equilibrium (s_e(v), v, dv = 0), as a LinearLaw.

    With s* = s0 + v T + v (v - v_p) / (2 sqrt(a b)) and S = s0 + v T:
    f_s = 2 a S^2 / s_e^3, f_v = -a delta v^(delta-1) / v0^delta - 2 a S T / s_e^2 (at fixed
    v_p - v), f_dv = a S v / (sqrt(a b) s_e^2) (derivative w.r.t. v_p - v).
    """
    v = float(speed_mps)
    a, b = float(params.max_accel_mps2), float(params.comfort_decel_mps2)
    v0, t_gap, s0 = float(params.desired_speed_mps), float(params.time_gap_s), float(
        params.min_gap_m)
    delta = float(params.delta)
    s_e = float(idm_equilibrium_gap(v, params))
    star = s0 + v * t_gap
    f_s = 2 * a * star**2 / s_e**3
    f_v = -a * delta * v ** (delta - 1) / v0**delta - 2 * a * star * t_gap / s_e**2
    f_dv = a * star * v / (np.sqrt(a * b) * s_e**2)
    return LinearLaw(f_s, f_v, f_dv)


def linear_law(controller, speed_mps: float | None = None) -> LinearLaw | None:
    """The LinearLaw of a known controller (ConstantTimeGap, MilanesACC, IDMParams), else None."""
    from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC

    if isinstance(controller, IDMParams):
        if speed_mps is None:
            raise ValueError("linear_law: IDM needs the equilibrium speed")
        return idm_linearisation(controller, speed_mps)
    if type(controller) is ConstantTimeGap:
        k_s, k_v = controller.spacing_gain, controller.speed_gain
        return LinearLaw(k_s, -k_s * TIME_GAP_S, k_v, controller.feedforward_gain, 1)
    if type(controller) is MilanesACC:
        k1, k2 = controller.gap_gain, controller.speed_gain
        return LinearLaw(k1, -k1 * controller.time_gap_s, k2)
    return None


# ------------------------------------------------------------------------------------ sweeps
@dataclass
class SweepResult:
    """Gains of one controller. Arrays over frequencies (F) and vehicles: amplitude/phase (F, V)
    include the leader (column 0); gain/link_gain (F, N) for followers 1..N."""

    name: str
    kind: str  # "cav" or "hdv"
    frequencies_hz: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    residual: np.ndarray
    gain: np.ndarray
    link_gain: np.ndarray
    collided: bool
    saturated: bool
    min_speed_mps: float
    analytic_link_gain: np.ndarray | None = None  # exact discrete linearisation, (F, N)
    analytic_continuous_link_gain: np.ndarray | None = None
    analytic_peak: tuple[float, float] | None = None  # (sup_f |G(z)|, f) over 1e-4 Hz..Nyquist
    notes: list[str] = field(default_factory=list)

    @property
    def n_followers(self) -> int:
        return self.gain.shape[1]

    @property
    def reliable(self) -> np.ndarray:
        """(F, N) gain points above the noise floor (|A_i / A_0| >= MIN_RELATIVE_AMPLITUDE)."""
        return np.isfinite(self.gain) & (self.gain >= MIN_RELATIVE_AMPLITUDE)

    @property
    def reliable_link(self) -> np.ndarray:
        """(F, N) link-gain points where the vehicle and its predecessor are above the floor."""
        pred = np.concatenate([np.ones((self.gain.shape[0], 1), dtype=bool),
                               self.reliable[:, :-1]], axis=1)
        return self.reliable & pred & np.isfinite(self.link_gain)

    def masked(self, which: str = "gain") -> np.ndarray:
        """gain or link_gain with unreliable points set to NaN."""
        arr = self.gain if which == "gain" else self.link_gain
        mask = self.reliable if which == "gain" else self.reliable_link
        return np.where(mask, arr, np.nan)


def resolve_spec(spec: ControllerSpec, idm_fallback: bool = True
                 ) -> tuple[str, Controller | IDMParams, list[str]]:
    """A controller spec -> (kind, controller or IDM parameters, notes).

    Strings: 'idm' (the calibrated preset, falling back to seta-lane2-quickfit with a note),
    'idm:<preset>', or a name of mixedplatoon.controllers.registry. IDMParams: an HDV platoon.
    A Controller instance is used as is; a class or zero-argument factory is called.
    """
    notes: list[str] = []
    if isinstance(spec, IDMParams):
        return "hdv", spec, notes
    if isinstance(spec, str):
        key = spec.strip().lower()
        if key == "idm" or key.startswith("idm:"):
            preset = key.partition(":")[2] or "calibrated"
            try:
                return "hdv", idm_preset(preset), notes
            except FileNotFoundError as exc:
                if not idm_fallback or preset not in ("calibrated", "default"):
                    raise
                notes.append(f"{exc}; used the '{FALLBACK_IDM}' preset (docs/spec.md §11.1 "
                             "pooled fit on set A lane 2) instead")
                return "hdv", idm_preset(FALLBACK_IDM), notes
        from mixedplatoon.controllers.registry import make_controller

        return "cav", make_controller(key), notes
    if not isinstance(spec, type) and callable(getattr(spec, "reset", None)) and callable(spec):
        return "cav", spec, notes
    if callable(spec):
        made = spec()
        if isinstance(made, IDMParams):
            return "hdv", made, notes
        if not (callable(made) and callable(getattr(made, "reset", None))):
            raise TypeError(f"controller factory {spec!r} returned {type(made).__name__}, "
                            "not a Controller (reset + __call__)")
        return "cav", made, notes
    raise TypeError(f"cannot use {spec!r} as a controller: give a registry name, 'idm[:preset]', "
                    "IDMParams, a Controller or a factory")


def frequency_sweep(spec: ControllerSpec, config: SweepConfig | None = None,
                    name: str | None = None, hdv_for_cav: IDMParams | None = None
                    ) -> SweepResult:
    """One batched rollout (one platoon per frequency) of a pure platoon of n_followers CAVs
    (or IDM HDVs) and its empirical gains."""
    cfg = config or SweepConfig()
    kind, ctrl, notes = resolve_spec(spec)
    label = name or (spec if isinstance(spec, str) else getattr(ctrl, "name", kind))
    leaders = sinusoidal_leaders(cfg)
    n = cfg.n_followers
    if kind == "hdv":
        hdv = ctrl
        topology, cav = "1" * n, None
    else:
        # only used for the initial spacing bookkeeping of HDVs (none here)
        hdv = hdv_for_cav or idm_preset("treiber2000")
        topology, cav = "0" * n, ctrl
    out = simulate(leaders, topology, cav, hdv)
    freqs = cfg.frequencies_hz
    start = int(round(cfg.warmup_s / cfg.dt_s))
    stop = out.accel.shape[1] - 1  # the last sample has no transition
    amp, phase, resid = fit_sinusoid(out.accel, freqs, cfg.dt_s, start, stop)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = amp[:, 1:] / amp[:, :1]
        link = amp[:, 1:] / amp[:, :-1]
    follower_accel = out.accel[:, :-1, 1:]
    saturated = bool(np.any(follower_accel >= ACCEL_MAX_MPS2 - 1e-9)
                     or np.any(follower_accel <= ACCEL_MIN_MPS2 + 1e-9))
    min_speed = float(out.speed[:, :, 1:].min())
    if saturated:
        notes.append("followers hit the acceleration bounds: the response is not linear")
    if min_speed <= 0:
        notes.append("followers stopped: the response is not linear")
    collided = bool(np.any(out.collision_step >= 0))
    if collided:
        notes.append("a collision occurred in the sweep")
    law = linear_law(ctrl, cfg.speed_mps) if kind == "hdv" else linear_law(ctrl)
    analytic = analytic_c = peak = None
    if law is not None:
        analytic = law.link_gains(freqs, n, True, cfg.dt_s)
        analytic_c = law.link_gains(freqs, n, False, cfg.dt_s)
        peak = law.peak(True, cfg.dt_s)
    result = SweepResult(str(label), kind, freqs, amp, phase, resid, gain, link, collided,
                         saturated, min_speed, analytic, analytic_c, peak, notes)
    dropped = int((~result.reliable_link).sum())
    if dropped:
        notes.append(f"{dropped} of {result.reliable.size} (frequency, vehicle) points are below "
                     f"the noise floor (amplitude < {MIN_RELATIVE_AMPLITUDE:g} x the leader's) and "
                     "are left out of the maxima")
    distortion = np.where(result.reliable, resid[:, 1:], 0.0)
    if distortion.max() > DISTORTION_NOTE:
        notes.append(f"the response is not sinusoidal (fit residual up to {distortion.max():.2f}"
                     " of the fundamental): a nonlinear controller; the gains are those of the "
                     "fundamental (describing function)")
    return result


def run_sweeps(controllers: Mapping[str, ControllerSpec] | Sequence[ControllerSpec] | None = None,
               config: SweepConfig | None = None) -> list[SweepResult]:
    """Sweeps for several controllers: a mapping name -> spec, or a sequence of specs (names)."""
    specs = DEFAULT_CONTROLLERS if controllers is None else controllers
    items = specs.items() if isinstance(specs, Mapping) else [
        (s if isinstance(s, str) else None, s) for s in specs]
    return [frequency_sweep(spec, config, name=nm) for nm, spec in items]


# ----------------------------------------------------------------------------------- outputs
def _nanmax(a) -> float:
    """max ignoring NaN; NaN when nothing is left (then every '<=' verdict is False)."""
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def _argmax_f(a, freqs) -> float:
    a = np.asarray(a, dtype=float)
    return float(freqs[int(np.nanargmax(a))]) if np.isfinite(a).any() else float("nan")


def summary_table(results: Sequence[SweepResult], tolerance: float = DEFAULT_TOLERANCE):
    """pandas table, one row per controller and follower: max over frequency of the cumulative
    and link gains (with the frequency), and the verdicts."""
    import pandas as pd

    rows = []
    for r in results:
        gains, links = r.masked("gain"), r.masked("link")
        platoon_stable = bool(_nanmax(links) <= 1 + tolerance)
        for i in range(r.n_followers):
            g, lg = gains[:, i], links[:, i]
            row = {
                "controller": r.name,
                "vehicle": i + 1,
                "max_gain": _nanmax(g),
                "f_max_gain_hz": _argmax_f(g, r.frequencies_hz),
                "max_link_gain": _nanmax(lg),
                "f_max_link_hz": _argmax_f(lg, r.frequencies_hz),
                "link_stable": bool(_nanmax(lg) <= 1 + tolerance),
                "head_to_tail_stable": bool(_nanmax(g) <= 1 + tolerance),
                "platoon_string_stable": platoon_stable,
            }
            if r.analytic_link_gain is not None:
                row["analytic_max_link_gain"] = float(np.max(r.analytic_link_gain[:, i]))
                row["max_abs_error_vs_analytic"] = _nanmax(np.abs(lg - r.analytic_link_gain[:, i]))
            rows.append(row)
    return pd.DataFrame(rows)


def gains_frame(results: Sequence[SweepResult]):
    """Long pandas table: controller, vehicle, frequency, amplitude, gains, phase lag."""
    import pandas as pd

    frames = []
    for r in results:
        f_count, n = r.gain.shape
        lag = np.rad2deg(np.angle(np.exp(1j * (r.phase[:, :-1] - r.phase[:, 1:]))))
        data = {
            "controller": r.name,
            "vehicle": np.tile(np.arange(1, n + 1), f_count),
            "frequency_hz": np.repeat(r.frequencies_hz, n),
            "accel_amplitude_mps2": r.amplitude[:, 1:].reshape(-1),
            "leader_accel_amplitude_mps2": np.repeat(r.amplitude[:, 0], n),
            "gain": r.gain.reshape(-1),
            "link_gain": r.link_gain.reshape(-1),
            "link_phase_lag_deg": lag.reshape(-1),
            "fit_residual": r.residual[:, 1:].reshape(-1),
            "reliable": r.reliable_link.reshape(-1),
        }
        for key, arr in (("analytic_link_gain", r.analytic_link_gain),
                         ("analytic_continuous_link_gain", r.analytic_continuous_link_gain)):
            data[key] = arr.reshape(-1) if arr is not None else np.nan
        frames.append(pd.DataFrame(data))
    return pd.concat(frames, ignore_index=True)


def _nanmax_rows(a: np.ndarray) -> np.ndarray:
    out = np.full(a.shape[0], np.nan)
    ok = np.isfinite(a).any(axis=1)
    out[ok] = np.nanmax(a[ok], axis=1)
    return out


def plot_gains(results: Sequence[SweepResult], path, per_vehicle_path=None, dpi: int = 120):
    """Figure 1: cumulative gain at the last vehicle and worst link gain vs frequency (log x),
    one line per controller (dashed: exact discrete linearisation). Figure 2 (optional): one
    panel per controller, a line per vehicle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mixedplatoon.fileio import atomic_path

    def save(fig, target):
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
        plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    for k, r in enumerate(results):
        colour = f"C{k % 10}"
        axes[0].plot(r.frequencies_hz, r.masked("gain")[:, -1], "o-", ms=3, color=colour,
                     label=f"{r.name} (vehicle {r.n_followers})")
        axes[1].plot(r.frequencies_hz, _nanmax_rows(r.masked("link")), "o-", ms=3, color=colour,
                     label=r.name)
        if r.analytic_link_gain is not None:
            axes[0].plot(r.frequencies_hz, np.prod(r.analytic_link_gain, axis=1), "--",
                         color=colour, lw=1)
            axes[1].plot(r.frequencies_hz, np.max(r.analytic_link_gain, axis=1), "--",
                         color=colour, lw=1)
    axes[0].set_yscale("log")
    for ax, title in zip(axes, ("|A_N / A_0| (last vehicle vs platoon leader)",
                                "max_i |A_i / A_(i-1)| (worst link)"), strict=True):
        ax.set_xscale("log")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("forcing frequency (Hz)")
        ax.set_ylabel("acceleration gain")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Frequency sweep (markers: simulation; dashed: exact discrete linearisation)")
    save(fig, path)
    if per_vehicle_path is not None:
        cols = min(3, len(results))
        rows = int(np.ceil(len(results) / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.5 * rows), squeeze=False,
                                 constrained_layout=True)
        for ax, r in zip(axes.flat, results, strict=False):
            for i in range(r.n_followers):
                ax.plot(r.frequencies_hz, r.masked("gain")[:, i], lw=1.2, label=f"veh {i + 1}")
            ax.set_xscale("log")
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_title(r.name)
            ax.set_xlabel("frequency (Hz)")
            ax.set_ylabel("|A_i / A_0|")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        for ax in list(axes.flat)[len(results):]:
            ax.set_visible(False)
        save(fig, per_vehicle_path)


def write_outputs(results: Sequence[SweepResult], out_dir, config: SweepConfig,
                  figures: bool = True) -> list[str]:
    """summary.csv, gains.csv, metrics.json (+ figures), each written atomically."""
    from pathlib import Path

    from mixedplatoon.fileio import atomic_write_text

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = summary_table(results, config.tolerance)
    atomic_write_text(out / "summary.csv", table.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(out / "gains.csv",
                      gains_frame(results).to_csv(index=False, float_format="%.6g"))
    payload = {
        "config": config.to_dict(),
        "definition": "string stable iff max over f and vehicles of |A_i/A_(i-1)| <= 1 + tol; "
                      "gain = |A_i/A_0| (vehicle 0 = platoon leader)",
        "controllers": [
            {
                "name": r.name,
                "kind": r.kind,
                "string_stable": bool(_nanmax(r.masked("link")) <= 1 + config.tolerance),
                "max_link_gain": json_safe(_nanmax(r.masked("link"))),
                "max_gain_last_vehicle": json_safe(_nanmax(r.masked("gain")[:, -1])),
                "collided": r.collided,
                "saturated": r.saturated,
                "min_speed_mps": r.min_speed_mps,
                "analytic_max_link_gain": (float(np.max(r.analytic_link_gain))
                                           if r.analytic_link_gain is not None else None),
                "analytic_sup_link_gain": r.analytic_peak[0] if r.analytic_peak else None,
                "analytic_sup_frequency_hz": r.analytic_peak[1] if r.analytic_peak else None,
                "notes": r.notes,
            }
            for r in results
        ],
        "vehicles": [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                      for k, v in row.items()} for row in table.to_dict(orient="records")],
    }
    atomic_write_text(out / "metrics.json", json.dumps(payload, indent=2, allow_nan=False))
    written = ["summary.csv", "gains.csv", "metrics.json"]
    if figures:
        plot_gains(results, out / "string_stability.png", out / "string_stability_vehicles.png")
        written += ["string_stability.png", "string_stability_vehicles.png"]
    return written


# ------------------------------------------------------------------------- report experiment
REPORT_CONTROLLERS = ("rl", "ctg", "ctg-ff", "acc", "cacc", "mpc", "idm")
TITLE = "String stability in the frequency domain (head-to-tail gain per vehicle)"


def run(out_dir, *, quick: bool = False, controllers=None, followers: int = 5,
        speed_mps: float = 10.0, f_min_hz: float = 0.01, f_max_hz: float = 1.0,
        n_frequencies: int | None = None, speed_amplitude_mps: float = 0.1,
        accel_amplitude_mps2: float = 0.05, warmup_s: float = 150.0,
        tolerance: float = DEFAULT_TOLERANCE, safety: bool = False, figures: bool = True,
        skip_missing: bool = False) -> dict:
    """The string-stability study: sweeps of the registry controllers (RL modules included) and
    the IDM platoon; writes the sweep files and an experiment-style metrics.json.

    It runs on the internal engine only (a frequency sweep is a property of the control law).
    ``safety`` adds each CAV controller wrapped in the SafetyFilter, labelled '<name>+safety'.
    ``n_frequencies`` defaults to 25 (quick: 8). A controller that cannot be built is an error,
    or with ``skip_missing`` skipped with a note.
    """
    import time
    from pathlib import Path

    from mixedplatoon.experiments import common

    t0 = time.perf_counter()
    if isinstance(controllers, str):
        controllers = controllers.split(",")
    wanted = [c.strip().lower() for c in (controllers or REPORT_CONTROLLERS)
              if c.strip() and c.strip().lower() != "field"]
    cav_names = [c for c in wanted if not c.startswith("idm")]
    if quick and controllers is None:
        cav_names = [c for c in cav_names if c != "mpc"]  # the QP sweep takes minutes
    harness = common.make_harness(cav_names, skip_missing=skip_missing)
    specs: dict[str, ControllerSpec] = {}
    for name in cav_names:
        if name not in harness.available:
            continue
        specs[name] = name
        if safety:
            from mixedplatoon.controllers.registry import make_controller
            from mixedplatoon.controllers.safety import SafetyFilter

            specs[f"{name}+safety"] = SafetyFilter(make_controller(name))
    specs.update({c: c for c in wanted if c.startswith("idm")})
    try:
        config = SweepConfig(f_min_hz=f_min_hz, f_max_hz=f_max_hz,
                             n_frequencies=n_frequencies or (8 if quick else 25),
                             n_followers=followers, speed_mps=speed_mps,
                             speed_amplitude_mps=speed_amplitude_mps,
                             accel_amplitude_mps2=accel_amplitude_mps2, warmup_s=warmup_s,
                             ramp_s=min(60.0, warmup_s), tolerance=tolerance)
    except ValueError as exc:
        raise common.ExperimentError(f"string stability: {exc}") from exc
    results = run_sweeps(specs, config)
    out = Path(out_dir)
    files = write_outputs(results, out / "sweep", config, figures=figures)
    table = summary_table(results, config.tolerance)
    rows = table[table["vehicle"] == followers].to_dict(orient="records")
    notes = list(harness.notes) + [
        f"{len(config.frequencies_hz)} frequencies {config.f_min_hz}-{config.f_max_hz} Hz, "
        f"{followers} followers at {config.speed_mps} m/s; gain = |A_i / A_0| by least squares "
        "on sin/cos at the forcing frequency; string stable iff every link gain <= 1 + "
        f"{config.tolerance}",
    ]
    if quick and controllers is None and "mpc" in wanted:
        notes.append("quick mode: mpc left out of the sweep (several minutes)")
    by_name = {r["controller"]: r for r in rows}
    rl = by_name.get("rl")
    beats = []
    if rl is not None:
        for name, row in by_name.items():
            if name != "rl" and row["max_gain"] < rl["max_gain"]:
                beats.append(f"{name}: max head-to-tail gain at vehicle {followers} "
                             f"{row['max_gain']:.3f} < rl {rl['max_gain']:.3f}")
    result = {
        "title": TITLE,
        "table": rows,
        "table_columns": ["controller", "vehicle", "max_gain", "f_max_gain_hz", "max_link_gain",
                          "f_max_link_hz", "platoon_string_stable"],
        "figures": [f"sweep/{f}" for f in files if f.endswith(".png")],
        "notes": notes,
        "skipped": dict(harness.skipped),
        "classical_beats_rl": beats,
        "comparisons": [],
        "quick": quick,
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    return common.write_outputs(out, "string_stability", result, table)
