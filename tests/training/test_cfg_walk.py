"""A walk of train's cfg stays short: the merge_rl functions a smoke training calls with the Config or
one of its parts (a stay; dataclass methods left out), the modules they live in (rooms), and the calls
from a module on a lower floor of the import graph into one on a higher floor (climbs back up: a
registry calling what registered with it). At most 25 stays and 4 climbs."""

from __future__ import annotations

import dataclasses
import functools
import sys

from merge_rl.composition import compose
from merge_rl.envs.synthetic import SyntheticMergeEnv
from merge_rl.training import loop
from merge_rl.training.resume import finished_config
from tests.test_imports import import_graph


def _parts(obj, out: set) -> set:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type) and id(obj) not in out:
        out.add(id(obj))
        for f in dataclasses.fields(obj):
            _parts(getattr(obj, f.name), out)
    return out


def test_the_walk_of_trains_cfg_has_at_most_25_stays_and_4_climbs(tmp_path):
    graph = import_graph()

    @functools.lru_cache(None)
    def floor(module: str) -> int:
        deps = [d for d in graph.get(module, ()) if d != module]
        return 1 + max((floor(d) for d in deps), default=-1)

    raw = compose(
        ["experiment=smoke", "collector.workers=1", "collector.total_frames=240", f"run_dir={tmp_path / 'run'}"],
        validate=False,
    )
    cfg = finished_config(raw, [])
    ids = _parts(cfg, set())
    stays, rooms, climbs = set(), set(), set()

    def profile(frame, event, arg):
        if event != "call":
            return
        module, code = frame.f_globals.get("__name__", ""), frame.f_code
        if not module.startswith("merge_rl") or code.co_name.startswith("__"):
            return
        names = code.co_varnames[: code.co_argcount + code.co_kwonlyargcount]
        if any(id(frame.f_locals.get(n)) in ids for n in names):
            stays.add(f"{module}.{code.co_name}")
            rooms.add(module)
            caller = frame.f_back.f_globals.get("__name__", "") if frame.f_back else ""
            if caller in graph and module in graph and floor(caller) < floor(module):
                climbs.add((caller, module))

    sys.setprofile(profile)
    try:
        loop.train(cfg, env_fn=SyntheticMergeEnv)
    finally:
        sys.setprofile(None)
    assert "merge_rl.training.loop.train" in stays
    assert len(stays) <= 25, sorted(stays)
    assert len(climbs) <= 4, sorted(climbs)
    assert {"merge_rl.training.update.update", "merge_rl.training.collection.make_collector"} <= stays  # phases seen
