"""The shared forkserver helper (``inspect_env.core.forkserver``): the thread counts a child
starts with, the environment around a start, and the preload list callers add to."""

from __future__ import annotations

import os

import pytest

from inspect_env.core import forkserver


class _Recorder:
    """Stands in for a Process: records the thread counts in ``os.environ`` at ``start``."""

    def __init__(self) -> None:
        self.seen: dict[str, str | None] = {}

    def start(self) -> None:
        self.seen = {k: os.environ.get(k) for k in forkserver.SINGLE_THREAD_ENV}


def test_a_child_gets_one_thread_unless_the_user_set_a_count(monkeypatch) -> None:
    for k in forkserver.SINGLE_THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    env = forkserver.child_environ()
    assert env["OMP_NUM_THREADS"] == "3"  # the user's setting is kept
    assert env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"
    assert env["PATH"] == os.environ["PATH"]  # the rest of the environment as it is


def test_a_start_sets_the_counts_for_the_server_then_puts_the_environment_back(
    monkeypatch,
) -> None:
    for k in forkserver.SINGLE_THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "2")
    proc = _Recorder()
    forkserver.start(proc)
    assert proc.seen == {
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "2",
    }
    assert "OMP_NUM_THREADS" not in os.environ and "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ["MKL_NUM_THREADS"] == "2"


def test_a_failed_start_puts_the_environment_back_too(monkeypatch) -> None:
    for k in forkserver.SINGLE_THREAD_ENV:
        monkeypatch.delenv(k, raising=False)

    class Failing:
        def start(self) -> None:
            raise OSError("no more processes")

    with pytest.raises(OSError, match="no more processes"):
        forkserver.start(Failing())
    assert not any(k in os.environ for k in forkserver.SINGLE_THREAD_ENV)


def test_preloads_accumulate_in_the_order_asked_for(monkeypatch) -> None:
    monkeypatch.setattr(forkserver, "_PRELOAD", {})
    forkserver.context(["inspect_env.evaluation.harness"])
    ctx = forkserver.context(["inspect_env.twin.process", "inspect_env.evaluation.harness"])
    assert list(forkserver._PRELOAD) == [
        "inspect_env.evaluation.harness",
        "inspect_env.twin.process",
    ]
    assert ctx.get_start_method() == "forkserver"


def test_adopt_takes_the_parents_environment_and_path(monkeypatch) -> None:
    monkeypatch.setattr(os, "environ", dict(os.environ))  # a copy this test may replace
    import sys

    monkeypatch.setattr(sys, "path", list(sys.path))
    forkserver.adopt({"ONLY": "this"}, ["/a", "/b"])
    assert dict(os.environ) == {"ONLY": "this"} and sys.path == ["/a", "/b"]
