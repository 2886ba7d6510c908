"""A report folder: the page, its figures and the manifest of the files a report wrote.

A new report is rendered into a temporary sibling folder and swapped into place only
when complete, so a reader finds the previous report or the new one, never half of
one; files in the folder that no report wrote (listed in no manifest) are kept.
"""

import json
import os
import shutil
import tempfile
from pathlib import Path

from .. import atomic
from ..errors import CalibkitError

MANIFEST = ".calibkit-report.json"  # the files a report wrote: only those are replaced next time
INDEX = "index.html"
MODEL_FILE = "report-model.json"  # the model the page describes (not model.json: `make demo` writes that)


def make_tmp(out: Path) -> Path:
    """An empty temporary sibling of out (atomic.partial_dir: what a killed report left there is
    removed first), with the permissions a user's folder has."""
    tmp = atomic.partial_dir(out)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    return tmp


def write_manifest(tmp: Path, written):
    (tmp / MANIFEST).write_text(json.dumps({"format": "calibkit-report", "files": sorted(written)}) + "\n")


def check_target(out: Path):
    """Names in an existing out_dir to keep (not written by an earlier report);
    refuses a folder whose own files a report would overwrite."""
    if not out.exists():
        return []
    if not out.is_dir():
        raise CalibkitError(f"{out} exists and is not a folder")
    man = out / MANIFEST
    ours = set()
    if man.is_file():
        try:
            ours = set(json.loads(man.read_text())["files"]) | {MANIFEST}
        except (ValueError, KeyError, TypeError):
            raise CalibkitError(f"{man} is damaged; remove {out} or choose another --out") from None
    names = set(os.listdir(out))
    foreign = names - ours
    clash = [n for n in foreign if n == INDEX or n.endswith(".png") or n == MODEL_FILE]
    if clash:
        raise CalibkitError(f"{out} holds files that are not from a calibkit report ({', '.join(sorted(clash)[:3])}); "
                            "choose another --out")
    return sorted(foreign)


def swap_into_place(tmp: Path, out: Path, carry):
    """Move the finished tmp folder to out, keeping the foreign files of an old out."""
    if not out.exists():
        os.rename(tmp, out)
        return
    old = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.old-"))
    os.rmdir(old)
    os.rename(out, old)
    moved = []
    try:
        for name in carry:
            os.rename(old / name, tmp / name)
            moved.append(name)
        os.rename(tmp, out)
    except BaseException:
        for name in moved:
            if (tmp / name).exists():
                os.rename(tmp / name, old / name)
        if not out.exists():
            os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
