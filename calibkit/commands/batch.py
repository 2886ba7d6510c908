"""The batch form of `laser`, `ceiling` and `undistort`: many images (paths, globs, folders),
set-up paid once, a pool of workers, one JSON line or table row per image in input order.

One argument that is a file (not a folder, not a glob) is the single-image form, whose output
is unchanged. Anything else is a batch, even when it expands to one image.

Exit status of a batch: 2 when any image was bad input (unreadable, another size than the
model's, ...), else 1 when any image gave nothing (no dot, no corners), else 0; 3 for an
internal error. Bad input that concerns the whole batch (the model, a glob that matches
nothing, an output that cannot be written) stops it before any work, exit 2.

A worker's set-up (the model read, a remap table loaded, the ray maps built) is paid once per
worker, not per image, and the workers are calibkit.pool's: `--pool thread`, `process` or
`auto` (laser's and ceiling's default: processes forked from this one where that is safe,
else threads). Results do not depend on the pool or on the number of workers: each image is
processed alone, seeded as in the single-image form.

`--scheduler local` (a Dask LocalCluster of --workers processes, started for the run) or
`--scheduler tcp://host:8786` (a running Dask scheduler's workers) runs the same batch on Dask
(the `dask` extra; calibkit.distribute): the same rows in the same order, the set-up made once
per Dask worker. An image whose worker was lost is done again on another, and its row says so
(JSON: "redone": true). With --scheduler the batch form is taken even for one image.
"""

import contextlib
import os
import sys
import time

GLOB_CHARS = "*?["
EXIT_RULE = ("several images: exit 0 when every image gave a result, 1 when some found nothing, "
             "2 when some were bad input (each reported in its row; the batch goes on), 3 on an internal error")


def add_batch_args(p, default_pool, what="images processed at once, several images only", scheduler=True):
    """--workers, --pool, --quiet (and --scheduler, unless scheduler is False) on a batch
    command's parser."""
    from ..pool import POOLS
    p.add_argument("--workers", type=int, default=2, metavar="N", help=f"{what} (default 2)")
    p.add_argument("--pool", choices=POOLS, default=default_pool,
                   help=f"workers as threads or processes; auto: processes forked from this one where that is "
                        f"safe (Linux), else threads (default {default_pool}, the faster for this command)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (there is none when stderr is not a tty)")
    if scheduler:
        p.add_argument("--scheduler", metavar="local|tcp://HOST:PORT",
                       help="run the batch on Dask (pip install calibkit[dask]): local, a LocalCluster of --workers "
                            "processes; or a running scheduler's address. An item whose worker is lost is redone, "
                            "and its row says so")


def check_scheduler(address):
    """CalibkitError, before any work, for a --scheduler that is neither `local` nor an address."""
    import re
    from ..errors import CalibkitError
    if address != "local" and not re.fullmatch(r"[a-z][a-z0-9+.-]*://\S+", address or ""):
        raise CalibkitError(f"--scheduler {address!r}: give local or a scheduler's address, such as "
                            "tcp://host:8786")


def scheduled(a) -> bool:
    """True when --scheduler was given (the batch form, whatever the arguments)."""
    return getattr(a, "scheduler", None) is not None


@contextlib.contextmanager
def batch_runner(a):
    """`with batch_runner(a) as r`: where the batch of the parsed arguments `a` runs, the one
    choice of it: calibkit.pool.Local (--workers, --pool) or, with --scheduler,
    calibkit.distribute.Dask (`local`: a LocalCluster of --workers processes; an address: that
    scheduler's workers). Connected on entry (the dask extra missing, or a scheduler that does
    not answer: CalibkitError naming --scheduler, before any work), closed on exit."""
    from ..errors import CalibkitError
    scheduler = getattr(a, "scheduler", None)
    if scheduler is None:
        from ..pool import Local
        runner = Local(a.workers, a.pool)
    else:
        check_scheduler(scheduler)
        from ..distribute import Dask
        runner = Dask(scheduler, a.workers)
    try:
        entered = runner.__enter__()
    except CalibkitError as e:
        raise CalibkitError(f"--scheduler {e}") from None
    try:
        yield entered
    finally:
        runner.__exit__(None, None, None)


def is_batch(args) -> bool:
    """False for today's single-image form: exactly one argument, neither a folder nor a glob."""
    if len(args) != 1:
        return True
    a = args[0]
    return os.path.isdir(a) or (not os.path.exists(a) and any(c in a for c in GLOB_CHARS))


def expand_images(args) -> list:
    """The image paths named by `args`, in order: a folder gives its image files (by suffix,
    sorted by name), a glob (expanded here for shells that do not) its matching files, sorted;
    a path is kept as given (a missing one becomes its row's error). A path named twice is
    processed once. CalibkitError for a folder without images or a glob matching nothing."""
    import glob
    from ..session_folder import IMAGE_SUFFIXES
    from ..errors import CalibkitError
    out = []
    for a in args:
        if os.path.isdir(a):
            found = sorted(n for n in os.listdir(a)
                           if n.lower().endswith(IMAGE_SUFFIXES) and os.path.isfile(os.path.join(a, n)))
            if not found:
                raise CalibkitError(f"{a}: a folder without image files ({', '.join(IMAGE_SUFFIXES)})")
            out += [os.path.join(a, n) for n in found]
        elif not os.path.exists(a) and any(c in a for c in GLOB_CHARS):
            found = sorted(p for p in glob.glob(a, recursive=True) if os.path.isfile(p))
            if not found:
                raise CalibkitError(f"{a}: no file matches")
            out += found
        else:
            out.append(a)
    seen, unique = set(), []
    for p in out:
        key = os.path.realpath(p)
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


# ---- running ----------------------------------------------------------------------------------

REDONE = "redone after a worker was lost"


def _one(work, key, state, path):
    """(status, doc, seconds) of one image: status 'ok', 'none' (nothing found), 'bad' (bad
    input: doc {key: path, error}) or 'internal'; never raises, so that one image cannot stop the batch."""
    from ..errors import CalibkitError
    t0 = time.perf_counter()
    try:
        status, doc = work(state, path)
    except CalibkitError as e:
        msg = str(e)
        status, doc = "bad", {key: str(path), "error": msg if str(path) in msg else f"{path}: {msg}"}
    except Exception as e:  # a bug: reported in its row, the batch goes on
        status, doc = "internal", {key: str(path), "error": f"internal error: {e.__class__.__name__}: {e}"}
    return status, doc, time.perf_counter() - t0


def run_batch(paths, work, setup, setup_args, *, row, header, as_json, runner, quiet, desc,
              together=None, finish=None, key="image", unit="image") -> int:
    """Process every path with work(state, path) -> (status 'ok' | 'none', JSON doc), where
    state = setup(*setup_args) is made once per worker of `runner` (an entered
    calibkit.pool.runner: batch_runner); print one JSON line (as_json) or one table row
    (row(status, doc, seconds, width) -> text, under `header(width)`) per path in input order,
    then a summary line (table only). together : None, or a function of the list of every
    path's (status, doc, seconds) returning that list revised by what the images say together
    (the laser's agreement across photos): then nothing is printed until every image is done.
    finish : None, or a function of (status, doc) returning them, run here on each result in
    input order before it is printed (calibrate: writes the model a worker made). key, unit:
    the name of a bad path's field ({key: path, error}) and of the things counted. A path
    redone after a worker was lost (a Dask scheduler's) says so in its row (JSON: "redone":
    true). Returns the exit status (EXIT_RULE)."""
    from functools import partial

    from .common import print_json
    from ..pool import progress
    n = len(paths)
    width = max(len(str(p)) for p in paths)
    bar = progress(total=n, desc=desc, unit=unit, file=sys.stderr, leave=False,
                   disable=quiet or not sys.stderr.isatty())
    say = (lambda line: bar.write(line, file=sys.stdout)) if not bar.disable else print
    if not as_json:
        say(header(width))
    counts = {"ok": 0, "none": 0, "bad": 0, "internal": 0}
    redone = 0

    def lost(path, reason):  # an item the scheduler gave up (its workers kept dying): an internal error
        return "internal", {key: str(path), "error": f"internal error: {reason}"}, 0.0

    t0 = time.perf_counter()
    try:
        results = runner.imap(partial(_one, work, key), paths, setup, setup_args, lost=lost)
        if together is not None:
            done = [bar.update(1) or r for r in results]
            results = zip(together([r for r, _ in done]), [again for _, again in done])
        for (status, doc, seconds), again in results:
            if finish is not None and status in ("ok", "none"):
                status, doc = finish(status, doc)
            counts[status] += 1
            redone += bool(again)
            if as_json:
                print_json({**doc, "redone": True} if again else doc)
            else:
                text = (row(status, doc, seconds, width) if status in ("ok", "none")
                        else f"{str(doc[key]):{width}s}  error: {doc['error']}")
                say(f"{text}  ({REDONE})" if again else text)
            if together is None:
                bar.update(1)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    if not as_json:
        print(f"{n} {unit}(s): {counts['ok']} ok, {counts['none']} found nothing, "
              f"{counts['bad'] + counts['internal']} bad; {wall:.2f} s wall, {1000 * wall / n:.0f} ms per {unit} "
              f"({runner.describe(n)}" + (f"; {redone} {REDONE}" if redone else "") + ")", flush=True)
    if counts["internal"]:
        return 3
    return 2 if counts["bad"] else 1 if counts["none"] else 0


def distinct_outputs(sources, outs, flag, shown) -> None:
    """CalibkitError when two sources would be written to one output, or an output's folder
    cannot be made (check_output); shown: the flag's value as the user gave it. Nothing is made."""
    from ..errors import CalibkitError
    from .common import check_output
    first = {}
    for src, o in zip(sources, outs):
        key = os.path.abspath(o)
        if key in first:
            raise CalibkitError(f"{flag} {shown}: {first[key]} and {src} would both be written to {o}")
        first[key] = src
    for d in sorted({os.path.dirname(os.path.abspath(o)) for o in outs}):
        check_output(d, kind="dir", flag=flag)


def name_outputs(images, out, inputs, flag="-o", check=None) -> list:
    """The output path of each image for `-o OUT`: OUT with '{stem}' or '{name}' is a pattern
    (`out/{stem}.png`: the input's file name without, or with, its suffix); otherwise OUT is a
    folder (created, with its parents) that receives each input's file name. Every output is
    checked before any work (check_output, then check(outputs) when given, before any folder is
    made): none may be an input or another image's output."""
    from pathlib import Path
    from ..errors import CalibkitError
    from .common import check_output
    if "{" in out or "}" in out:
        import string
        try:
            fields = [(f, spec, conv) for _, f, spec, conv in string.Formatter().parse(out) if f is not None]
        except ValueError as e:
            raise CalibkitError(f"{flag} {out}: a pattern may hold {{stem}} and {{name}} only ({e})") from None
        bad = [f"{{{f}{'!' + c if c else ''}{':' + sp if sp else ''}}}" for f, sp, c in fields
               if f not in ("stem", "name") or sp or c]
        if bad:  # no format specs or conversions: {stem:>300} would make names no file system takes
            raise CalibkitError(f"{flag} {out}: a pattern may hold {{stem}} and {{name}} only, not {bad[0]}")
        outs = [out.format(stem=Path(p).stem, name=Path(p).name) for p in images]
    else:
        from ..session_folder import IMAGE_SUFFIXES
        if Path(out).suffix.lower() in IMAGE_SUFFIXES and not os.path.isdir(out):
            raise CalibkitError(f"{flag} {out}: several images need a folder or a pattern such as "
                                f"{Path(out).parent / ('{stem}' + Path(out).suffix)}")
        check_output(out, kind="dir", flag=flag)
        outs = [os.path.join(out, Path(p).name) for p in images]
    distinct_outputs(images, outs, flag, out)
    if check is not None:
        check(outs)
    srcs = [*images, *inputs]
    for o in outs:  # what can be told before the folders exist: an input, an existing folder
        if os.path.isdir(os.path.dirname(os.path.abspath(o))):
            check_output(o, inputs=srcs, flag=flag)
    for o in outs:
        os.makedirs(os.path.dirname(os.path.abspath(o)), exist_ok=True)
        check_output(o, inputs=srcs, flag=flag)
    return outs
