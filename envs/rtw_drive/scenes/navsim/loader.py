"""Reading NAVSIM metric caches: paths -> pickles -> :class:`~rtw_drive.Scene` (docs/navsim.md).

:func:`load_metric_caches` takes a cache root (every ``*.pkl`` below it), a metadata CSV (nuPlan's
``save_cache_metadata`` output: header ``file_name``, one pickle path per line), a list of pickle paths, or one
pickle. Each pickle is decompressed (lzma), read with the restricted unpickler
(:mod:`~rtw_drive.scenes.navsim.unpickler`) and converted (:mod:`~rtw_drive.scenes.navsim.convert`); converted
scenes are kept in a compact on-disk form keyed by the pickle's content hash (:mod:`~rtw_drive.scenes.navsim.store`),
so a second load skips both steps.
"""

from __future__ import annotations

import csv
import hashlib
import lzma
import os
import pickle
import warnings
from collections.abc import Sequence
from pathlib import Path

from rtw_drive.scenes.navsim import store
from rtw_drive.scenes.navsim.convert import VERSIONS, CacheFormatError, cache_to_scene, detect_version
from rtw_drive.scenes.navsim.unpickler import UnsafePickleError, loads
from rtw_drive.scenes.scene import Scene

PathLike = str | os.PathLike
#: the ``version`` values: "auto" detects it from the cache's fields
VERSION_CHOICES = ("auto", *VERSIONS)


class MetricCacheError(ValueError):
    """A metric cache (or a path given as one) cannot be read; the one-line message names the file and the problem."""

    def __init__(self, path: PathLike | str, problem: str) -> None:
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: {problem}")


def _check_version(version: str) -> str:
    aliases = {"v1.1": "v1_1", "1.1": "v1_1", "2": "v2"}
    v = aliases.get(version, version) if isinstance(version, str) else version
    if v not in VERSION_CHOICES:
        raise ValueError(f"version must be one of {list(VERSION_CHOICES)}, got {version!r}")
    return v


def _read_csv(path: Path) -> list[Path]:
    """The pickles a metadata CSV lists, resolved: as written if that exists, else relative to the folders above
    the CSV, else (paths of another machine) the last four parts ``log/type/token/file`` below the cache root."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise MetricCacheError(path, f"cannot read the metadata CSV ({exc})") from exc
    if not rows or [c.strip() for c in rows[0]][:1] != ["file_name"]:
        raise MetricCacheError(path, "not a metric-cache metadata CSV (expected the header 'file_name')")
    root = path.parent.parent  # <cache root>/metadata/<name>.csv
    bases = [root, root.parent, Path.cwd()]
    out = []
    for row in rows[1:]:
        if not row or not row[0].strip():
            continue
        p = Path(row[0].strip())
        candidates = [p] if p.is_absolute() else [b / p for b in bases]
        candidates.append(root.joinpath(*p.parts[-4:]))
        out.append(next((c for c in candidates if c.is_file()), candidates[0]))
    if not out:
        raise MetricCacheError(path, "the metadata CSV lists no metric caches")
    return out


def resolve_paths(path: PathLike | Sequence[PathLike]) -> list[Path]:
    """The pickle paths ``path`` stands for: a folder (every ``*.pkl`` below it, sorted), a metadata CSV, a list of
    pickles, or one pickle. An empty folder or a missing path raises :class:`MetricCacheError`."""
    if isinstance(path, (str, os.PathLike)):
        p = Path(path)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*.pkl") if q.is_file())
            if not found:
                raise MetricCacheError(p, "no metric caches (*.pkl) in this folder")
            return found
        if not p.exists():
            raise MetricCacheError(p, "no such file or folder")
        if p.suffix.lower() == ".csv":
            return _read_csv(p)
        return [p]
    paths = [Path(q) for q in path]
    if not paths:
        raise ValueError("path: an empty list of metric caches")
    return paths


def read_bytes(path: Path) -> bytes:
    """The raw (compressed) bytes of a pickle; :class:`MetricCacheError` if the file cannot be read."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise MetricCacheError(path, f"cannot read the file ({exc.strerror or exc})") from exc


def decode(raw: bytes, path: Path, version: str = "auto") -> Scene:
    """The scene of one metric cache from its raw bytes (lzma, else plain pickle)."""
    try:
        data = lzma.decompress(raw)
    except lzma.LZMAError as exc:
        if raw[:1] != b"\x80":  # not a plain pickle either
            raise MetricCacheError(path, f"not a valid lzma file, truncated or corrupt ({exc})") from exc
        data = raw
    except EOFError as exc:
        raise MetricCacheError(path, "truncated lzma file (the compressed stream ends early)") from exc
    try:
        cache = loads(data)
    except UnsafePickleError as exc:
        raise MetricCacheError(path, str(exc)) from exc
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise MetricCacheError(path, f"not a readable pickle ({type(exc).__name__}: {exc})") from exc
    try:
        v = detect_version(cache) if version == "auto" else version
        return cache_to_scene(cache, v, file=str(path), token=path.parent.name if path.name.endswith(".pkl") else None)
    except CacheFormatError as exc:
        raise MetricCacheError(path, str(exc)) from exc


def load_metric_cache(path: PathLike, *, version: str = "auto", cache_dir: PathLike | bool | None = None) -> Scene:
    """One metric cache as a :class:`Scene`; see :func:`load_metric_caches`. Errors raise :class:`MetricCacheError`."""
    version = _check_version(version)
    path = Path(path)
    raw = read_bytes(path)
    folder = store.cache_folder(cache_dir)
    key = None
    if folder is not None:
        key = store.key(hashlib.sha256(raw).hexdigest(), version)
        hit = store.get(folder, key, path)
        if hit is not None:
            return hit
    scene = decode(raw, path, version)
    if folder is not None and key is not None:
        store.put(folder, key, scene)
    return scene


def load_metric_caches(
    path: PathLike | Sequence[PathLike],
    *,
    version: str = "auto",
    cache_dir: PathLike | bool | None = None,
    on_error: str = "warn",
) -> list[Scene]:
    """NAVSIM metric caches as :class:`~rtw_drive.Scene`\\ s (docs/navsim.md), in the order of ``path``.

    No NAVSIM or nuPlan install is needed: the pickles are read with an unpickler that allows only the classes a
    metric cache names (anything else is refused, naming it).

    :param path: a cache root (every ``*.pkl`` below it, sorted), a metadata CSV (``file_name`` header, one pickle
        path per line), a list of pickle paths, or one pickle
    :param version: "auto" (default: v1.1 or v2 from the MetricCache's fields), "v1_1" or "v2"
    :param cache_dir: where converted scenes are kept, keyed by the pickle's content hash: None (default:
        ``$RTW_DRIVE_CACHE_DIR``, else ``~/.cache/rtw_drive/navsim``), a folder, or False (no on-disk copy)
    :param on_error: "warn" (default: skip unreadable files with one warning counting them; raise if none can be
        read) or "raise" (the first unreadable file raises)
    :return: one scene per pickle: ``scene_id`` the NAVSIM token, ``metadata`` with ``token``, ``log_name``,
        ``version``, ``timepoint_us``, ``file`` and what the import substituted (``human_source``, ``past_source``)
    :raises MetricCacheError: one line naming the file and the problem
    """
    version = _check_version(version)
    if on_error not in ("warn", "raise"):
        raise ValueError(f"on_error must be 'warn' or 'raise', got {on_error!r}")
    paths = resolve_paths(path)
    scenes, errors = [], []
    for p in paths:
        try:
            scenes.append(load_metric_cache(p, version=version, cache_dir=cache_dir))
        except MetricCacheError as exc:
            if on_error == "raise" or len(paths) == 1:
                raise
            errors.append(exc)
    if errors:
        if not scenes:
            raise MetricCacheError(errors[0].path, f"{errors[0].problem} (and none of the {len(paths)} files could be read)")
        warnings.warn(
            f"skipped {len(errors)} of {len(paths)} metric caches that could not be read; first: {errors[0]}", stacklevel=2
        )
    return scenes
