"""Rule-based baseline policies (TensorDict modules), registered by name."""
from merge_rl.policies import rules  # noqa: F401 - registers the built-in rules
from merge_rl.policies.registry import RULES, Rule, make_rule_policy, register, rule

__all__ = ["RULES", "Rule", "make_rule_policy", "register", "rule"]
