"""``python -m merge_rl.train``: the training app (the loop is :mod:`merge_rl.training.loop`).

An entry point only: the package's API function ``merge_rl.train(overrides)`` stays a function
because no module of the project imports this one.
"""

from merge_rl.cli import app
from merge_rl.training.loop import train

main = app(train, validate=False)  # a resumed run is validated as merged with its stored config

if __name__ == "__main__":
    main()
