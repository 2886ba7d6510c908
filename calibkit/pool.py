"""One function over many items on a pool of workers, the set-up made once per worker, the
results in input order: the batch commands' images (calibkit.commands.batch) and the photos
of `slam run` (calibkit.slam.run); and an ordered search on threads that stops at its first
success (:func:`first_in_order`: the rectified views of a missed board).

Workers are threads (``pool="thread"``: OpenCV and numpy release the GIL, and a set-up is
shared) or processes (``"process"``). Processes are forked from this one, inheriting its
imports and set-up at no cost, where that is safe (Linux, no other thread, jax's runtime not
started: :func:`fork_safe`); otherwise they are started with ``spawn``, each making the
set-up again and paying calibkit's start-up once. ``"auto"`` takes forked processes where it
can, else threads: per-image work that is numpy on small arrays holds the GIL, so two threads
gain little (measured, 1280x720 rooms, batch of 64, marginal per image: ceiling 47 ms with
threads, 33 ms with forked processes; laser 20 and 14 ms). Results do not depend on the pool or the number of
workers as long as fn(state, item) depends on nothing but its arguments.

:class:`Local` is these workers as a batch's runner, beside calibkit.distribute.Dask (a Dask
cluster: the `dask` extra): both are entered as context managers and their imap yields each
result in input order with whether its item was redone after a worker was lost (never, here).
"""

import os
import sys

POOLS = ("auto", "thread", "process")

_STATE = None  # a process worker's set-up: inherited when forked, made by _init when spawned


def thread_count(n_items: int, workers=None) -> int:
    """Threads for n_items independent pieces of work: workers (default one per core), no more
    than the items, at least one."""
    return max(1, min(workers or os.cpu_count() or 1, n_items))


def first_in_order(fn, items, workers, done):
    """Yield fn(item) for items in their order, up to `workers` of them running at once ahead of
    the one yielded, until a result for which done(result) holds (yielded last; the ones begun
    after it are dropped): an ordered search that stops at its first success, at the serial
    loop's results, on the cores (OpenCV's detectors release the GIL)."""
    from concurrent.futures import ThreadPoolExecutor
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        for it in items:
            r = fn(it)
            yield r
            if done(r):
                return
        return
    with ThreadPoolExecutor(workers) as ex:
        ahead = [ex.submit(fn, it) for it in items[:workers]]
        nxt = workers
        while ahead:
            r = ahead.pop(0).result()
            if done(r):
                for f in ahead:
                    f.cancel()
                yield r
                return
            if nxt < len(items):
                ahead.append(ex.submit(fn, items[nxt]))
                nxt += 1
            yield r


def one_cv2_thread():
    """OpenCV on one thread in each worker: the workers already occupy the cores, and
    OpenCV's own thread pool on top of them only spins (measured, 2 thread workers on 1280x720
    rooms: laser CPU per image 39 -> 35 ms, wall 25 -> 21 ms). Returns the previous count."""
    import cv2
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    return before


def progress(iterable=None, **kw):
    """calibkit's one progress bar: a tqdm bar on stderr (kw as tqdm's) that starts no monitor
    thread, so that workers can still be forked beside it (:func:`fork_safe`). tqdm starts its
    monitor when a bar is made, so its class setting is lifted for this bar only and the
    caller's is left as it was."""
    import sys
    from tqdm import tqdm
    kw.setdefault("file", sys.stderr)
    before, tqdm.monitor_interval = tqdm.monitor_interval, 0
    try:
        return tqdm(iterable, **kw)
    finally:
        tqdm.monitor_interval = before


def _init(setup, args):
    global _STATE
    one_cv2_thread()
    _STATE = setup(*args)


def _task(fn, item):
    return fn(_STATE, item)


def fork_safe() -> bool:
    """True when process workers may be forked from this process (no start-up, the set-up
    inherited): on Linux, with no thread but this one, and jax's runtime (its thread pools)
    not started. Otherwise workers are spawned, each paying calibkit's start-up."""
    import threading
    if not sys.platform.startswith("linux") or threading.active_count() > 1:
        return False
    xb = sys.modules.get("jax._src.xla_bridge")
    return xb is None or not xb.backends_are_initialized()


def imap(fn, items, setup, setup_args, workers=2, pool="auto"):
    """Yield fn(state, item) for each item, in input order, state = setup(*setup_args).

    The set-up is made here first (a bad one raises before any item; what it builds, a remap
    table or ray maps, is then inherited by forked workers or shared by threads) and made
    again by each spawned worker. fn and setup must be module-level functions (spawned
    workers are sent them by name). An exception of fn is raised here, at its item."""
    import concurrent.futures as cf
    global _STATE
    items = list(items)
    workers = max(1, min(int(workers), len(items)))
    state = setup(*setup_args)
    if workers == 1:
        for it in items:
            yield fn(state, it)
        return
    if pool == "auto":
        pool = "process" if fork_safe() else "thread"
    import cv2
    import gc
    import multiprocessing
    # one OpenCV thread in every worker, set here, before processes fork, never in them: a forked
    # worker inherits a pool that has run without its threads, and setting its count there
    # waits for them forever
    cv2_threads = one_cv2_thread()
    try:
        if pool == "thread":
            # the first item alone: it warms what the threads then share (lazy imports, caches)
            yield fn(state, items[0])
            ex = cf.ThreadPoolExecutor(workers)
            futures = [ex.submit(fn, state, it) for it in items[1:]]
        else:
            if fork_safe():  # the workers inherit this process: its imports and the set-up just made
                _STATE = state
                # the collector, walking every inherited object, would copy their pages into each
                # worker (copy-on-write): frozen, a worker's first 1280x720 laser image takes 50 ms, not 80
                gc.freeze()
                ex = cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"))
            else:
                ex = cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_init, initargs=(setup, setup_args))
            futures = [ex.submit(_task, fn, it) for it in items]
        try:
            for f in futures:
                yield f.result()
        finally:
            ex.shutdown(wait=True, cancel_futures=True)
    finally:
        cv2.setNumThreads(cv2_threads)
        gc.unfreeze()


class Local:
    """This machine's workers (:func:`imap`) as a batch's runner: ``with Local(2, "auto") as r:
    for result, redone in r.imap(...)``; nothing is ever redone (a worker that fails fails the
    batch)."""

    def __init__(self, workers=2, pool="auto"):
        self.workers, self.pool = int(workers), pool

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def describe(self, n) -> str:
        """The workers a batch of n items used, for its summary line."""
        used = max(1, min(self.workers, n))
        return f"{used} {self.pool if used > 1 else 'in-process'} worker{'s' if used > 1 else ''}"

    def imap(self, fn, items, setup, setup_args, lost=None):
        """(fn(state, item), False) for each item in input order (:func:`imap`); lost is unused."""
        for r in imap(fn, items, setup, setup_args, self.workers, self.pool):
            yield r, False
