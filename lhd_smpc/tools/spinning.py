"""The bounded wait of the benchmarks and the tests: spin an executor until a predicate holds."""

import time


def spin_until(executor, predicate, timeout):
    """
    Spin ``executor`` until ``predicate()`` holds or ``timeout`` [s] runs out; return whether.

    Each spin waits at most 10 ms for work, so the predicate is checked at least that often.
    """
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True
