"""``python -m merge_rl.train``: the training app (the loop is :mod:`merge_rl.training.loop`).

An entry point only: the package's API function ``merge_rl.train(overrides)`` stays a function
because no module of the project imports this one. Like the API, it works out the run's config
first (a resumed run's stored config, the command line's overrides on top), then trains.
"""

from merge_rl.cli import app
from merge_rl.training.loop import train
from merge_rl.training.resume import app_overrides, finished_config

main = app(train, prepare=lambda raw: finished_config(raw, app_overrides()))

if __name__ == "__main__":
    main()
