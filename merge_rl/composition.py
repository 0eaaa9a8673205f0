"""Composing ``conf/`` outside a Hydra app, with the algorithms' schemas registered.

The config's schemas (:mod:`merge_rl.config`) know nothing of the algorithms; each algorithm
registers its own (``conf/algo/<name>.yaml`` starts from it) when :mod:`merge_rl.objectives` is
imported, so composition lives here, above both: config <- objectives <- composition.
"""

from __future__ import annotations

from omegaconf import OmegaConf

import merge_rl.objectives  # noqa: F401 - registers each algorithm's schema (conf/algo/*.yaml)
from merge_rl.config import CONF_DIR


def compose(overrides: list[str] | None = None, config_name: str = "config", validate: bool = True):
    """Compose ``conf/<config_name>.yaml`` with command-line style overrides, outside a Hydra app,
    into validated dataclasses (:class:`~merge_rl.config.Config`; :class:`~merge_rl.config.EvalConfig`
    for ``"evaluate"``). ``validate=False``: the composed ``DictConfig``, not yet validated (what the
    training app gets: a resumed run is validated as merged with its stored config,
    :func:`merge_rl.training.resume.finished_config`)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    overrides = list(overrides or [])
    if GlobalHydra.instance().is_initialized():
        cfg = hydra_compose(config_name, overrides=overrides)
    else:
        with initialize_config_dir(str(CONF_DIR), version_base=None):
            cfg = hydra_compose(config_name, overrides=overrides)
    return OmegaConf.to_object(cfg) if validate else cfg
