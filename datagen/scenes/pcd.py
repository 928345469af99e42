"""Point-cloud file readers: PCD (ascii, binary, binary_compressed) and PLY.

PCD as documented by PCL (pointclouds.org, "The PCD (Point Cloud Data) file format"):
a text header (VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS,
DATA), then the data. ``binary`` is row-major records; ``binary_compressed`` is two
little-endian uint32 (compressed size, uncompressed size) followed by an LZF block whose
content is column-major: all of field 1, then all of field 2, ... FAST-LIO2 maps and
PCL's own samples use it. LZF (liblzf) is decoded here in pure Python/numpy so no extra
package is needed; 1.3 MB of output decodes in well under a second. ``read_pcd`` uses
pypcd4 when it is installed (a dependency: C LZF, 5x faster on the PCL scan) and this
reader otherwise; the two agree bit for bit on the shared scan (tests).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from datagen.errors import DatagenError

_PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4",
              ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("U", 8): "<u8", ("I", 8): "<i8"}  # fmt: skip


def lzf_decompress(data: bytes, expected_size: int) -> bytes:
    """Decode one liblzf block (the format of ``lzf_compress``) to exactly ``expected_size`` bytes."""
    out = bytearray()
    ip, n = 0, len(data)
    while ip < n:
        ctrl = data[ip]
        ip += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            run = ctrl + 1
            if ip + run > n:
                raise ValueError("LZF literal run past the end of the input")
            out += data[ip : ip + run]
            ip += run
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise ValueError("LZF length byte missing")
            length += data[ip]
            ip += 1
        if ip >= n:
            raise ValueError("LZF offset byte missing")
        ref = len(out) - ((ctrl & 0x1F) << 8) - data[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            raise ValueError("LZF back-reference before the start of the output")
        if ref + length <= len(out):
            out += out[ref : ref + length]
        else:  # overlapping copy: the referenced bytes repeat with period len(out) - ref
            pattern = bytes(out[ref:])
            out += (pattern * (length // len(pattern) + 1))[:length]
    if len(out) != expected_size:
        raise ValueError(f"LZF block decoded to {len(out)} bytes, header says {expected_size}")
    return bytes(out)


def read_pcd(path: Path) -> np.ndarray:
    """xyz points ``[N, 3]`` float64 of a PCD file (other fields are read and dropped).

    pypcd4 (C LZF, the field's reader) when installed; anything it refuses goes to the
    reader below, which either reads it or says in one line why not."""
    try:
        import pypcd4
    except ImportError:
        return _read_pcd_own(path)
    try:
        pc = pypcd4.PointCloud.from_path(Path(path))
        if not all(f in pc.fields for f in "xyz"):
            return _read_pcd_own(path)
        return np.asarray(pc.numpy(("x", "y", "z")), dtype=np.float64).reshape(-1, 3)
    except Exception:  # noqa: BLE001 - ours reports the problem in one line
        return _read_pcd_own(path)


def _read_pcd_own(path: Path) -> np.ndarray:
    """The PCL format read directly (module docstring)."""
    raw = Path(path).read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise DatagenError(f"{path}: PCD header has no DATA line")
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    try:
        fields = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = header["TYPE"]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        n_points = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        mode = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as e:
        raise DatagenError(f"{path}: malformed PCD header ({e})") from None
    if not all(f in fields for f in "xyz"):
        raise DatagenError(f"{path}: PCD has fields {fields}, needs x y z")
    try:
        dtypes = [np.dtype(_PCD_TYPES[(t.upper(), s)]) for t, s in zip(types, sizes)]
    except KeyError:
        raise DatagenError(f"{path}: unsupported PCD field types {types} / sizes {sizes}") from None
    body = raw[pos:]
    cols: dict[str, np.ndarray] = {}
    try:
        if mode == "ascii":
            table = np.loadtxt(body.decode("ascii").splitlines(), ndmin=2)
            k = 0
            for f, c in zip(fields, counts):
                cols[f] = table[:, k]
                k += c
        elif mode == "binary":
            rec = np.dtype([(f if c == 1 else f, d, (c,) if c > 1 else ()) for f, d, c in zip(_unique(fields), dtypes, counts)])
            arr = np.frombuffer(body, dtype=rec, count=n_points)
            cols = {f: arr[u] for f, u in zip(fields, _unique(fields))}
        elif mode == "binary_compressed":
            comp, uncomp = struct.unpack("<II", body[:8])
            data = lzf_decompress(body[8 : 8 + comp], uncomp)
            off = 0
            for f, d, c in zip(fields, dtypes, counts):
                nbytes = d.itemsize * c * n_points
                cols[f] = np.frombuffer(data[off : off + nbytes], dtype=d).reshape(n_points, c)[:, 0]
                off += nbytes
        else:
            raise DatagenError(f"{path}: unknown PCD DATA mode {mode!r}")
    except DatagenError:
        raise
    except Exception as e:
        raise DatagenError(f"{path}: cannot decode PCD data ({type(e).__name__}: {e})") from None
    return np.column_stack([np.asarray(cols[a], dtype=np.float64) for a in "xyz"])


def _unique(names: list[str]) -> list[str]:
    """PCD allows repeated field names ("_" padding); numpy record fields must be unique."""
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


def read_points(path: Path) -> np.ndarray:
    """xyz ``[N, 3]`` of a point-cloud file (.pcd, or .ply / others through trimesh)."""
    path = Path(path)
    if path.suffix.lower() == ".pcd":
        return read_pcd(path)
    import trimesh

    try:
        obj = trimesh.load(path)
    except Exception as e:
        raise DatagenError(f"{path}: cannot read point cloud ({type(e).__name__}: {e})") from None
    v = getattr(obj, "vertices", None)
    if v is None:
        raise DatagenError(f"{path}: not a point cloud")
    return np.asarray(v, dtype=np.float64)
