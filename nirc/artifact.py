"""The compiled artifact ``.nirc`` (DESIGN §6): a zip of ``manifest.json`` and ``.npy`` arrays.

No pickle anywhere: arrays are read with ``allow_pickle=False``; strings are 0-d unicode arrays.
Every target uses one layout::

    connections/<C>/{weight,src,dst}.npy      weight [dst, src]; src/dst name a population or input
    connections/<C>/weight.{row,col,data,shape}.npy   a large sparse weight instead, as COO triplets
                                              (nirc.sparse; the 10,000-neuron liquid: ~1 % dense)
    connections/<C>/{exp,bias}.npy            fixed point: exponent; optional connection bias
    populations/<P>/{delta_i,delta_v,v_th,bias}.npy            float targets
    populations/<P>/{du,dv,vth,bias_mant,bias_exp}.npy         fixed point
    populations/<P>/core.npy                  core id per neuron (partition pass)
    host/...                                  encoder, normalization, readout
    model.onnx                                onnx target only (raw bytes, not .npy)

``load_artifact`` checks the format, version, target, array shapes, dtypes and value ranges,
and raises ``NircError`` naming the file and the entry.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nirc.atomic import atomic_write
from nirc.errors import NircError
from nirc.jsonutil import plain
from nirc.loihi1 import EXP_RANGE, INT_POP_RANGES, WEIGHT_MANT_BOUNDS
from nirc.sparse import TRIPLET_PARTS, from_triplets, issparse, to_triplets
from nirc.targets import TARGET_NAMES, TARGETS

ARTIFACT_FORMAT = "nirc-artifact"
ARTIFACT_VERSION = 1
FLOAT_POP_PARAMS = ("delta_i", "delta_v", "v_th", "bias")
INT_POP_PARAMS = tuple(INT_POP_RANGES)

MAX_MEMBERS = 100_000
MAX_UNCOMPRESSED = 4 * 2**30


def population_key(pop: str, quantity: str) -> str:
    """Member name (without ``.npy``) of a population array, e.g. ``populations/liquid/du``."""
    return f"populations/{pop}/{quantity}"


def connection_key(conn: str, quantity: str) -> str:
    """Member name (without ``.npy``) of a connection array: weight, src, dst, exp or bias."""
    return f"connections/{conn}/{quantity}"


def put_weight(arrays: dict[str, np.ndarray], key: str, weight) -> None:
    """Store a weight under ``key``: dense as one array, scipy sparse as its triplets."""
    if issparse(weight):
        for part, a in to_triplets(weight).items():
            arrays[f"{key}.{part}"] = a
    else:
        arrays[key] = np.asarray(weight)


def get_weight(arrays: dict[str, np.ndarray], key: str, owner: str = ""):
    """The weight stored under ``key`` (dense array or CSR); KeyError when neither form is there."""
    if key in arrays:
        return arrays[key]
    parts = [f"{key}.{p}" for p in TRIPLET_PARTS]
    if all(k in arrays for k in parts):
        return from_triplets(*(arrays[k] for k in parts), owner=owner or key)
    raise KeyError(key)


@dataclass(frozen=True)
class ConnectionRecord:
    """One connection of an artifact: weight [dst, src] (float, or integer mantissas on fixed
    point), source and destination names, exponent (fixed point only) and optional bias [dst]."""

    name: str
    src: str
    dst: str
    weight: np.ndarray
    exp: int | None
    bias: np.ndarray | None


@dataclass
class Artifact:
    manifest: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    blobs: dict[str, bytes] = field(default_factory=dict)  # non-array members, e.g. model.onnx
    path: str = "<memory>"

    @property
    def target(self) -> str:
        return self.manifest["target"]

    def array(self, key: str) -> np.ndarray:
        try:
            return self.arrays[key]
        except KeyError:
            raise NircError(f"{self.path}: artifact lacks {key}.npy") from None

    def string(self, key: str) -> str:
        return str(self.array(key))

    def population_names(self) -> list[str]:
        return list(self.manifest["populations"])

    def connection_names(self) -> list[str]:
        return list(self.manifest["connections"])

    def population_array(self, pop: str, quantity: str) -> np.ndarray:
        """A population's stored parameter (``du``, ``delta_i``, ``core``, ...); NircError if absent."""
        return self.array(population_key(pop, quantity))

    def population_array_or_none(self, pop: str, quantity: str) -> np.ndarray | None:
        return self.arrays.get(population_key(pop, quantity))

    def population_size(self, pop: str) -> int:
        return int(self.manifest["populations"][pop]["size"])

    def source_size(self, name: str) -> int:
        """Channels of an input or neurons of a population."""
        m = self.manifest
        return int(m["inputs"][name]["size"] if name in m["inputs"] else m["populations"][name]["size"])

    def weight(self, conn: str):
        """Connection ``conn``'s weight [dst, src]: a dense array, or CSR when stored sparse."""
        key = connection_key(conn, "weight")
        try:
            return get_weight(self.arrays, key, f"{self.path}: {key}")
        except KeyError:
            raise NircError(f"{self.path}: artifact lacks {key}.npy") from None

    def connection(self, conn: str) -> ConnectionRecord:
        """The typed record of connection ``conn``."""
        e = self.arrays.get(connection_key(conn, "exp"))
        return ConnectionRecord(
            conn,
            self.string(connection_key(conn, "src")),
            self.string(connection_key(conn, "dst")),
            self.weight(conn),
            None if e is None else int(e),
            self.arrays.get(connection_key(conn, "bias")),
        )

    def connections(self) -> list[ConnectionRecord]:
        """Every connection, in manifest order."""
        return [self.connection(c) for c in self.connection_names()]


def string_array(s: str) -> np.ndarray:
    return np.array(str(s))


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)
    return buf.getvalue()


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        h.update(k.encode())
        h.update(_npy_bytes(arrays[k]))
    return h.hexdigest()


def save_artifact(art: Artifact, path: str | os.PathLike) -> Path:
    validate_artifact(art)

    def write(f):
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
            z.writestr("manifest.json", json.dumps(plain(art.manifest), indent=1, allow_nan=False))
            for k, a in art.arrays.items():  # insertion order: the input connection first
                z.writestr(f"{k}.npy", _npy_bytes(a))
            for k, b in art.blobs.items():
                z.writestr(k, b)

    return atomic_write(path, write)


def load_artifact(path: str | os.PathLike) -> Artifact:
    path = str(path)
    if not os.path.isfile(path):
        raise NircError(f"{path}: no such artifact file")
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise NircError(f"{path}: not a .nirc artifact (not a readable zip: {e})") from None
    with z:
        infos = z.infolist()
        if len(infos) > MAX_MEMBERS or sum(i.file_size for i in infos) > MAX_UNCOMPRESSED:
            raise NircError(f"{path}: artifact too large ({len(infos)} members)")
        names = {i.filename for i in infos}
        if "manifest.json" not in names:
            raise NircError(f"{path}: artifact lacks manifest.json")
        try:
            manifest = json.loads(z.read("manifest.json"))
        except Exception as e:
            raise NircError(f"{path}: manifest.json is not valid JSON ({type(e).__name__}: {e})") from None
        _check_header(manifest, path)
        arrays: dict[str, np.ndarray] = {}
        blobs: dict[str, bytes] = {}
        for name in sorted(names - {"manifest.json"}):
            try:
                data = z.read(name)
            except Exception as e:
                raise NircError(f"{path}: member {name} is unreadable ({type(e).__name__}: {e})") from None
            if name.endswith(".npy"):
                try:
                    arrays[name[:-4]] = np.load(io.BytesIO(data), allow_pickle=False)
                except Exception as e:
                    raise NircError(
                        f"{path}: {name} is not a plain .npy array ({type(e).__name__}: {e})"
                    ) from None
            else:
                blobs[name] = data
    art = Artifact(manifest, arrays, blobs, path)
    validate_artifact(art)
    return art


def _check_header(m: Any, path: str) -> None:
    if not isinstance(m, dict):
        raise NircError(f"{path}: manifest.json is not an object")
    if m.get("format") != ARTIFACT_FORMAT:
        raise NircError(f"{path}: format {m.get('format')!r} is not {ARTIFACT_FORMAT!r}")
    v = m.get("version")
    if not isinstance(v, int) or v < 1:
        raise NircError(f"{path}: bad artifact version {v!r}")
    if v > ARTIFACT_VERSION:
        raise NircError(
            f"{path}: artifact format version {v} is newer than this nirc reads "
            f"({ARTIFACT_VERSION}); upgrade nirc"
        )
    if m.get("target") not in TARGETS:
        raise NircError(f"{path}: unknown target {m.get('target')!r}; known: {', '.join(TARGET_NAMES)}")
    for key in ("populations", "connections", "inputs", "semantics"):
        if not isinstance(m.get(key), dict):
            raise NircError(f"{path}: manifest lacks {key!r}")


def validate_artifact(art: Artifact) -> None:
    """Shapes, dtypes and ranges of every entry the manifest names (all problems collected)."""
    m, p = art.manifest, art.path
    _check_header(m, p)
    problems: list[str] = []
    sizes: dict[str, int] = {}
    for name, inp in m["inputs"].items():
        sizes[name] = int(inp["size"])
    fixed = TARGETS[m["target"]].integer
    for name, pop in m["populations"].items():
        n = sizes[name] = int(pop["size"])
        for q in INT_POP_PARAMS if fixed else FLOAT_POP_PARAMS:
            a = art.arrays.get(population_key(name, q))
            if a is None:
                problems.append(f"population {name}: missing {q}")
                continue
            if a.shape not in ((), (n,)):
                problems.append(f"population {name}: {q} has shape {a.shape}, expected () or ({n},)")
                continue
            if fixed:
                if a.dtype.kind not in "iu":
                    problems.append(f"population {name}: {q} must be integer, got {a.dtype}")
                    continue
                lo, hi = INT_POP_RANGES[q]
                if a.size and (a.min() < lo or a.max() > hi):
                    problems.append(
                        f"population {name}: {q} range [{a.min()}, {a.max()}] exceeds [{lo}, {hi}]"
                    )
            elif a.dtype.kind != "f" or not np.all(np.isfinite(a)):
                problems.append(f"population {name}: {q} must be finite float")
    for name in m["connections"]:
        try:
            w = get_weight(art.arrays, connection_key(name, "weight"), f"{p}: connection {name}")
            src = str(art.arrays[connection_key(name, "src")])
            dst = str(art.arrays[connection_key(name, "dst")])
        except KeyError as e:
            problems.append(f"connection {name}: missing {e.args[0]}.npy")
            continue
        if src not in sizes or dst not in m["populations"]:
            problems.append(f"connection {name}: {src} -> {dst} names an unknown node")
            continue
        if w.shape != (sizes[dst], sizes[src]):
            problems.append(
                f"connection {name}: weight shape {w.shape}, expected ({sizes[dst]}, {sizes[src]})"
            )
            continue
        if issparse(w):
            w = w.data  # the stored values: the checks below are on values only
        if fixed:
            e = art.arrays.get(connection_key(name, "exp"))
            if w.dtype.kind not in "iu":
                problems.append(f"connection {name}: weight mantissas must be integer, got {w.dtype}")
            elif w.size and (w.min() < WEIGHT_MANT_BOUNDS[0] or w.max() > WEIGHT_MANT_BOUNDS[1]):
                lo, hi = WEIGHT_MANT_BOUNDS
                problems.append(
                    f"connection {name}: weight mantissa range [{w.min()}, {w.max()}] exceeds [{lo}, {hi}]"
                )
            if e is None or e.shape != () or not (EXP_RANGE[0] <= int(e) <= EXP_RANGE[1]):
                lo, hi = EXP_RANGE
                problems.append(f"connection {name}: exponent must be a scalar in [{lo}, {hi}], got {e}")
        elif w.dtype.kind != "f" or not np.all(np.isfinite(w)):
            problems.append(f"connection {name}: weight must be finite float")
        b = art.arrays.get(connection_key(name, "bias"))
        if b is not None and b.shape != (sizes[dst],):
            problems.append(f"connection {name}: bias shape {b.shape}, expected ({sizes[dst]},)")
    if problems:
        raise NircError(f"{p}: invalid artifact:\n  " + "\n  ".join(problems))
