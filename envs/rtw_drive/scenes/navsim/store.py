"""The compact on-disk form of imported scenes, keyed by the metric cache's content hash.

One file per pickle, ``<sha256 of the pickle's bytes>-<version>-f<FORMAT>.json.gz`` (the scene's ``to_dict()``,
gzip level 1), written atomically (a temporary file, then a rename). A changed pickle has another hash, so a stale
entry is never read; a new :data:`FORMAT` (a change of the converter) likewise. The folder: the ``cache_dir``
argument, else ``$RTW_DRIVE_CACHE_DIR``, else ``$XDG_CACHE_HOME/rtw_drive/navsim`` (``~/.cache/rtw_drive/navsim``).
"""

from __future__ import annotations

import gzip
import json
import os
import tempfile
import warnings
from pathlib import Path

from rtw_drive.scenes.scene import Scene

#: bumped whenever the converter's output changes
FORMAT = 1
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


def get(folder: Path, name: str, source: Path) -> Scene | None:
    """The stored scene (its ``metadata["file"]`` set to ``source``), or None when absent or unreadable."""
    path = folder / f"{name}.json.gz"
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            scene = Scene.from_dict(json.load(f))
    except FileNotFoundError:
        return None
    except Exception:  # a damaged entry is rebuilt
        return None
    scene.metadata["file"] = str(source)
    return scene


def put(folder: Path, name: str, scene: Scene) -> None:
    """Store ``scene`` atomically; a folder that cannot be written gives one warning and is skipped."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=1, mtime=0) as f:
                f.write(json.dumps(scene.to_dict()).encode("utf-8"))
            os.replace(tmp, folder / f"{name}.json.gz")
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:
        warnings.warn(f"cannot write the scene cache in {folder} ({exc}); pass cache_dir=False to skip it", stacklevel=4)
