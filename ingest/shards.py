"""Write one session's samples into webdataset tar shards, atomically and deterministically.

Shards are named ``{split}/{session}-{part:04d}.tar`` under the output root, so a session's
shards are known before they exist and a rerun of a finished session can be skipped. Each
shard is written under a temporary name and renamed only when complete: a killed job leaves
at most a ``.tmp`` file, never a partial shard. Tar headers carry no wall-clock time, so the
same samples always give the same bytes (and the same digest).

Output goes through ``pyarrow.fs``, so the root may be a local path or a URI
(``file://``, ``s3://``, ``gs://``).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import pyarrow.fs as pafs
import webdataset as wds

from ingest.schema import ShardSample, encode_sample

DEFAULT_MAX_SAMPLES_PER_SHARD = 1000  # ECOSYSTEM.md #12: shards >= world_size x loader workers
DEFAULT_MAX_BYTES_PER_SHARD = 1 << 30
TMP_SUFFIX = ".tmp"
# Fixed tar header fields: no timestamps or user names of the machine that wrote the shard.
TAR_MTIME = 0
TAR_USER = "twostream"

_NAME_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def resolve_root(root: str) -> tuple[pafs.FileSystem, str]:
    """A pyarrow filesystem and the path inside it for a local path or a URI."""
    if "://" in root:
        return pafs.FileSystem.from_uri(root)
    return pafs.LocalFileSystem(), str(root)


def safe_file_stem(session: str) -> str:
    """A session name usable in file names everywhere (one rule for shards and records)."""
    return _NAME_UNSAFE.sub("-", session)


def shard_name(split: str, session: str, part: int) -> str:
    """Relative path of a session's ``part``-th shard, e.g. ``train/drive-03-0000.tar``."""
    return f"{split}/{safe_file_stem(session)}-{part:04d}.tar"


@dataclass(frozen=True)
class ShardInfo:
    """What one written shard holds."""

    name: str  # relative to the output root
    num_samples: int
    num_bytes: int
    sha256: str
    keys: tuple[str, ...]


class _HashingStream:
    """File-like wrapper that hashes and counts everything written through it."""

    def __init__(self, stream: pafs.NativeFile) -> None:
        self.stream = stream
        self.digest = hashlib.sha256()
        self.num_bytes = 0

    def write(self, data: bytes) -> int:
        self.digest.update(data)
        self.num_bytes += len(data)
        return self.stream.write(data)

    def flush(self) -> None:
        self.stream.flush()


def _chunks(
    samples: Iterable[ShardSample], max_samples: int, max_bytes: int
) -> Iterator[list[dict]]:
    """Group encoded samples into shards by count and by (approximate, member) size."""
    chunk: list[dict] = []
    size = 0
    for sample in samples:
        encoded = encode_sample(sample)
        sample_bytes = sum(len(v) for k, v in encoded.items() if k != "__key__")
        if chunk and (len(chunk) >= max_samples or size + sample_bytes > max_bytes):
            yield chunk
            chunk, size = [], 0
        chunk.append(encoded)
        size += sample_bytes
    if chunk:
        yield chunk


def write_session_shards(
    samples: Iterable[ShardSample],
    *,
    root: str,
    split: str,
    session: str,
    max_samples: int = DEFAULT_MAX_SAMPLES_PER_SHARD,
    max_bytes: int = DEFAULT_MAX_BYTES_PER_SHARD,
) -> list[ShardInfo]:
    """Write ``samples`` (one session, in order) into shards under ``root``.

    Returns:
        One ``ShardInfo`` per shard, in part order (empty when there are no samples).
    """
    if max_samples < 1 or max_bytes < 1:
        raise ValueError("shards need room for at least one sample")
    fs, base = resolve_root(root)
    fs.create_dir(f"{base}/{split}", recursive=True)
    infos = []
    for part, chunk in enumerate(_chunks(samples, max_samples, max_bytes)):
        name = shard_name(split, session, part)
        final, tmp = f"{base}/{name}", f"{base}/{name}{TMP_SUFFIX}"
        with fs.open_output_stream(tmp) as stream:
            hashing = _HashingStream(stream)
            writer = wds.TarWriter(hashing, mtime=TAR_MTIME, user=TAR_USER, group=TAR_USER)
            for encoded in chunk:
                writer.write(encoded)
            writer.close()
        fs.move(tmp, final)
        infos.append(
            ShardInfo(
                name=name,
                num_samples=len(chunk),
                num_bytes=hashing.num_bytes,
                sha256=hashing.digest.hexdigest(),
                keys=tuple(e["__key__"] for e in chunk),
            )
        )
    return infos
