"""Decomposition of mixed platoons (docs/spec.md §5, paper Fig. 3) and topology construction."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mixedplatoon.topology import (
    Subsystem,
    TopologyError,
    cav_mask,
    check_penetration,
    decompose,
    make_topology,
    parse_topology,
    strategy_partition,
)

topologies = st.lists(st.sampled_from([0, 1]), min_size=1, max_size=40).map(
    lambda xs: "".join(map(str, xs))
)


@given(topologies, st.integers(min_value=1, max_value=7))
def test_every_cav_exactly_once_and_leader_ahead(topo, max_module):
    subs = decompose(topo, max_module=max_module)
    covered = [c for s in subs for c in s.cavs]
    cavs = [i + 1 for i, ch in enumerate(topo) if ch == "0"]
    assert sorted(covered) == cavs
    assert len(covered) == len(set(covered))
    for s in subs:
        assert 1 <= s.size <= max_module
        assert s.leader == s.cavs[0] - 1  # leader directly ahead of its first CAV
        assert list(s.cavs) == list(range(s.cavs[0], s.cavs[0] + s.size))  # consecutive
        # the leader is an HDV, the platoon leader, or the last CAV of a full module
        if s.leader > 0 and topo[s.leader - 1] == "0":
            prev = [p for p in subs if p.cavs[-1] == s.leader]
            assert prev and prev[0].size == max_module
    assert [s.cavs[0] for s in subs] == sorted(s.cavs[0] for s in subs)  # platoon order


def test_paper_fig3_scenario1_single_hdv_between_cav_runs():
    # L, CAV, CAV, HDV, CAV, CAV: the HDV leads the second module
    assert decompose("00100") == [Subsystem(0, (1, 2)), Subsystem(3, (4, 5))]


def test_paper_fig3_scenario2_run_longer_than_n():
    # 7 consecutive CAVs with N = 5: M_5 then M_2 led by CAV 5
    assert decompose("0000000") == [Subsystem(0, (1, 2, 3, 4, 5)), Subsystem(5, (6, 7))]


def test_paper_fig3_scenario3_several_hdvs_between_runs():
    # the last HDV before a run leads it; the HDVs in between drive by IDM
    assert decompose("0111000") == [Subsystem(0, (1,)), Subsystem(4, (5, 6, 7))]


def test_all_hdv_and_strategies():
    assert decompose("1111") == []
    assert decompose("00000", strategy="non-cooperative") == [
        Subsystem(0, (1,)),
        Subsystem(1, (2,)),
        Subsystem(2, (3,)),
        Subsystem(3, (4,)),
        Subsystem(4, (5,)),
    ]
    assert decompose("00000", strategy="2-2-1") == [
        Subsystem(0, (1, 2)),
        Subsystem(2, (3, 4)),
        Subsystem(4, (5,)),
    ]
    assert strategy_partition("cooperative", 3) == (3,)
    assert strategy_partition("2-3", 5) == (2, 3)


@pytest.mark.parametrize("bad", ["", "012", "10a1", "0 1 2"])
def test_bad_topology_strings(bad):
    with pytest.raises(TopologyError):
        parse_topology(bad)


def test_bad_strategies():
    with pytest.raises(TopologyError, match="sums to 4"):
        strategy_partition("2-2", 5)
    with pytest.raises(TopologyError, match="unknown strategy"):
        strategy_partition("greedy", 5)
    with pytest.raises(TopologyError, match="module size 6"):
        strategy_partition("6", 6)


def test_make_topology_orders():
    assert make_topology(15, 0.2, "specific") == "111101111011110"
    assert make_topology(15, 0.47, "specific") == "101010101010101"
    assert make_topology(15, 0.8, "specific") == "100001000010000"
    assert make_topology(5, 0.4, "cav-first") == "00111"
    assert make_topology(5, 0.4, "hdv-first") == "11100"
    r1 = make_topology(15, 0.4, "random", seed=3)
    assert r1 == make_topology(15, 0.4, "random", seed=3)
    assert r1.count("0") == 6
    assert make_topology(10, 0.0) == "1" * 10 and make_topology(10, 1.0) == "0" * 10
    with pytest.raises(TopologyError, match="penetration"):
        make_topology(10, 40)
    with pytest.raises(TopologyError, match="unknown order"):
        make_topology(10, 0.4, "alternate")


@given(
    st.integers(1, 30),
    st.floats(0, 1),
    st.sampled_from(["random", "specific", "cav-first", "hdv-first"]),
    st.integers(0, 99),
)
def test_make_topology_counts(n, p, order, seed):
    topo = make_topology(n, p, order, seed)
    assert len(topo) == n and topo.count("0") == round(p * n)
    check_penetration(topo, p)


def test_penetration_disagreement_is_an_error():
    with pytest.raises(TopologyError, match="not the stated 80 %"):
        check_penetration("0011111111", 0.8)


def test_cav_mask():
    assert cav_mask("0101").tolist() == [False, True, False, True, False]
