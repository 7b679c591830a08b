"""Result files: JSON, written atomically (temporary file + rename), schema-tagged.

Orbit files carry "schema": "slipgen.orbit/1"; branch files "slipgen.branch/1". Both are plain
JSON (readable from MATLAB with jsondecode and from Python with json); docs/file-formats.md
describes every field.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import ModelError


def _plain(o):
    """A JSON-ready copy: numpy values as Python ones, NaN/inf (not JSON) as null."""
    if isinstance(o, dict):
        return {k: _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, (int, np.integer)):
        return int(o)
    if o is None or isinstance(o, str):
        return o
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _umask() -> int:
    """The process's umask (read without changing it where /proc says it)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def dumps(data) -> str:
    return json.dumps(_plain(data), indent=1)


def write_json(path: str | Path, data, durable: bool = True) -> Path:
    """Write JSON atomically: readers see the old file or the whole new one, never a part.

    durable=True also fsyncs before the rename (survives power loss, not only a crash)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dumps(data)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())      # mkstemp's 0600 -> what open() would give
        with os.fdopen(fd, "w") as f:
            f.write(text)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def read_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelError(f"no such file: {path}") from None
    except json.JSONDecodeError as e:
        raise ModelError(f"{path} is not valid JSON (line {e.lineno}: {e.msg})") from None
    except UnicodeDecodeError:
        raise ModelError(f"{path} is not valid JSON (not UTF-8 text)") from None


def _format_multiplier(mu, label):
    re_, im = mu
    if label and abs(complex(re_, im)) < 1e-12:       # a trivial zero, as computed
        s = "~0"
    else:
        s = f"{re_:.6g}" + (f"{im:+.6g}i" if abs(im) > 1e-12 else "")
    return s + (f" ({label})" if label else "")


def format_multipliers(mus, labels) -> str:
    """Multipliers as text, repeats of the same entry written once with a count (x3)."""
    out: list[list] = []
    for mu, lab in zip(mus, labels):
        s = _format_multiplier(mu, lab)
        if out and out[-1][0] == s:
            out[-1][1] += 1
        else:
            out.append([s, 1])
    return ", ".join(s if k == 1 else f"{s} x{k}" for s, k in out)
