"""Hydra entry points: one decorator that turns ``fn(cfg: Config)`` into a command-line app.

Composition errors (wrong type, unknown key) are Hydra's own readable messages; range errors
from :mod:`merge_rl.config` are printed as one line, ``merge_rl: error: <field> ...``, with exit
status 2 and no traceback, before any SUMO or worker process starts.
"""

from __future__ import annotations

import functools
import sys
from typing import Callable

import hydra
from omegaconf import DictConfig

from merge_rl.config import CONF_DIR, Config, ConfigError, TrainingError, to_config
from merge_rl.envs.sumo_session import SumoError
from merge_rl.scenario.network import SumoNotFoundError


def app(
    fn: Callable[[Config], object],
    config_name: str = "config",
    prepare: Callable[[DictConfig], Config] = to_config,
) -> Callable[[], None]:
    """``fn(cfg)`` as a Hydra app over ``conf/<config_name>.yaml`` (its schema's dataclasses).

    ``prepare``: the composed DictConfig -> the config ``fn`` takes; by default validated as it is
    (training's works out a resumed run's config first: its stored config, the command line's
    overrides on top, :func:`merge_rl.training.resume.finished_config`).
    """

    @hydra.main(config_path=str(CONF_DIR), config_name=config_name, version_base=None)
    @functools.wraps(fn)
    def main(raw: DictConfig) -> object:
        try:
            return fn(prepare(raw))
        except (ConfigError, TrainingError, SumoNotFoundError, SumoError) as exc:
            print(f"merge_rl: error: {exc}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt:  # SIGINT / SIGTERM (the app has saved what it must)
            print("merge_rl: interrupted", file=sys.stderr)
            sys.exit(130)

    return main
