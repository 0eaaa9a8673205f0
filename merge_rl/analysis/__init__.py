"""What the analyses share (``experiments/`` and ``benchmarks/`` import it; no script imports another):
a training run's folder read back (:mod:`~merge_rl.analysis.runs`), the point-queue delay bound
(:mod:`~merge_rl.analysis.bounds`), the capacity measurement's inflow split
(:mod:`~merge_rl.analysis.capacity`), the rule sweep's grids (:mod:`~merge_rl.analysis.rules`), the
oracle metering rule (:mod:`~merge_rl.analysis.oracle`) and the behaviour probe of a trained policy
(:mod:`~merge_rl.analysis.probes`).

Above the evaluation and training in the package's layers: nothing else in ``merge_rl`` imports it.
The package itself and :mod:`~merge_rl.analysis.runs`, ``bounds``, ``capacity`` and ``rules`` import
without torch (a measuring process stays light); ``oracle`` and ``probes`` import it.
"""
