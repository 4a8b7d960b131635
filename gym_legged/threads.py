"""numpy's BLAS on one thread where the experts run (threadpoolctl).

The residual experts' matrix products are small: a batch of 25 to 128 robots by layers
256 wide. OpenBLAS's default, one thread per core, buys nothing on them and costs a lot
where the cores are busy: its threads spin while MuJoCo's physics threads and the other
workers want the same cores. On the 2-core machine (``benchmarks/expert_act.py``,
docs/benchmarks.md) the four shipped experts acted 1.3-1.7x faster on one thread in one
process and 4.5-5x faster with two processes at once, the collector's and ``eval``'s
layout, and their outputs were the same bits.

:func:`one_blas_thread` wraps the functions that run experts over many steps
(:func:`~lerobot_diffuseloco.evaluation.run_trials`, the collector's shards,
:func:`~gym_legged.go1.distill.distill`): BLAS is limited to one thread for the call and
restored after it, so a caller's own numpy is untouched.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

__all__ = ["blas_threads", "keeps_torch_threads", "one_blas_thread"]

F = TypeVar("F", bound=Callable)


def blas_threads() -> list[int]:
    """The thread count of each BLAS library loaded in this process (numpy's OpenBLAS)."""
    from threadpoolctl import threadpool_info

    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def keeps_torch_threads(fn: F) -> F:
    """Decorate ``fn``, which sets torch's thread count for its own work, to restore the caller's after it.

    :func:`~gym_legged.go1.residual_train.train` runs its rollouts on one torch thread; before
    this, a :func:`~gym_legged.go1.distill.distill` that followed it in the same process
    (``train-experts --reproduce``) inherited that one thread for its Adam steps, 37-43 s a
    round where two threads take 28-34 s.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import torch

        before = torch.get_num_threads()
        try:
            return fn(*args, **kwargs)
        finally:
            torch.set_num_threads(before)

    return wrapper


def one_blas_thread(fn: F) -> F:
    """Decorate ``fn`` to run with BLAS on one thread, the caller's setting restored after."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper
