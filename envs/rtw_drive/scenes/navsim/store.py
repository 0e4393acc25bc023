"""The compact on-disk form of imported scenes, keyed by the metric cache's content hash.

One file per pickle, ``<sha256 of the pickle's bytes>-<version>-f<FORMAT>.scene``: the scene's ``to_dict()`` with
its numeric arrays moved into one raw little-endian buffer, i.e. ``MAGIC``, the length of a JSON header (8 bytes),
the JSON header (everything else, each array replaced by its offset, shape and dtype) and the buffer. Reading it
runs no code (JSON and ``numpy.frombuffer``); it is written atomically (a temporary file, then a rename). A changed
pickle has another hash, so a stale entry is never read; a new :data:`FORMAT` (a change of the converter)
likewise. The folder: the ``cache_dir`` argument, else ``$RTW_DRIVE_CACHE_DIR``, else
``$XDG_CACHE_HOME/rtw_drive/navsim`` (``~/.cache/rtw_drive/navsim``).
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from rtw_drive.scenes.scene import Scene

#: bumped whenever the converter's output changes
FORMAT = 2
ENV_VAR = "RTW_DRIVE_CACHE_DIR"


def cache_folder(cache_dir: str | os.PathLike | bool | None) -> Path | None:
    """The folder of the on-disk form (None: disabled)."""
    if cache_dir is False:
        return None
    if cache_dir is None or cache_dir is True:
        env = os.environ.get(ENV_VAR)
        if env:
            return Path(env)
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return Path(base) / "rtw_drive" / "navsim"
    if isinstance(cache_dir, (str, os.PathLike)):
        return Path(cache_dir)
    raise ValueError(f"cache_dir must be a folder, None (the default folder) or False (none), got {cache_dir!r}")


def key(digest: str, version: str) -> str:
    return f"{digest}-{version}-f{FORMAT}"


MAGIC = b"RTWSCN01"
_DTYPES = {"f": "<f8", "i": "<i8", "u": "<i8", "b": "|b1"}


def _pack(obj: Any, chunks: list[bytes], offset: list[int]) -> Any:
    """``obj`` with its numeric (nested) lists of 4 or more numbers moved into ``chunks``."""
    if isinstance(obj, dict):
        return {k: (v if k == "metadata" else _pack(v, chunks, offset)) for k, v in obj.items()}
    if isinstance(obj, list):
        if obj and not isinstance(obj[0], (dict, str)) and obj[0] is not None:
            try:
                a = np.asarray(obj)
            except (ValueError, TypeError):
                a = None
            if a is not None and a.dtype.kind in _DTYPES and a.size >= 4:
                dtype = _DTYPES[a.dtype.kind]
                data = np.ascontiguousarray(a, dtype=dtype).tobytes()
                ref = {"__array__": [offset[0], list(a.shape), dtype]}
                chunks.append(data)
                offset[0] += len(data)
                return ref
        return [_pack(v, chunks, offset) for v in obj]
    return obj


def _unpack(obj: Any, buf: memoryview) -> Any:
    if isinstance(obj, dict):
        if len(obj) == 1 and "__array__" in obj:
            start, shape, dtype = obj["__array__"]
            count = int(np.prod(shape)) if shape else 1
            return np.frombuffer(buf, dtype=dtype, count=count, offset=start).reshape(shape)
        return {k: (v if k == "metadata" else _unpack(v, buf)) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v, buf) for v in obj]
    return obj


def get(folder: Path, name: str, source: Path) -> Scene | None:
    """The stored scene (its ``metadata["file"]`` set to ``source``), or None when absent or unreadable."""
    path = folder / f"{name}.scene"
    try:
        data = path.read_bytes()
        if data[: len(MAGIC)] != MAGIC:
            return None
        n = int.from_bytes(data[len(MAGIC) : len(MAGIC) + 8], "little")
        head = len(MAGIC) + 8
        skeleton = json.loads(data[head : head + n].decode("utf-8"))
        scene = Scene.from_dict(_unpack(skeleton, memoryview(bytearray(data))[head + n :]))
    except FileNotFoundError:
        return None
    except Exception:  # a damaged entry is rebuilt
        return None
    scene.metadata["file"] = str(source)
    return scene


def put(folder: Path, name: str, scene: Scene) -> None:
    """Store ``scene`` atomically; a folder that cannot be written gives one warning and is skipped."""
    chunks: list[bytes] = []
    skeleton = json.dumps(_pack(scene.to_dict(), chunks, [0])).encode("utf-8")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(MAGIC + len(skeleton).to_bytes(8, "little") + skeleton)
                for c in chunks:
                    f.write(c)
            os.replace(tmp, folder / f"{name}.scene")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        warnings.warn(f"cannot write the scene cache in {folder} ({exc}); pass cache_dir=False to skip it", stacklevel=4)
