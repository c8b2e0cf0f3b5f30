"""The critic's rule vocabulary covers every rule a scenario may declare (no silently ignored rule)."""

from __future__ import annotations

from typing import get_args

from trace_forecast.critic.config import RULE_VOCAB
from trace_forecast.scenario.schema import RuleId


def test_every_schema_rule_id_has_a_critic_embedding():
    missing = set(get_args(RuleId)) - set(RULE_VOCAB)
    assert not missing, f"extend critic.config.RULE_VOCAB (append only) with {sorted(missing)}"


def test_vocabulary_has_no_duplicates():
    assert len(set(RULE_VOCAB)) == len(RULE_VOCAB)
