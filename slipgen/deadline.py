"""Cooperative time limits: long loops call check(), which raises once the deadline passed.

A per-thread deadline (batch jobs run in worker processes or in Dask's worker threads, where a
signal cannot interrupt them). Single CasADi calls are milliseconds long, so checks between
them bound the overrun.
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager

from .errors import SlipgenError

_local = threading.local()


class JobTimeout(SlipgenError):
    """The job's time limit passed."""


@contextmanager
def limit(seconds: float | None):
    prev = getattr(_local, "deadline", None)
    _local.deadline = None if seconds is None else time.monotonic() + seconds
    _local.seconds = seconds
    try:
        yield
    finally:
        _local.deadline = prev


def check() -> None:
    d = getattr(_local, "deadline", None)
    if d is not None and time.monotonic() > d:
        raise JobTimeout(f"time limit of {_local.seconds:g} s exceeded")
