"""The sizes a model is built from, one value for the actor, the critics and the losses."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ModelSizes:
    """Input and layer sizes shared by every model of a run, so that the actor and its critic
    cannot be built from different ones (``merge_rl.objectives.registry.model_sizes`` builds it
    from an env's specs and the model config).

    ``ego_dim``: ego features ``E``; ``neighbour_dim``: features per neighbour ``F``; ``hidden``:
    the width of every hidden layer (``ModelConfig.hidden``); ``heads``: attention heads;
    ``n_actions``: the actions an agent picks from; ``neighbour_hidden``: width of the neighbour
    attention (``None``: ``hidden``; :class:`~merge_rl.models.attention.ObservationEncoder`).
    """

    ego_dim: int = 3
    neighbour_dim: int = 4
    hidden: int = 64
    heads: int = 4
    n_actions: int = 2
    neighbour_hidden: int | None = None


#: The sizes of the default scenario's observation at the default model config.
DEFAULT_SIZES = ModelSizes()
