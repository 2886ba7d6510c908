"""A Dask worker plugin for tests/test_distribute.py, in a module of its own: the workers import it
to unpickle the plugin (distributed and the standard library only), and the suite imports
distributed only for the tests that start a cluster."""

import os
import signal

from distributed.diagnostics.plugin import WorkerPlugin


class KillOnce(WorkerPlugin):
    """The worker that starts the batch's item `index` kills its own process (SIGKILL, as the
    kernel's OOM killer does): once, a marker file saying it was done; or, always=True, at every
    attempt."""

    def __init__(self, marker, index, always=False):
        self.marker, self.index, self.always = marker, index, always

    def transition(self, key, start, finish, **kw):
        if finish != "executing" or not (isinstance(key, str) and key.startswith("calibkit-")
                                         and key.endswith(f"-{self.index}")):
            return
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            if not self.always:
                return
        os.kill(os.getpid(), signal.SIGKILL)
