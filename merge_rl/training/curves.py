"""The learning curve a training run writes beside its scalars (``learning_curve.png``), as a
matplotlib ``Figure``; the evaluation's sweep report draws it too."""

from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def learning_curve(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    ylabel: str = "mean episode reward",
    title: str | None = None,
):
    """Reward against environment steps (as the paper's Fig. 2), one line per label.

    ``curves[label] = (env_steps, values)``; a label with several runs may pass
    ``(steps, values_2d)`` with one row per seed: the mean is drawn with a min-max band.
    """
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, (steps, values) in curves.items():
        steps, values = np.asarray(steps, float), np.asarray(values, float)
        if values.ndim == 2:
            mean = values.mean(0)
            ax.plot(steps, mean, label=label)
            ax.fill_between(steps, values.min(0), values.max(0), alpha=0.2)
        else:
            ax.plot(steps, values, label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if len(curves) > 1:
        ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
