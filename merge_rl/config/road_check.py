"""Builds the :class:`~merge_rl.scenario.road.Road` of a :class:`~merge_rl.config.env.RoadConfig`:
runs netconvert for a preset's network (:mod:`merge_rl.scenario.network`, cached on disk), draws a
generated road (:mod:`merge_rl.scenario.generate`), reads the network with sumolib
(:mod:`merge_rl.scenario.road`, cached per network, routes and zone in this process) and says on
stderr, once per road, which lanes of the route edges no route reaches. A bad road is one
:class:`ConfigError` naming the field."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from merge_rl.config.checks import check, finite, positive
from merge_rl.errors import ConfigError
from merge_rl.scenario.generate import GENERATED, generate_road
from merge_rl.scenario.network import PRESET_ROUTES, preset_network
from merge_rl.scenario.road import Road, RoadError, build_road


def road_of(cfg, speed_limit_mps: float, prefix: str = "road") -> Road:
    """Check ``cfg``'s fields (a RoadConfig; its ``net_file`` made absolute, its ``routes`` strings),
    build (or reuse) its :class:`Road`."""
    presets = sorted([*PRESET_ROUTES, GENERATED])
    check(cfg.preset in presets, f"{prefix}.preset", f"must be one of {presets}", cfg.preset)
    generated = None
    if cfg.preset == GENERATED and cfg.net_file is None:
        check(
            isinstance(cfg.seed, int) and not isinstance(cfg.seed, bool) and cfg.seed >= 0,
            f"{prefix}.seed",
            "must be an integer >= 0 with preset=generated (the road's seed)",
            cfg.seed,
        )
        generated = generate_road(cfg.seed)
    for name in ("approach_length_m", "downstream_length_m", "ramp_length_m", "accel_length_m", "middle_length_m"):
        positive(f"{prefix}.{name}", getattr(cfg, name))
    if cfg.speed_mps is not None:
        positive(f"{prefix}.speed_mps", cfg.speed_mps)
    finite(f"{prefix}.zone_downstream_m", cfg.zone_downstream_m)
    check(cfg.zone_downstream_m >= 0, f"{prefix}.zone_downstream_m", "must be >= 0", cfg.zone_downstream_m)
    if cfg.net_file is not None:
        check(
            isinstance(cfg.net_file, str) and cfg.net_file.strip() != "",
            f"{prefix}.net_file",
            "must be a path or null",
            cfg.net_file,
        )
        cfg.net_file = str(Path(cfg.net_file).expanduser().absolute())  # workers may start elsewhere
        net = cfg.net_file
    elif generated is not None:
        net = generated.net_file
    else:
        net = str(
            preset_network(
                cfg.preset,
                cfg.approach_length_m,
                cfg.downstream_length_m,
                speed_limit_mps if cfg.speed_mps is None else cfg.speed_mps,
                cfg.ramp_length_m,
                cfg.accel_length_m,
                cfg.middle_length_m,
            )
        )
    if cfg.routes is not None:
        check(
            isinstance(cfg.routes, list) and all(isinstance(r, list) for r in cfg.routes),
            f"{prefix}.routes",
            "must be a list of routes, each a list of edge ids",
            cfg.routes,
        )
        cfg.routes = [[str(e) for e in r] for r in cfg.routes]
    if cfg.routes is not None:
        routes = cfg.routes
    elif generated is not None:
        routes = [list(r) for r in generated.routes]
    else:
        routes = PRESET_ROUTES[cfg.preset]
    shares = cfg.route_shares
    if cfg.route_flows_vph is not None:
        flows, name = cfg.route_flows_vph, f"{prefix}.route_flows_vph"
        check(cfg.route_shares is None, name, f"replaces {prefix}.route_shares: give one of them", flows)
        check(len(flows) == len(routes), name, f"must give one flow per route ({len(routes)})", flows)
        for f in flows:
            finite(name, f)
        check(all(f >= 0 for f in flows) and sum(flows) > 0, name, "must be >= 0 with a positive sum", flows)
        shares = flows
    try:
        return _cached_road(
            net,
            _mtime(net),
            tuple(tuple(r) for r in routes),
            None if shares is None else tuple(shares),
            float(cfg.zone_downstream_m),
        )
    except RoadError as e:
        msg = str(e)
        if msg.startswith("road."):
            raise ConfigError(msg.replace("road.", f"{prefix}.", 1)) from None
        where = f"{prefix}.net_file={net!r}" if cfg.net_file else f"{prefix}.preset={cfg.preset!r} ({net})"
        raise ConfigError(f"{where} {msg}") from None


def _mtime(path: str) -> float:
    try:
        return Path(path).stat().st_mtime
    except OSError:
        return -1.0


@functools.lru_cache(maxsize=32)
def _cached_road(net: str, mtime: float, routes, shares, zone_downstream_m: float) -> Road:
    road = build_road(net, routes, shares, zone_downstream_m)
    if road.unreached:  # once per road and process (cached): worth knowing, not an error
        lanes = ", ".join(repr(x) for x in road.unreached)
        print(
            f"merge_rl: info: lanes {lanes} of the route edges are reached by no route: not the road's", file=sys.stderr
        )
    return road
