"""Shared fixtures: a small real-SUMO env, closed after each test (libsumo: one per process)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import merge_rl  # noqa: E402


@pytest.fixture
def make_env():
    """Factory ``make_env(overrides)`` whose envs are closed when the test ends."""
    envs = []

    def _make(overrides=None, **kwargs):
        env = merge_rl.make_env(list(overrides or []), **kwargs)
        envs.append(env)
        return env

    yield _make
    for env in envs:
        env.close(raise_if_closed=False)
