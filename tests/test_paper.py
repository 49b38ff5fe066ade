"""mixedplatoon.paper holds the paper's numbers as docs/spec.md (and the docs that quote the
results) print them, and the modules that use them take them from there."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mixedplatoon import paper as P
from mixedplatoon import units as U

DOCS = Path(__file__).resolve().parents[1] / "docs"
SPEC = (DOCS / "spec.md").read_text(encoding="utf-8")


def _section(title: str, text: str = SPEC) -> str:
    """The text of one '## ' / '### ' section of a markdown page, by its heading's start."""
    start = text.index(title)
    nxt = re.search(r"^#{2,3} ", text[start + len(title):], re.M)
    return text[start:start + len(title) + (nxt.start() if nxt else len(text))]


def _table2() -> dict[str, str]:
    """§3's table: symbol -> the 'paper' column."""
    rows = {}
    for line in _section("## 3. Constants").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] not in ("symbol", "---"):
            rows[cells[0]] = cells[2]
    return rows


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?", cell)]


TABLE2 = [  # symbol in docs/spec.md §3 -> the paper's value(s) in paper.py
    ("N", [P.MAX_MODULE_SIZE]),
    ("l_v", [P.VEHICLE_LENGTH_FT]),
    ("l_i", [P.STANDSTILL_SPACING_FT]),
    ("tau*", [P.TIME_GAP_S]),
    ("q_1, q_2", [P.Q_SPACING, P.Q_SPEED]),
    ("M", [P.COMFORT_WEIGHT]),
    ("C", [P.COST_WEIGHT_C]),
    ("F", [P.ENERGY_WEIGHT_F, 0.0]),  # 2.5 for M_k, 0 for M_k^0
    ("S, G, D", [P.STRING_PENALTY_S, P.TIME_GAP_PENALTY_G, P.SPEED_PENALTY_D]),
    ("n_d", [P.STABILITY_WINDOW_STEPS]),
    ("g_t", [P.SAFE_TIME_GAP_S]),
    ("v_f", [P.FREE_FLOW_SPEED_FTPS]),
    ("[a_min, a_max]", [P.ACCEL_BOUND_FTPS2]),  # printed as ±13 ft/s²
    ("dt", [P.DT_S]),
]


@pytest.mark.parametrize(("symbol", "values"), TABLE2, ids=[s for s, _ in TABLE2])
def test_table2_as_the_spec_prints_it(symbol, values):
    table = _table2()
    assert symbol in table, f"docs/spec.md §3 has no row {symbol!r}"
    # the subscripts of k (M_k) are not values
    printed = _numbers(re.sub(r"\(M_k\^?0?\)", "", table[symbol]))
    assert printed == pytest.approx(values, rel=0, abs=0)


def test_table2_in_si_is_derived_from_the_paper():
    assert U.VEHICLE_LENGTH_M == pytest.approx(4.572, abs=1e-12)
    assert U.STANDSTILL_SPACING_M == pytest.approx(6.4008, abs=1e-12)
    assert U.FREE_FLOW_SPEED_MPS == pytest.approx(37.7952, abs=1e-12)
    assert (U.ACCEL_MIN_MPS2, U.ACCEL_MAX_MPS2) == pytest.approx((-3.9624, 3.9624), abs=1e-12)
    assert U.MODULE_SIZES == tuple(range(1, P.MAX_MODULE_SIZE + 1))


def test_table1_ppo_as_the_spec_prints_it():
    line = next(s for s in _section("## 3. Constants").split("\n\n") if s.startswith("PPO"))
    pattern = (r"learning rate (\S+), minibatch (\d+), clip (\S+), gamma (\S+),\s+(\d+) "
               r"parallel workers")
    m = re.search(pattern, line)
    assert m, line
    lr, minibatch, clip, gamma, workers = m.groups()
    assert (float(lr), int(minibatch), float(clip), float(gamma), int(workers)) == (
        P.PPO_LEARNING_RATE, P.PPO_MINIBATCH, P.PPO_CLIP, P.PPO_GAMMA, P.PPO_WORKERS)


def test_episodes_and_guided_start_as_the_spec_prints_them():
    text = _section("### 6.5 Episodes and training")
    assert f"({P.EPISODE_STEPS} steps in the paper, Sec. 3.3)" in text
    assert f"the first {P.GUIDED_START_EPISODES} episodes" in text


def test_moving_average_weight_as_the_spec_prints_it():
    text = _section("## 10. Experiments")
    w = P.MOVING_AVERAGE_WEIGHT
    assert f"R'_i = {w:g} R_{{i-1}} + {1 - w:g} R_i (Fig. 9)" in text


def test_data_counts_as_docs_data_prints_them():
    text = (DOCS / "data.md").read_text(encoding="utf-8")
    row = next(line for line in text.splitlines() if line.startswith("paper "))
    counts = [int(x) for x in row.split()[1:7] if x != "-"]
    assert counts == [P.LEADERS_GE_30S, P.LEADERS_GE_50S, *P.CHAINS_GE_30S.values()]


def test_results_as_docs_experiments_prints_them():
    text = (DOCS / "experiments.md").read_text(encoding="utf-8")
    fig10 = P.FIELD_REDUCTIONS_M1_PCT
    assert (f"(paper: {fig10['dampening_ratio']} %, {fig10['comfort_cost']} %, "
            f"{fig10['fuel_ml_per_s']} %)") in text
    assert (f"(paper at 47 %: {P.CAV_FIRST_VS_HDV_FIRST_TRAVEL_AT_47_PCT} %, "
            f"{P.CAV_FIRST_VS_HDV_FIRST_ENERGY_AT_47_PCT} %)") in text


def test_the_users_take_the_paper_values():
    """Each module that compares with the paper reads paper.py (the same objects' values)."""
    from mixedplatoon.api.field_data import PAPER_COUNTS
    from mixedplatoon.evaluation import targets
    from mixedplatoon.experiments import generalisation, limits, orders, penetration, two_vehicle
    from mixedplatoon.topology import PAPER_SPECIFIC_ORDERS
    from mixedplatoon.train.presets import PAPER_EPISODES, PAPER_TABLE1

    assert two_vehicle.PAPER == P.FIELD_REDUCTIONS_M1_PCT == limits.PAPER_FIELD_REDUCTIONS_PCT
    assert targets.TARGET_FIELD_REDUCTIONS_PCT == P.FIELD_REDUCTIONS_M1_PCT
    assert targets.TARGET_DR_CAV5 == generalisation.PAPER["dr_cav5"] == P.DR_CAV5
    assert limits.PAPER_FUEL_DECREASE_PCT == pytest.approx(
        100 * (P.FUEL_LEADER_ML_S - P.FUEL_CAV5_ML_S) / P.FUEL_LEADER_ML_S)
    assert penetration.PAPER["energy_efficiency_pct_at_100"] == P.ENERGY_EFFICIENCY_AT_100_PCT
    assert orders.PAPER["cav_first_vs_hdv_first_travel_pct_at_47"] == \
        P.CAV_FIRST_VS_HDV_FIRST_TRAVEL_AT_47_PCT
    assert PAPER_SPECIFIC_ORDERS == P.SPECIFIC_ORDERS_15
    assert PAPER_COUNTS["leaders_ge_30s"] == P.LEADERS_GE_30S
    assert PAPER_EPISODES == P.TRAINING_EPISODES
    assert (PAPER_TABLE1.learning_rate, PAPER_TABLE1.batch_size, PAPER_TABLE1.n_envs,
            PAPER_TABLE1.episode_steps, PAPER_TABLE1.guided_episodes) == (
        P.PPO_LEARNING_RATE, P.PPO_MINIBATCH, P.PPO_WORKERS, P.EPISODE_STEPS,
        P.GUIDED_START_EPISODES)


def test_specific_orders_match_their_rates():
    """eq. 26: 3, 7, 12 CAVs of 15 (20, 47, 80 %), as many 0s as CAVs."""
    for n_cavs, pattern in P.SPECIFIC_ORDERS_15.items():
        assert len(pattern) == 15 and pattern.count("0") == n_cavs
    assert [round(100 * n / 15) for n in P.SPECIFIC_ORDERS_15] == [20, 47, 80]
