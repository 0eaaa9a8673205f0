"""The learner's default thread count: the CPUs no other process is running on when an update starts."""

import builtins
import io

import pytest

from merge_rl.training import update


@pytest.mark.parametrize("running, limit, expected", [(1, 2, 2), (2, 2, 1), (5, 2, 1), (3, 8, 6), (1, 1, 1)])
def test_idle_cpus_leave_out_the_cpus_other_runnable_threads_hold(monkeypatch, running, limit, expected):
    real_open = builtins.open

    def fake_open(path, *args, **kwargs):
        if path == "/proc/loadavg":
            return io.StringIO(f"0.50 0.40 0.30 {running}/321 4242\n")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert update.idle_cpus(limit) == expected


def test_idle_cpus_without_linux_counts_is_the_limit(monkeypatch):
    def no_file(path, *args, **kwargs):
        raise FileNotFoundError(path)

    monkeypatch.setattr(builtins, "open", no_file)
    assert update.idle_cpus(3) == 3


def test_idle_cpus_on_this_machine_is_between_one_and_the_limit():
    assert 1 <= update.idle_cpus(update.DEFAULT_LEARNER_THREADS) <= update.DEFAULT_LEARNER_THREADS
