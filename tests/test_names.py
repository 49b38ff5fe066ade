"""Names that cannot be confused: observation layouts vs reward variants; the old layout name."""

from __future__ import annotations

import json

import pytest

from mixedplatoon.controllers.rl import module_path
from mixedplatoon.env.reward import REWARD_VARIANTS
from mixedplatoon.module.spec import OBS_VARIANTS, ModuleSpec, ObservationError, ObservationLayout


def test_observation_and_reward_variants_share_only_paper():
    assert set(OBS_VARIANTS) & set(REWARD_VARIANTS) == {"paper"}


def test_old_layout_name_reads_as_accels():
    old, new = ObservationLayout("v2"), ObservationLayout("accels")
    assert old == new and old.variant == "accels"
    assert old.size(5) == 4 * 5 + 1 + 5 and ObservationLayout("paper").size(5) == 20
    with pytest.raises(ObservationError, match="unknown observation variant 'v3'"):
        ObservationLayout("v3")


def test_card_with_the_old_name_gives_the_same_spec():
    card = json.loads(module_path(5).with_suffix(".json").read_text())
    assert card["obs_variant"] == "accels"
    old = ModuleSpec.from_card({**card, "obs_variant": "v2"})
    assert old == ModuleSpec.from_card(card)
    assert old.to_card()["obs_variant"] == "accels"
