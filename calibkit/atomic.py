"""Atomic file writes: a reader sees the old file or the new one, never half of one."""

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path


def write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` via a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a user's file should have
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_text(path, text: str) -> Path:
    return write_bytes(path, text.encode("utf-8"))


def write_json(path, obj, indent=2) -> Path:
    return write_text(path, json.dumps(obj, indent=indent) + "\n")


def writable_dir(d) -> bool:
    """True when files can be created in folder `d`, and it is meant to take them.

    os.access first, then the mode's write bits: root passes os.access on an r-x
    folder (the shared sessions are r-x on purpose). As root also a real temporary
    file, since a read-only mount still refuses one."""
    d = Path(d)
    try:
        mode = d.stat().st_mode
    except OSError:
        return False
    if not (d.is_dir() and os.access(d, os.W_OK | os.X_OK) and mode & 0o222):
        return False
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        try:
            with tempfile.TemporaryFile(dir=d):
                pass
        except OSError:
            return False
    return True


def is_empty_dir(p) -> bool:
    p = Path(p)
    return p.is_dir() and not any(p.iterdir())


def check_dir_target(out, overwrite: bool):
    """Refuse to replace a file, or a non-empty folder unless overwrite."""
    from .errors import CalibkitError
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CalibkitError(f"{out}: exists and is not a folder")
    if out.is_dir() and not is_empty_dir(out) and not overwrite:
        raise CalibkitError(f"{out}: folder exists, is not empty and is not an earlier output of this command; "
                            "choose another folder or empty it")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(out):
    """Delete the temporary siblings ``.NAME.PID.*.partial`` that building_dir left for
    `out` in a process that no longer runs (killed before it could clean up)."""
    out = Path(out)
    for p in out.parent.glob(f".{out.name}.*.partial"):
        pid = p.name[len(out.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)) and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)


def partial_dir(out) -> Path:
    """A new empty temporary sibling folder ``.NAME.PID.*.partial`` of `out` to build it in,
    after the ones that dead processes left for `out` are removed (remove_stale_partials).
    The one temporary-folder scheme of calibkit's folder outputs (building_dir, the report)."""
    out = Path(out)
    remove_stale_partials(out)
    return Path(tempfile.mkdtemp(prefix=f".{out.name}.{os.getpid()}.", suffix=".partial", dir=out.parent))


@contextlib.contextmanager
def building_dir(out, overwrite=False):
    """Yield a temporary sibling folder to fill; when the block completes it
    replaces `out` in one rename (the old folder is removed only after), and when
    it fails it is deleted: a reader sees the old folder or the whole new one."""
    out = Path(out)
    check_dir_target(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = partial_dir(out)
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700
        check_dir_target(out, overwrite)
        if is_empty_dir(out):
            out.rmdir()
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.replace(out, old / out.name)
            try:
                os.replace(tmp, out)
            except BaseException:
                os.replace(old / out.name, out)
                old.rmdir()
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
