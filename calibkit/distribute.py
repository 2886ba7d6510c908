"""A batch on a Dask cluster (the `dask` extra: distributed): calibkit.pool's imap over a
scheduler's workers, for batches that outgrow one machine.

``Dask("local", workers)`` starts a LocalCluster for the run (``workers`` processes of one
thread, closed at the end); ``Dask("tcp://host:8786")`` connects to a running scheduler, whose
workers must have calibkit installed (the same version) and see the files at the paths given
(a shared file system; a relative path is taken in each worker's own folder).

Each item is one task, a pure function of its inputs: fn(state, item), with state =
setup(*setup_args) made once per worker process (the set-up's arguments travel once, as one
task every item depends on). The results come back in input order. When a worker is lost (its
process killed, its machine gone), the scheduler sends the tasks it was running or holding
again to another worker (distributed's rule: a task is given up, KilledWorker, only after its
workers died more than ``distributed.scheduler.allowed-failures`` times, 3 by default); each
result says whether its item was redone so. The scheduler says which tasks a lost worker took
with it (its ``remove-worker`` event: the tasks it was processing, started or waiting, and the
results it held that nobody had fetched), on the client's stream before any of them is done
again, so an item is known to be redone before its result arrives.

distributed is imported only on entering a Dask (the command layer makes one only for
--scheduler): without the extra, that is a CalibkitError, and nothing else needs it.
"""

import collections
import threading

_LOCK = threading.Lock()
_STATES = collections.OrderedDict()  # a worker process's set-ups: run id -> state, the latest few
_KEEP = 2  # set-ups kept per worker: a batch's and the one before it (another client's, on a shared cluster)


def _hold(setup_args):
    """The set-up's arguments as a task's result: sent to each worker once, not with every
    item, and made again (it is a task, not scattered data) if the worker holding it is lost."""
    return setup_args


def _task(fn, setup, setup_args, run, item):
    """fn(state, item) on a worker, state = setup(*setup_args) made once per worker process
    for the run (under a lock: a worker of several threads makes it once)."""
    with _LOCK:
        state = _STATES.get(run)
        if state is None:
            from .pool import one_cv2_thread
            one_cv2_thread()  # the worker's threads already occupy its cores (calibkit.pool)
            state = _STATES[run] = setup(*setup_args)
            while len(_STATES) > _KEEP:
                _STATES.popitem(last=False)
    return fn(state, item)


class Dask:
    """A Dask scheduler as a batch's runner, as calibkit.pool.Local is this machine's: ``with
    Dask(address, workers) as d: for result, redone in d.imap(...)``. Connecting (or starting the LocalCluster) is
    done on entry: a scheduler that does not answer raises CalibkitError before any work."""

    def __init__(self, address="local", workers=2):
        self.address = address
        self.workers = int(workers)
        self.client = self.cluster = None

    def __enter__(self):
        from .errors import CalibkitError
        try:
            import distributed
        except ImportError:
            raise CalibkitError("needs the dask extra: pip install calibkit[dask]") from None
        try:
            if self.address == "local":
                import logging
                import dask
                # processes of one thread each, as calibkit.pool's; no dashboard (bokeh is not a
                # dependency), the scheduler's HTTP server (health, metrics) on a free local port,
                # not 8787 (another cluster's: a warning); the cluster's own log lines (a worker
                # restarted) only from errors up. No statistical profiler in the workers: it feeds
                # the dashboard only, and its thread sampling the stacks every 10 ms cost a seventh
                # of a batch's CPU (56 laser photos, 2 workers on 2 cores, two runs each: 20.0-20.3 s
                # of user + sys with it, 15.9-17.4 s without)
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    self.cluster = distributed.LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                                            processes=True, dashboard_address="127.0.0.1:0",
                                                            scheduler_kwargs={"dashboard": False},
                                                            silence_logs=logging.ERROR)
                self.client = distributed.Client(self.cluster, set_as_default=False)
            else:
                self.client = distributed.Client(self.address, set_as_default=False)
        except Exception as e:  # a refused or timed-out connection, an address distributed cannot parse
            self.__exit__(None, None, None)
            reason = " ".join(str(e).split()) or e.__class__.__name__
            raise CalibkitError(f"{self.address}: no scheduler to run on ({reason})") from None
        return self

    def __exit__(self, *exc):
        for part in (self.client, self.cluster):
            if part is not None:
                try:
                    part.close()
                except Exception:  # closing after a failure: what is left is the interpreter's to reap
                    pass
        self.client = self.cluster = None
        return False

    def describe(self, n=None) -> str:
        """The workers, for a batch's summary line."""
        try:
            info = self.client.scheduler_info(n_workers=-1)
            ws = info["workers"].values()
            nw, nt = len(ws), sum(w["nthreads"] for w in ws)
            shown = f"{nw} worker{'s' * (nw != 1)}, {nt} thread{'s' * (nt != 1)}"
        except Exception:
            shown = "workers unknown"
        where = "a LocalCluster" if self.cluster is not None else self.client.scheduler.address
        return f"dask: {shown} on {where}"

    def imap(self, fn, items, setup, setup_args, lost=None):
        """Yield (fn(state, item), redone) for each item, in input order; redone is True when the
        item was done again because a worker it had been sent to was lost.

        The set-up is made here first, as calibkit.pool.imap does (a bad one raises before any
        item is sent). An exception of fn is raised here, at its item. An item given up by the
        scheduler (its workers kept dying: KilledWorker) gives lost(item, reason) when lost is
        given, else CalibkitError. fn and setup must be module-level functions of a module the
        workers can import (they are sent by name)."""
        import uuid
        from distributed import KilledWorker
        from .errors import CalibkitError
        items = list(items)
        setup(*setup_args)
        run = uuid.uuid4().hex
        prefix = f"calibkit-{run}-"
        redone = set()

        def removed(event):
            # on the client's event loop, as the scheduler's stream brings it: before any
            # redone item's result
            msg = event[1] if isinstance(event, (tuple, list)) and len(event) == 2 else event
            if not isinstance(msg, dict) or msg.get("action") != "remove-worker":
                return
            for key in (*msg.get("processing-tasks", ()), *msg.get("lost-computed-tasks", ())):
                if isinstance(key, str) and key.startswith(prefix) and key[len(prefix):].isdigit():
                    redone.add(int(key[len(prefix):]))

        client = self.client
        client.subscribe_topic("all", removed)
        futures = []
        try:
            args = client.submit(_hold, setup_args, key=f"calibkit_setup-{run}")
            futures = [client.submit(_task, fn, setup, args, run, it, key=f"{prefix}{i}")
                       for i, it in enumerate(items)]
            args.release()  # held by the items now: forgotten with the last of them
            for i, f in enumerate(futures):
                try:
                    result = f.result()
                except KilledWorker as e:
                    reason = (f"given up: {_deaths(e)} workers died running it "
                              "(more than distributed.scheduler.allowed-failures)")
                    if lost is None:
                        raise CalibkitError(f"item {i}: {reason}") from None
                    result = lost(items[i], reason)
                f.release()  # fetched: the worker may forget it, and losing it redoes nothing
                futures[i] = None
                yield result, i in redone
        finally:
            for f in futures:
                if f is not None:
                    f.cancel()
            try:
                client.unsubscribe_topic("all")
            except Exception:
                pass


def _deaths(e) -> str:
    """How many workers died running a KilledWorker's task."""
    try:
        return str(int(e.allowed_failures) + 1)
    except (AttributeError, IndexError, TypeError, ValueError):
        return "several"
