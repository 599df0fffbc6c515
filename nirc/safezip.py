"""Reading zip archives (``.nirc`` artifacts, dataset ``.npz``) with bounded memory (DESIGN §9).

Before any member is decompressed, every member's declared size is checked against a per-member
and a whole-archive limit, and its compression ratio against :data:`MAX_RATIO` (a member that
expands more than that and is larger than :data:`RATIO_FLOOR` is a compressed bomb). Members are
then read streamed: ``zipfile`` never decompresses past the declared size (a member that lies about
it fails its CRC), and ``.npy`` members are parsed header first (shape × dtype must equal the
declared size, no object dtype) and decompressed straight into the array, never held twice.
The limits follow from the machine's memory (:func:`nirc.limits.memory_budget`).
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from typing import IO

import numpy as np

from nirc.errors import NircError
from nirc.limits import gib, memory_budget

MAX_RATIO = 200.0
"""Largest decompressed/compressed size of a member bigger than :data:`RATIO_FLOOR`. Real members
(weights, traces, parameters) compress far less; deflate's own limit is about 1032."""
RATIO_FLOOR = 16 * 2**20
"""Members up to this size may compress arbitrarily well (a small all-zero bias array)."""
MAX_MEMBERS = 100_000
MAX_TEXT_BYTES = 64 * 2**20
"""A JSON member (``manifest.json``) larger than this is not a manifest."""
CHUNK = 1 << 20
ALLOWED_COMPRESSION = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate"}


@dataclass(frozen=True)
class ZipLimits:
    member_bytes: int
    total_bytes: int
    max_ratio: float = MAX_RATIO
    ratio_floor: int = RATIO_FLOOR
    members: int = MAX_MEMBERS


def zip_limits() -> ZipLimits:
    """The limits on this machine: an archive, decompressed, must fit the memory budget."""
    b = memory_budget()
    return ZipLimits(member_bytes=b, total_bytes=b)


class SafeZip:
    """A zip archive opened for bounded reading; ``what`` names it in messages ("artifact")."""

    def __init__(
        self,
        path: str | os.PathLike,
        what: str = "archive",
        limits: ZipLimits | None = None,
        unreadable: str = "not a {what} (not a readable zip: {error})",
    ):
        self.path, self.what = os.fspath(path), what
        self.limits = limits or zip_limits()
        try:
            self.zip = zipfile.ZipFile(self.path)
            infos = self.zip.infolist()
        except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as e:
            error = " ".join(str(e).split())[:160] or type(e).__name__
            raise NircError(f"{self.path}: " + unreadable.format(what=what, error=error)) from None
        self.infos = {i.filename: i for i in infos}
        self._check_declared(infos)

    def __enter__(self) -> SafeZip:
        return self

    def __exit__(self, *exc) -> None:
        self.zip.close()

    def names(self) -> list[str]:
        return list(self.infos)

    def _check_declared(self, infos: list[zipfile.ZipInfo]) -> None:
        lim, p = self.limits, self.path
        if len(infos) > lim.members:
            raise NircError(f"{p}: {self.what} has {len(infos)} members, more than the limit {lim.members}")
        if len(self.infos) != len(infos):
            raise NircError(f"{p}: {self.what} holds two members of the same name")
        total = 0
        for i in infos:
            if i.flag_bits & 0x1:
                raise NircError(f"{p}: member {i.filename} is encrypted")
            if i.compress_type not in ALLOWED_COMPRESSION:
                raise NircError(
                    f"{p}: member {i.filename} uses compression method {i.compress_type}; "
                    f"a {self.what} uses {' or '.join(ALLOWED_COMPRESSION.values())}"
                )
            if i.file_size > lim.member_bytes:
                raise NircError(
                    f"{p}: member {i.filename} declares {gib(i.file_size)} decompressed, more than the "
                    f"per-member limit {gib(lim.member_bytes)} (this machine's memory budget)"
                )
            ratio = i.file_size / max(1, i.compress_size)
            if i.file_size > lim.ratio_floor and ratio > lim.max_ratio:
                raise NircError(
                    f"{p}: member {i.filename} expands {ratio:.0f}:1 ({i.compress_size} bytes to "
                    f"{gib(i.file_size)}), beyond the compression-ratio limit {lim.max_ratio:.0f}:1 for "
                    f"members over {lim.ratio_floor // 2**20} MiB: a compressed bomb, not nirc data"
                )
            total += i.file_size
        if total > lim.total_bytes:
            raise NircError(
                f"{p}: {self.what} declares {gib(total)} decompressed in all, more than the limit "
                f"{gib(lim.total_bytes)} (this machine's memory budget)"
            )

    def _info(self, name: str) -> zipfile.ZipInfo:
        try:
            return self.infos[name]
        except KeyError:
            raise NircError(f"{self.path}: {self.what} lacks {name}") from None

    def _fail(self, name: str, e: BaseException) -> NircError:
        text = " ".join(str(e).split())[:200] or type(e).__name__
        return NircError(f"{self.path}: member {name} is unreadable ({type(e).__name__}: {text})")

    def read_bytes(self, name: str, max_bytes: int | None = None) -> bytes:
        """A member's bytes, read in chunks; at most ``max_bytes`` (default: the member limit)."""
        info = self._info(name)
        cap = min(max_bytes or self.limits.member_bytes, self.limits.member_bytes)
        if info.file_size > cap:
            raise NircError(f"{self.path}: member {name} is {info.file_size} bytes, more than {cap} allowed")
        parts, n = [], 0
        try:
            with self.zip.open(info) as f:
                while chunk := f.read(CHUNK):
                    n += len(chunk)
                    if n > cap:
                        raise NircError(f"{self.path}: member {name} decompresses past {cap} bytes")
                    parts.append(chunk)
        except NircError:
            raise
        except Exception as e:  # noqa: BLE001 (zlib.error, BadZipFile (CRC), EOFError, OSError...)
            raise self._fail(name, e) from None
        return b"".join(parts)

    def read_text(self, name: str) -> str:
        try:
            return self.read_bytes(name, MAX_TEXT_BYTES).decode("utf-8")
        except UnicodeDecodeError as e:
            raise NircError(f"{self.path}: member {name} is not UTF-8 text ({e.reason})") from None

    def read_npy(self, name: str, wrap=None) -> np.ndarray:
        """A ``.npy`` member as an array: header checked against the declared size, no pickle.
        ``wrap(stream)`` may wrap the member's stream (e.g. to hash its bytes as they are read)."""
        info = self._info(name)
        try:
            with self.zip.open(info) as f:
                shape, dtype, header_len = _npy_header(f)
            if dtype.hasobject:
                raise NircError(
                    f"{self.path}: {name} is not a plain .npy array (it holds Python objects: pickled data)"
                )
            count = int(np.prod(shape, dtype=object))
            if header_len + count * dtype.itemsize != info.file_size:
                raise NircError(
                    f"{self.path}: {name} declares shape {shape} of {dtype} ({count * dtype.itemsize} bytes) "
                    f"but the member holds {info.file_size - header_len} bytes of data"
                )
            with self.zip.open(info) as f:
                return np.lib.format.read_array(wrap(f) if wrap else f, allow_pickle=False)
        except NircError:
            raise
        except Exception as e:  # noqa: BLE001 (numpy and zipfile raise many types on garbage)
            raise NircError(
                f"{self.path}: {name} is not a plain .npy array ({type(e).__name__}: "
                f"{' '.join(str(e).split())[:200]})"
            ) from None


def _npy_header(f: IO[bytes]) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, header bytes) of a ``.npy`` stream, without reading its data."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    return tuple(int(s) for s in shape), np.dtype(dtype), f.tell()
