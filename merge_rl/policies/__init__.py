"""Rule-based baseline policies (TensorDict modules)."""
from merge_rl.policies.rules import RULE_ENV_OVERRIDES, RULES, make_rule_policy

__all__ = ["RULES", "RULE_ENV_OVERRIDES", "make_rule_policy"]
