"""Frequency sweeps: the empirical gains against analytic transfer functions (exact discrete-time
and continuous-time linearisations), the estimator, spec resolution, outputs and the CLI."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mixedplatoon.cli import main
from mixedplatoon.controllers.linear import ConstantTimeGap, MilanesACC
from mixedplatoon.experiments.string_stability import (
    LinearLaw,
    SweepConfig,
    fit_sinusoid,
    frequency_sweep,
    idm_linearisation,
    linear_law,
    resolve_spec,
    run_sweeps,
    summary_table,
    write_outputs,
)
from mixedplatoon.experiments.string_stability import sweep as ss
from mixedplatoon.physics.idm import SETA_LANE2_QUICKFIT, TREIBER2000, idm_acceleration
from mixedplatoon.physics.idm import idm_equilibrium_gap as s_e

FREQS = dict(f_min_hz=0.02, f_max_hz=0.5, n_frequencies=6)
SMALL = SweepConfig(**FREQS, n_followers=2, warmup_s=100.0, ramp_s=40.0, window_s=100.0)


def test_fit_sinusoid_recovers_amplitude_and_phase():
    rng = np.random.default_rng(0)
    f = np.array([0.013, 0.21, 0.77])  # non-integer numbers of cycles in the window
    t = np.arange(3000) * 0.1
    amp = np.array([[0.3, 0.05], [1.2, 0.7], [0.01, 2.0]])
    ph = np.array([[0.4, -2.0], [1.0, 3.0], [-0.3, 0.0]])
    y = amp[:, None, :] * np.cos(2 * np.pi * f[:, None, None] * t[None, :, None] + ph[:, None, :])
    y += 0.5 + 1e-6 * rng.standard_normal(y.shape)
    a, p, res = fit_sinusoid(y, f, 0.1, 500)
    np.testing.assert_allclose(a, amp, rtol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (p - ph))), 0.0, atol=1e-3)
    assert res.max() < 1e-2


def test_continuous_ctg_gain_by_hand():
    # |G|^2 = (k_s^2 + k_v^2 w^2) / ((k_s - w^2)^2 + (k_v + k_s tau)^2 w^2), ctg: 0.2, 0.6, 1 s
    law = linear_law(ConstantTimeGap())
    w = 0.2
    hand = np.sqrt((0.04 + 0.36 * w**2) / ((0.2 - w**2) ** 2 + 0.64 * w**2))
    assert law.continuous_gain(w / (2 * np.pi)) == pytest.approx(hand, rel=1e-12)
    assert hand > 1  # k_s tau^2 + 2 k_v tau = 1.4 < 2: ctg amplifies at low frequency
    # the discrete gain tends to the continuous one as dt -> 0, and both to 1 at f -> 0
    f = np.array([0.03, 0.1])
    np.testing.assert_allclose(law.discrete_gain(f, dt_s=1e-4), law.continuous_gain(f),
                               rtol=1e-4)
    assert law.discrete_gain(1e-6) == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("params", [TREIBER2000, SETA_LANE2_QUICKFIT])
@pytest.mark.parametrize("v", [5.0, 10.0])
def test_idm_linearisation_matches_finite_differences(params, v):
    law = idm_linearisation(params, v)
    s = float(s_e(v, params))
    eps = 1e-5

    def acc(gap, speed, dv):  # dv = v_pred - v
        return float(idm_acceleration(speed, gap, speed + dv, params))

    assert acc(s, v, 0.0) == pytest.approx(0.0, abs=1e-10)  # it is an equilibrium
    assert law.f_s == pytest.approx((acc(s + eps, v, 0) - acc(s - eps, v, 0)) / (2 * eps),
                                    rel=1e-6)
    assert law.f_v == pytest.approx((acc(s, v + eps, 0) - acc(s, v - eps, 0)) / (2 * eps),
                                    rel=1e-6)
    assert law.f_dv == pytest.approx((acc(s, v, eps) - acc(s, v, -eps)) / (2 * eps), rel=1e-6)


def _check_against_theory(res, discrete_tol, continuous_tols):
    f = res.frequencies_hz
    assert res.reliable_link.all()
    np.testing.assert_allclose(res.link_gain, res.analytic_link_gain, atol=discrete_tol)
    for f_max, rel in continuous_tols:
        sel = f <= f_max
        np.testing.assert_allclose(res.link_gain[sel], res.analytic_continuous_link_gain[sel],
                                   rtol=rel)


def test_ctg_sweep_matches_transfer_functions():
    """Linear law: the simulation equals the exact discrete G(z) to rounding; the continuous
    G(s) = (k_v s + k_s) / (s^2 + (k_v + k_s tau) s + k_s) within 1 % up to 0.05 Hz and 4 %
    up to 0.2 Hz (the 0.1 s step shifts it: measured 0.5 % at 0.05 Hz, 3.6 % at 0.2 Hz)."""
    res = frequency_sweep("ctg", SMALL)
    _check_against_theory(res, 1e-6, [(0.05, 0.01), (0.2, 0.04)])
    np.testing.assert_allclose(res.gain[:, 1], res.link_gain[:, 0] * res.link_gain[:, 1],
                               rtol=1e-9)


def test_ctg_ff_first_follower_sees_the_leader_without_delay():
    res = frequency_sweep("ctg-ff", SMALL)
    _check_against_theory(res, 1e-6, [(0.05, 0.01)])
    law = linear_law(ConstantTimeGap(feedforward_gain=0.4))
    f = res.frequencies_hz
    # vehicle 1 (no feed-forward delay) and vehicle 2 (one step) differ measurably at 0.5 Hz
    assert abs(law.discrete_gain(f[-1], True) - law.discrete_gain(f[-1], False)) > 0.01
    np.testing.assert_allclose(res.link_gain[:, 0], law.discrete_gain(f, True), atol=1e-6)


@pytest.mark.parametrize("preset", ["treiber2000", "seta-lane2-quickfit"])
def test_idm_sweep_matches_linearised_transfer_function(preset):
    """IDM: G(s) = (f_dv s + f_s) / (s^2 + (f_dv - f_v) s + f_s) from the partial derivatives
    at equilibrium. At a 0.1 m/s leader amplitude the nonlinearity costs < 1e-3 against the
    exact discrete linearisation (measured <= 3e-4); the continuous one agrees within 1 % up to
    0.05 Hz and 5 % up to 0.2 Hz (measured 0.4 % / 4.0 %)."""
    res = frequency_sweep(f"idm:{preset}", SMALL)
    assert res.kind == "hdv" and not res.saturated and not res.collided
    _check_against_theory(res, 1e-3, [(0.05, 0.01), (0.2, 0.05)])


def test_verdicts():
    cfg = SweepConfig(f_min_hz=0.02, f_max_hz=0.2, n_frequencies=5, n_followers=2,
                      warmup_s=100.0, ramp_s=40.0, window_s=100.0)
    # the linear Milanes gap law by object (the registry's "acc" is SUMO's hybrid ACC)
    table = summary_table(run_sweeps({"acc": MilanesACC, "ctg": "ctg-probe", "ctg-ff": "ctg-ff",
                                      "ctg-tuned": "ctg"}, cfg))
    worst = table.groupby("controller")["max_link_gain"].max()
    assert worst["acc"] > 1.3 and worst["ctg"] > 1.01 and worst["ctg-ff"] <= 1.0
    stable = table.groupby("controller")["platoon_string_stable"].all()
    assert not stable["acc"] and not stable["ctg"] and stable["ctg-ff"]
    # the tuned ctg (0.15 dd + 1.0 dv): k_s tau^2 + 2 k_v tau = 2.15 >= 2, string stable
    assert stable["ctg-tuned"]
    # the analytic peak (dense grid) agrees: ctg and acc amplify, ctg-ff does not
    assert linear_law(MilanesACC()).peak()[0] > 1.7
    assert linear_law(ConstantTimeGap(feedforward_gain=0.4)).peak()[0] <= 1.0


def test_specs_controllers_factories_and_idm_fallback(monkeypatch):
    assert resolve_spec("ctg")[0] == "cav"
    assert resolve_spec(TREIBER2000) == ("hdv", TREIBER2000, [])
    inst = ConstantTimeGap(0.3, 0.7)
    assert resolve_spec(inst)[1] is inst
    assert isinstance(resolve_spec(MilanesACC)[1], MilanesACC)
    assert isinstance(resolve_spec(lambda: ConstantTimeGap())[1], ConstantTimeGap)
    with pytest.raises(TypeError, match="not a Controller"):
        resolve_spec(lambda: 3)
    with pytest.raises(TypeError, match="cannot use"):
        resolve_spec(3.0)
    with pytest.raises(ValueError, match="unknown CAV controller 'nope'"):
        resolve_spec("nope")
    with pytest.raises(ValueError, match="unknown IDM preset"):
        resolve_spec("idm:nope")

    def missing(name="calibrated"):
        if name in ("calibrated", "default"):
            raise FileNotFoundError("the calibrated IDM parameters are missing")
        return SETA_LANE2_QUICKFIT

    monkeypatch.setattr(ss, "idm_preset", missing)
    kind, params, notes = resolve_spec("idm")
    assert params == SETA_LANE2_QUICKFIT and "seta-lane2-quickfit" in notes[0]
    # a mapping of names to factories, with a custom controller
    out = run_sweeps({"mine": lambda: ConstantTimeGap(0.3, 0.9)},
                     SweepConfig(f_min_hz=0.05, f_max_hz=0.1, n_frequencies=2, n_followers=1,
                                 warmup_s=60, ramp_s=30, window_s=60))
    assert out[0].name == "mine"
    law = LinearLaw(0.3, -0.3, 0.9)
    np.testing.assert_allclose(out[0].link_gain[:, 0], law.discrete_gain(out[0].frequencies_hz),
                               atol=1e-6)


def test_noise_floor_points_are_left_out():
    """Linear ACC far down its roll-off: at 0.5 Hz |A_i/A_0| = 0.033, 1.1e-3, 3.7e-5 (i = 1..3)
    (G(z) = 0.0334 per link), so vehicle 3 is below the 1e-4 floor."""
    cfg = SweepConfig(f_min_hz=0.05, f_max_hz=0.5, n_frequencies=2, n_followers=3,
                      warmup_s=100.0, ramp_s=40.0, window_s=100.0)
    res = frequency_sweep(MilanesACC, cfg, name="acc-simple")
    assert res.reliable_link[0].all() and res.reliable_link[1].tolist() == [True, True, False]
    assert any("noise floor" in n for n in res.notes)
    table = summary_table([res])
    assert table["max_abs_error_vs_analytic"].max() < 1e-4
    assert np.isnan(res.masked("link")[1, 2])


def test_nonlinear_controller_is_noted():
    class Saturating:
        """a = clip(ctg, -0.01, 0.01): a describing-function case."""

        name = "sat"

        def reset(self, n_platoons, topology):
            self.inner = ConstantTimeGap()

        def __call__(self, obs):
            return np.clip(self.inner(obs), -0.01, 0.01)

    cfg = SweepConfig(f_min_hz=0.05, f_max_hz=0.05, n_frequencies=1, n_followers=1,
                      warmup_s=60.0, ramp_s=30.0, window_s=60.0, accel_amplitude_mps2=0.05)
    res = frequency_sweep(Saturating(), cfg)
    assert any("not sinusoidal" in n for n in res.notes)
    assert res.link_gain[0, 0] < 0.6  # the fundamental of a clipped response (ctg: 1.02)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"f_min_hz": 0.0}, "0 < f_min_hz"),
        ({"f_min_hz": 0.5, "f_max_hz": 0.1}, "f_min_hz <= f_max_hz"),
        ({"f_max_hz": 6.0}, "Nyquist"),
        ({"n_followers": 0}, "n_followers"),
        ({"speed_amplitude_mps": 20.0}, "must not stop"),
        ({"warmup_s": 10.0, "ramp_s": 20.0}, "warmup_s >= ramp_s"),
    ],
)
def test_bad_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SweepConfig(**kwargs)


def test_no_idm_equilibrium_is_a_clear_error():
    with pytest.raises(ValueError, match="no IDM equilibrium"):
        frequency_sweep("idm:seta-lane2-quickfit", SweepConfig(speed_mps=20.0, n_frequencies=1))


def test_write_outputs(tmp_path):
    res = run_sweeps(["ctg", "idm:treiber2000"], SMALL)
    written = write_outputs(res, tmp_path, SMALL, figures=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(written)
    data = json.loads((tmp_path / "metrics.json").read_text())
    names = [c["name"] for c in data["controllers"]]
    assert names == ["ctg", "idm:treiber2000"]
    assert data["controllers"][0]["max_link_gain"] == pytest.approx(
        float(np.max(res[0].link_gain)))
    import pandas as pd

    gains = pd.read_csv(tmp_path / "gains.csv")
    assert len(gains) == 2 * 6 * 2 and gains["reliable"].all()


def test_cli(tmp_path):
    args = ["string-stability", "--controllers", "ctg-probe,ctg,ctg-ff", "--followers", "2",
            "--n-freq", "3", "--f-min", "0.02", "--f-max", "0.2", "--warmup", "60", "--safety",
            "--out", str(tmp_path), "--no-figures"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    verdict = {ln.split(":")[0]: ln for ln in r.output.splitlines() if "string stable" in ln}
    assert "NOT string stable" in verdict["ctg-probe"] and "NOT" not in verdict["ctg-ff"]
    assert "NOT" not in verdict["ctg"]  # the tuned gains 0.15 / 1.0
    assert "ctg+safety" in verdict
    table = __import__("pandas").read_csv(tmp_path / "sweep" / "summary.csv")
    a = table.set_index(["controller", "vehicle"])["max_link_gain"]
    # the safety filter never binds in a small-amplitude sweep: identical gains
    assert a["ctg"].tolist() == a["ctg+safety"].tolist()
    r = CliRunner().invoke(main, ["experiment", "string-stability", "--controllers",
                                  "ctg,bogus", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "bogus" in r.output
    r = CliRunner().invoke(main, ["string-stability", "--f-min", "2", "--f-max", "1", "--out",
                                  str(tmp_path)])
    assert r.exit_code == 2 and "f_min_hz <= f_max_hz" in r.output
    # the sweep is a property of the control law: no engine option, and reproduce says so
    r = CliRunner().invoke(main, ["string-stability", "--engine", "sumo", "--out",
                                  str(tmp_path)])
    assert r.exit_code == 2 and "No such option '--engine'" in r.output
