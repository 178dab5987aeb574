"""Write one session's samples into webdataset tar shards, atomically and deterministically.

Shards are named ``{split}/{session}-{part:04d}.tar`` under the output root, so a session's
shards are known before they exist and a rerun of a finished session can be skipped. Each
shard is written under a temporary name and renamed only when complete: a killed job leaves
at most a ``.tmp`` file, never a partial shard. Tar headers carry no wall-clock time, so the
same samples always give the same bytes (and the same digest).

The tar stream is the one ``webdataset.TarWriter`` writes (members sorted by name, mode 0444,
fixed owner, tarfile's end-of-archive padding), byte for byte, but the common member header is
packed here rather than by ``tarfile`` (its PAX header logic costs ~35 us a member, more than
copying a 20 KiB JPEG), and every frame is hashed once although three samples store it: the
shard's ``digest`` is the XXH3-128 of its member list (name, size, XXH3-128 of the bytes), not
of the file, and identifies the same content. XXH3 (a non-cryptographic 128-bit hash: a
content identifier for lineage, not a defence against forgery) runs at ~10 GB/s here, sha256
at ~1 GB/s, which alone took longer than ``tar`` takes to copy the frames.

Output goes through ``pyarrow.fs``, so the root may be a local path or a URI
(``file://``, ``s3://``, ``gs://``).
"""

from __future__ import annotations

import contextlib
import re
import tarfile
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import pyarrow.fs as pafs
import xxhash

from ingest.schema import ShardSample, encode_sample

DEFAULT_MAX_SAMPLES_PER_SHARD = 1000  # docs/ecosystem.md #12: shards >= world_size x loader workers
DEFAULT_MAX_BYTES_PER_SHARD = 1 << 30
TMP_SUFFIX = ".tmp"
# Fixed tar header fields: no timestamps or user names of the machine that wrote the shard.
TAR_MTIME = 0
TAR_USER = "twostream"
TAR_MODE = 0o444  # webdataset.TarWriter's
_USTAR_NAME_BYTES = 100
_USTAR_MAX_SIZE = 8**11 - 1  # 11 octal digits
# Fixed parts of a regular-file ustar header around name, size and checksum (tarfile's
# itn(): zero-padded octal and a NUL).
_MODE_UID_GID = b"%07o\0" % TAR_MODE + b"0000000\0" * 2
_AFTER_CHECKSUM = (
    b"0"  # REGTYPE
    + bytes(100)  # linkname
    + tarfile.POSIX_MAGIC
    + TAR_USER.encode().ljust(32, b"\0") * 2  # uname, gname
    + bytes(8 + 8 + 155 + 12)  # devmajor, devminor (empty but for devices), prefix, padding
)
_DIGEST_CACHE = 8  # recent member bytes whose digest is kept (a frame is in 3 samples)

_NAME_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def resolve_root(root: str) -> tuple[pafs.FileSystem, str]:
    """A pyarrow filesystem and the path inside it for a local path or a URI."""
    if "://" in root:
        return pafs.FileSystem.from_uri(root)
    return pafs.LocalFileSystem(), str(root)


@contextlib.contextmanager
def atomic_output(fs: pafs.FileSystem, path: str) -> Iterator[pafs.NativeFile]:
    """An output stream whose file appears as ``path`` only once written without error: it is
    written as ``path`` + ``TMP_SUFFIX`` and renamed when the stream closes."""
    tmp = path + TMP_SUFFIX
    with fs.open_output_stream(tmp) as stream:
        yield stream
    fs.move(tmp, path)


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
    digest: str  # XXH3-128 of the member list (name, size, XXH3-128 of the bytes), see above
    keys: tuple[str, ...]


def tar_member_header(name: str, size: int) -> bytes:
    """The 512-byte header ``tarfile`` (PAX format) writes for a regular file ``name`` of
    ``size`` bytes with the shard writer's mode, owner and mtime.

    Packed directly for ASCII names of at most 100 bytes (ustar needs no extension then);
    other names go through ``tarfile`` itself.
    """
    encoded = name.encode("ascii") if name.isascii() else b""
    if not encoded or len(encoded) > _USTAR_NAME_BYTES or size > _USTAR_MAX_SIZE:
        info = tarfile.TarInfo(name)
        info.size, info.mtime, info.mode = size, TAR_MTIME, TAR_MODE
        info.uname = info.gname = TAR_USER
        return info.tobuf(tarfile.PAX_FORMAT, "utf-8", "surrogateescape")
    before = encoded.ljust(_USTAR_NAME_BYTES, b"\0") + _MODE_UID_GID
    before += b"%011o\0" % size + b"%011o\0" % TAR_MTIME
    checksum = sum(before) + sum(_AFTER_CHECKSUM) + 8 * ord(" ")  # field counted as spaces
    return before + b"%06o\0 " % checksum + _AFTER_CHECKSUM


class _MemberDigests:
    """XXH3-128 of member bytes, remembered for the last few objects (each frame's JPEG is the
    same bytes object in up to three consecutive samples)."""

    def __init__(self) -> None:
        self._recent: OrderedDict[int, tuple[bytes, bytes]] = OrderedDict()

    def __call__(self, data: bytes) -> bytes:
        hit = self._recent.get(id(data))
        if hit is not None and hit[0] is data:  # the object itself is kept: ids stay unique
            return hit[1]
        digest = xxhash.xxh3_128_digest(data)
        self._recent[id(data)] = (data, digest)
        if len(self._recent) > _DIGEST_CACHE:
            self._recent.popitem(last=False)
        return digest


def _write_tar(
    stream: pafs.NativeFile, chunk: list[dict], digests: _MemberDigests
) -> tuple[int, str]:
    """Write one shard's samples as a tar stream; returns (bytes written, content digest)."""
    listing = xxhash.xxh3_128()
    offset = 0
    for encoded in chunk:
        key = encoded["__key__"]
        for member in sorted(k for k in encoded if k != "__key__"):
            data = encoded[member]
            name = f"{key}.{member}"
            header = tar_member_header(name, len(data))  # several blocks for a PAX name
            stream.write(header)
            stream.write(data)
            padding = -len(data) % tarfile.BLOCKSIZE
            if padding:
                stream.write(bytes(padding))
            offset += len(header) + len(data) + padding
            listing.update(b"%s %d %s\n" % (name.encode(), len(data), digests(data).hex().encode()))
    # tarfile.close(): two zero blocks, then zeros up to a whole record (tar -b20).
    end = 2 * tarfile.BLOCKSIZE
    end += -(offset + end) % tarfile.RECORDSIZE
    stream.write(bytes(end))
    return offset + end, listing.hexdigest()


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
    digests = _MemberDigests()
    for part, chunk in enumerate(_chunks(samples, max_samples, max_bytes)):
        name = shard_name(split, session, part)
        with atomic_output(fs, f"{base}/{name}") as stream:
            num_bytes, digest = _write_tar(stream, chunk, digests)
        infos.append(
            ShardInfo(
                name=name,
                num_samples=len(chunk),
                num_bytes=num_bytes,
                digest=digest,
                keys=tuple(e["__key__"] for e in chunk),
            )
        )
    return infos
