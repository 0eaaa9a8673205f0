"""Rule-based baseline policies (TensorDict modules), registered by name.

Importing this package registers the built-in rules (:mod:`merge_rl.policies.rules`); the registry
itself (:mod:`merge_rl.policies.registry`) imports nothing of the project but its errors.
"""

from merge_rl.policies import rules  # noqa: F401 - registers the built-in rules
from merge_rl.policies.registry import RULES, Rule, make_rule_policy, register, rule

__all__ = ["RULES", "Rule", "make_rule_policy", "register", "rule"]
