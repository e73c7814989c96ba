"""Atomic file writes: a temporary file in the target folder, then ``os.replace``."""
import contextlib
import os
import tempfile


@contextlib.contextmanager
def atomic_path(path, suffix=""):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    On any exception the temporary file is removed and ``path`` is left as it was, so an
    interrupted save never leaves a half-written file. Missing folders are created; an
    ``OSError`` (no permission, a full disk, a file where a folder should be) is raised
    again with a message that names ``path``, not the temporary file.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".%s." % os.path.basename(path), suffix=suffix or ".tmp", dir=folder)
    except OSError as exc:
        raise _named(exc, path) from exc
    os.close(fd)
    # mkstemp creates 0600; give the file the mode a plain open() would (0666 & ~umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # on disk before it takes the name (a power loss: the old file)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and getattr(exc, "errno", None) is not None:
            raise _named(exc, path) from exc  # the user's path, not the temporary one
        raise


def _named(exc, path):
    """``exc`` (an OSError) again, its message naming ``path``."""
    return type(exc)(exc.errno, "cannot write %s: %s" % (path, exc.strerror or exc))


def write_text(path, text):
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)


def write_json(path, obj):
    """Write ``obj`` as JSON to ``path`` atomically (numpy scalars as floats); returns ``path``."""
    import json
    write_text(path, json.dumps(obj, indent=1, default=float))
    return path
