"""Atomic file writes (a reader sees the old file or the new one, never half of one), and the
one way calibkit reads a file a user names (read_user_bytes, read_user_text, read_user_json):
a regular file only (not a folder, a device such as /dev/zero or a FIFO), within a size cap,
a symlink loop or an unreadable file said in one line (CalibkitError)."""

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


# ---- reading a user's file ---------------------------------------------------------------------

MAX_TEXT_BYTES = 256 << 20   # a model file, session.toml, a CSV, a corner cache: far below this
MAX_IMAGE_BYTES = 2 << 30    # an image file (an 8000 x 6000 16-bit RGB TIFF is 288 MB)
MAX_JSON_DIGITS = 18         # an integer in calibkit's JSON files (a size, a count, a step)


def os_reason(e: OSError) -> str:
    """An OSError as a few words: 'a symlink loop', 'permission denied', ..."""
    import errno
    return {errno.ELOOP: "a symlink loop", errno.ENAMETOOLONG: "the name is too long",
            errno.EACCES: "permission denied", errno.ENOTDIR: "a part of the path is not a folder",
            errno.EISDIR: "is a folder"}.get(e.errno, e.strerror or e.__class__.__name__)


def file_kind(mode) -> str:
    """'a folder', 'a character device', 'a pipe (FIFO)', ... of a stat mode that is not a regular file."""
    import stat
    return ("a folder" if stat.S_ISDIR(mode) else "a character device" if stat.S_ISCHR(mode)
            else "a block device" if stat.S_ISBLK(mode) else "a pipe (FIFO)" if stat.S_ISFIFO(mode)
            else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")


def read_user_bytes(path, what="file", limit=MAX_TEXT_BYTES) -> bytes:
    """The bytes of the regular file at `path` (through symlinks), at most `limit` of them.
    CalibkitError naming the path and `what` it should be for a missing file, a folder, a
    device or FIFO (never opened: /dev/zero would fill the memory, a FIFO would block), a
    symlink loop, an unreadable file or one larger than `limit`."""
    import stat
    from .errors import CalibkitError
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise CalibkitError(f"{path}: no such {what}") from None
    except OSError as e:
        raise CalibkitError(f"{path}: cannot read the {what}: {os_reason(e)}") from None
    if not stat.S_ISREG(st.st_mode):
        raise CalibkitError(f"{path}: is {file_kind(st.st_mode)}, not a {what}")
    if st.st_size > limit:
        raise CalibkitError(f"{path}: {st.st_size} bytes, more than a {what} may hold ({limit >> 20} MB)")
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as e:
        raise CalibkitError(f"{path}: cannot read the {what}: {os_reason(e)}") from None
    if len(data) > limit:
        raise CalibkitError(f"{path}: more than a {what} may hold ({limit >> 20} MB)")
    return data


def read_user_text(path, what="file", limit=MAX_TEXT_BYTES) -> str:
    """read_user_bytes decoded as UTF-8; a leading byte-order mark is dropped (an editor's
    "UTF-8 with BOM" is the same text)."""
    from .errors import CalibkitError
    data = read_user_bytes(path, what, limit)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise CalibkitError(f"{path}: not UTF-8 text (byte {e.start}), not a {what}") from None


def loads_user_json(text, where, what="JSON file"):
    """json.loads for a user's file: NaN, Infinity, a number beyond float range, an integer of
    more than MAX_JSON_DIGITS digits and nesting too deep for the parser are refused
    (CalibkitError naming `where`), not turned into inf, a huge int or a crash."""
    from .errors import CalibkitError

    class _Refused(ValueError):
        def __init__(self, token, why):
            at = text.find(token)  # the first place the token is written: its line, for the message
            line = f" at line {text.count(chr(10), 0, at) + 1}" if at >= 0 else ""
            super().__init__(f"{why}{line}")

    def constant(name):
        raise _Refused(name, f"{name} (JSON has no NaN or infinity)")

    def number(t):
        v = float(t)
        if v != v or v in (float("inf"), float("-inf")):
            raise _Refused(t, f"the number {t[:30]} is beyond floating-point range")
        return v

    def integer(t):
        if len(t.lstrip("-")) > MAX_JSON_DIGITS:
            raise _Refused(t, f"an integer of {len(t.lstrip('-'))} digits")
        return int(t)

    try:
        return json.loads(text, parse_constant=constant, parse_float=number, parse_int=integer)
    except _Refused as e:
        raise CalibkitError(f"{where}: not a {what}: {e}") from None
    except json.JSONDecodeError as e:
        raise CalibkitError(f"{where}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise CalibkitError(f"{where}: not a {what}: nested too deeply") from None
    except ValueError as e:  # what json's own int() refuses, for one
        raise CalibkitError(f"{where}: not a {what}: {e}") from None


def read_user_json(path, what="JSON file", limit=MAX_TEXT_BYTES):
    """The JSON document of the user's file at `path` (read_user_text, then loads_user_json)."""
    return loads_user_json(read_user_text(path, what, limit), str(path), what)
