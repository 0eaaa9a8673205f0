"""``python -m merge_rl.evaluate``: the evaluation app (:mod:`merge_rl.evaluation.evaluate`).

An entry point only: the package's API function ``merge_rl.evaluate(overrides)`` stays a
function because no module of the project imports this one.
"""

from merge_rl.cli import app
from merge_rl.evaluation.evaluate import evaluate

main = app(evaluate, config_name="evaluate")

if __name__ == "__main__":
    main()
