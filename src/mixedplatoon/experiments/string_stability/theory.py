"""The exact discrete linearisation of a car-following law around equilibrium: the link
transfer function G(z) of this simulator's ballistic update (package docstring)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixedplatoon.arraytypes import ArrayLike
from mixedplatoon.physics.idm import IDMParams, idm_equilibrium_gap
from mixedplatoon.units import DT_S, TIME_GAP_S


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

    def continuous_gain(self, frequencies_hz: ArrayLike, first_follower: bool = False,
                        dt_s: float = DT_S) -> np.ndarray:
        """|G(j w)| of the continuous-time law (the feed-forward delay as e^{-s d h})."""
        s = 2j * np.pi * np.asarray(frequencies_hz, dtype=float)
        d = 0 if first_follower else self.ff_delay_steps
        num = self.f_a * s**2 * np.exp(-s * d * dt_s) + self.f_dv * s + self.f_s
        return np.abs(num / (s**2 + (self.f_dv - self.f_v) * s + self.f_s))

    def discrete_gain(self, frequencies_hz: ArrayLike, first_follower: bool = False,
                      dt_s: float = DT_S) -> np.ndarray:
        """|G(e^{j w h})| of the law in this simulator's exact ballistic discrete time."""
        z = np.exp(2j * np.pi * np.asarray(frequencies_hz, dtype=float) * dt_s)
        h = dt_s
        p = h * h * (z + 1) / (2 * (z - 1) ** 2)
        q = h / (z - 1)
        d = 0 if first_follower else self.ff_delay_steps
        num = self.f_s * p + self.f_dv * q + self.f_a * z ** (-d)
        return np.abs(num / (1 + self.f_s * p + (self.f_dv - self.f_v) * q))

    def link_gains(self, frequencies_hz: ArrayLike, n_followers: int, discrete: bool = True,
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


def linear_law(controller: object, speed_mps: float | None = None) -> LinearLaw | None:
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
