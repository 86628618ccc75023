"""On-disk feature cache keyed by content hash.

One file per encoded item (a frame, a sentence): a safetensors file of named
float32 arrays at ``<root>/<key[:2]>/<key>.safetensors``. The key is the sha256 of
the cache format, the encoder name (which carries its weights fingerprint), its
options and the input's bytes, so any change to one of them misses the cache.
Writes go to a temporary file then `os.replace`, so a reader never sees half a
file; a file that cannot be read anyway (disk trouble, a killed copy) is
recomputed and rewritten, with a warning.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path

import numpy as np
import safetensors.numpy
from safetensors import SafetensorError

CACHE_FORMAT = "egoprimo-features-v1"

Item = dict[str, np.ndarray]


def default_cache_dir() -> Path:
    """`$EGOPRIMO_CACHE/features`, or `~/.cache/egoprimo/features` when it is unset."""
    root = os.environ.get("EGOPRIMO_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "egoprimo") / "features"


def file_fingerprint(path: str | os.PathLike[str]) -> str:
    """First 12 hex digits of the sha256 of a file's bytes (memoised on path, size, mtime)."""
    stat = os.stat(path)
    return _file_fingerprint(str(path), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=16)
def _file_fingerprint(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()[:12]


def content_key(encoder_name: str, options: Mapping[str, object], payload: bytes) -> str:
    """sha256 hex of (cache format, encoder name, options as sorted JSON, payload).

    Each part is length-prefixed, so no two different tuples hash the same bytes.
    """
    digest = hashlib.sha256()
    options_json = json.dumps(options, sort_keys=True).encode()
    for part in (CACHE_FORMAT.encode(), encoder_name.encode(), options_json, payload):
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)
    return digest.hexdigest()


class FeatureCache:
    """A directory of cached feature items; counts its hits and misses."""

    def __init__(self, root: str | os.PathLike[str] | None = None) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.hits = 0
        self.misses = 0

    def path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.safetensors"

    def load(self, key: str, required: Collection[str] = (), alternates: Sequence[str] = ()) -> Item | None:
        """The item stored under `key`, or None (a miss) if absent, unreadable or lacking `required`.
        alternates: other keys whose items hold the same `required` fields (an image's pooled
        features are stored with each grid's cells), read when `key`'s file is absent."""
        path = self.path(key)
        if not path.is_file():
            path = next((p for p in map(self.path, alternates) if p.is_file()), path)
        if not path.is_file():
            self.misses += 1
            return None
        try:
            item = safetensors.numpy.load_file(path)
        except (SafetensorError, OSError, ValueError) as err:
            warnings.warn(f"feature cache file {path} is unreadable ({err}); recomputing it", stacklevel=3)
            self.misses += 1
            return None
        if not set(required) <= set(item):
            warnings.warn(
                f"feature cache file {path} lacks {sorted(set(required) - set(item))}; recomputing it",
                stacklevel=3,
            )
            self.misses += 1
            return None
        self.hits += 1
        return item

    def save(self, key: str, item: Mapping[str, np.ndarray]) -> Path:
        """Write `item` under `key` atomically (temporary file, then os.replace)."""
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        data = safetensors.numpy.save({name: np.ascontiguousarray(a) for name, a in item.items()})
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{key[:8]}-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


def cached_map(
    cache: FeatureCache | None,
    keys: Sequence[str],
    compute: Callable[[list[int]], list[Item]],
    required: Collection[str] = (),
    alternates: Sequence[Sequence[str]] = (),
) -> list[Item]:
    """Items for `keys` in order: cached ones loaded, the rest computed in one call and stored.

    compute(indices) returns one item per index into `keys`. alternates (optional, one
    sequence per key): keys whose items may stand in for it (FeatureCache.load). Without a
    cache every item is computed.
    """
    if cache is None:
        return compute(list(range(len(keys))))
    others = alternates or [()] * len(keys)
    items: list[Item | None] = [cache.load(key, required, alt) for key, alt in zip(keys, others, strict=True)]
    missing = [i for i, item in enumerate(items) if item is None]
    if missing:
        for i, item in zip(missing, compute(missing), strict=True):
            cache.save(keys[i], item)
            items[i] = item
    return items  # type: ignore[return-value]  # every slot is filled now


def stack_field(items: Sequence[Item], name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Stack items[i][name] (each of `shape`) into (len(items), *shape) float32."""
    if not items:
        return np.zeros((0, *shape), np.float32)
    return np.stack([item[name] for item in items]).astype(np.float32, copy=False)
