# @package env
# The default scenario: the paper's road and observation, with a documented collision penalty.
# (All values are the EnvConfig defaults; this file exists so `scenario=...` presets compose.)
demand: medium
