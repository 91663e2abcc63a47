"""PCD (Point Cloud Library) files: ascii, binary and binary_compressed, any fields.

Fields read: ``x y z`` (required), intensity from ``intensity`` / ``reflectivity`` / ``i``
(taken as the Livox 0-255 scale as stored), per-point time from ``t`` / ``time`` /
``timestamp`` / ``offset_time`` / ``time_offset`` (see `liswarm.io._common.split_time_field` for
units). Other fields are ignored. liswarm's writer adds a header comment
``# liswarm time_s=<s> index=<n>`` that its reader uses as the frame start; other readers skip it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from liswarm.frame import Frame
from liswarm.io._common import Cloud, bad, split_time_field
from liswarm.io.lzf import lzf_decompress

__all__ = ["load_pcd", "write_pcd"]

_INTENSITY = ("intensity", "reflectivity", "i")
_TIME = ("t", "time", "timestamp", "offset_time", "time_offset")
_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
          ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_HEADER_MAX = 1 << 16  # a PCD header is a dozen short lines
_META = re.compile(r"#\s*liswarm\s+time_s=(\S+)\s+index=(\S+)")


def _parse_header(path, raw: bytes):
    end = raw.find(b"\nDATA")
    if raw.startswith(b"DATA"):
        end = -1
    elif end < 0:
        raise bad(path, "byte 0", "no DATA line in the PCD header (not a PCD file, or truncated header)")
    line_end = raw.find(b"\n", end + 1)
    if line_end < 0:
        line_end = len(raw)
    try:
        text = raw[: line_end].decode("ascii")
    except UnicodeDecodeError as err:
        raise bad(path, f"byte {err.start}", "non-ASCII byte in the PCD header") from None
    head: dict[str, list[str]] = {}
    time_s = None
    for line in text.splitlines():
        words = line.split()
        if not words:
            continue
        if words[0][0] == "#":
            m = _META.match(line.strip())
            if m:
                try:
                    time_s = float(m.group(1))
                except ValueError:
                    raise bad(path, "header", f"bad liswarm time_s comment {line.strip()!r}") from None
            continue
        head[words[0].upper()] = words[1:]
    return head, line_end + 1, time_s


_DTYPES: dict[tuple, tuple[np.dtype, list[str], list[int]]] = {}  # field layouts seen (a folder shares one)


def _dtype(path, head) -> tuple[np.dtype, list[str], list[int]]:
    key = tuple(tuple(head[k]) if k in head else None for k in ("FIELDS", "SIZE", "TYPE", "COUNT", "DATA"))
    hit = _DTYPES.get(key)
    if hit is None:
        hit = _build_dtype(path, head)  # raises on a bad layout, which is then never cached
        if len(_DTYPES) < 256:
            _DTYPES[key] = hit
    return hit[0], list(hit[1]), list(hit[2])


def _build_dtype(path, head) -> tuple[np.dtype, list[str], list[int]]:
    for key in ("FIELDS", "SIZE", "TYPE", "DATA"):
        if key not in head:
            raise bad(path, "header", f"missing {key} line")
    names = head["FIELDS"]
    count = head.get("COUNT", ["1"] * len(names))
    if not (len(head["SIZE"]) == len(head["TYPE"]) == len(count) == len(names)):
        raise bad(path, "header", f"FIELDS/SIZE/TYPE/COUNT lengths differ ({len(names)}, {len(head['SIZE'])}, "
                                 f"{len(head['TYPE'])}, {len(count)})")
    fields, counts, seen = [], [], {}
    for name, size, typ, cnt in zip(names, head["SIZE"], head["TYPE"], count):
        try:
            code = _TYPES[(typ.upper(), int(size))]
            cnt_i = int(cnt)
        except (KeyError, ValueError):
            raise bad(path, "header", f"field {name!r}: unsupported TYPE {typ} SIZE {size} COUNT {cnt}") from None
        if cnt_i < 1:
            raise bad(path, "header", f"field {name!r}: COUNT must be >= 1, got {cnt_i}")
        # PCL pads with fields named "_"; make every name unique for the structured dtype
        key = name if name not in seen else f"{name}__{seen[name]}"
        seen[name] = seen.get(name, 0) + 1
        fields.append((key, code, (cnt_i,)) if cnt_i > 1 else (key, code))
        counts.append(cnt_i)
    return np.dtype(fields), [f[0] for f in fields], counts


def _point_count(path, head) -> int:
    try:
        width = int(head.get("WIDTH", ["0"])[0])
        height = int(head.get("HEIGHT", ["1"])[0])
        points = int(head["POINTS"][0]) if "POINTS" in head else width * height
    except (ValueError, IndexError):
        raise bad(path, "header", "WIDTH/HEIGHT/POINTS must be integers") from None
    if points < 0:
        raise bad(path, "header", f"POINTS must be >= 0, got {points}")
    return points


def _read_body(path, raw: bytes, start: int, head, dtype: np.dtype, names, counts, points: int) -> np.ndarray:
    kind = head["DATA"][0].lower() if head["DATA"] else ""
    body = memoryview(raw)[start:]
    if kind == "binary":
        need = points * dtype.itemsize
        if len(body) < need:
            raise bad(path, f"byte {start}", f"binary data truncated: {points} points need {need} bytes, "
                                              f"file has {len(body)}")
        return np.frombuffer(body, dtype=dtype, count=points)
    if kind == "binary_compressed":
        if len(body) < 8:
            raise bad(path, f"byte {start}", "binary_compressed size header truncated")
        csize, usize = (int(v) for v in np.frombuffer(body, "<u4", 2))  # Python ints: no u32 wrap-around
        need = points * dtype.itemsize
        if usize != need:
            raise bad(path, f"byte {start + 4}", f"uncompressed size {usize} != {points} points x "
                                                  f"{dtype.itemsize} bytes")
        if usize > 264 * csize // 2 + 64:  # LZF expands at most ~132x: refuse to allocate for a lie
            raise bad(path, f"byte {start}", f"uncompressed size {usize} is impossible for {csize} compressed bytes")
        if 8 + csize > len(body):
            raise bad(path, f"byte {start}", f"compressed size {csize} points past the end "
                                              f"({len(body) - 8} bytes follow)")
        try:
            flat = lzf_decompress(body[8 : 8 + csize], usize)
        except ValueError as err:
            raise bad(path, f"byte {start + 8}", f"corrupt LZF data: {err}") from None
        # compressed PCD stores field after field (column-major)
        out = np.empty(points, dtype=dtype)
        pos = 0
        for name in names:
            sub = dtype.fields[name][0]
            nbytes = sub.itemsize * points
            out[name] = np.frombuffer(flat, dtype=sub, count=points, offset=pos)
            pos += nbytes
        return out
    if kind == "ascii":
        total = sum(counts)
        try:
            values = np.array(bytes(body).split(), dtype=np.float64)
        except ValueError:
            raise bad(path, f"byte {start}", "ascii data has a non-numeric value") from None
        if values.size < points * total:
            raise bad(path, f"byte {start}", f"ascii data truncated: {points} points x {total} values "
                                              f"need {points * total}, file has {values.size}")
        table = values[: points * total].reshape(points, total)
        out = np.empty(points, dtype=dtype)
        col = 0
        for name, cnt in zip(names, counts):
            out[name] = table[:, col] if cnt == 1 else table[:, col : col + cnt]
            col += cnt
        return out
    raise bad(path, "header", f"unsupported DATA {kind!r} (valid: ascii, binary, binary_compressed)")


def _read_aligned(path: Path) -> tuple[np.ndarray, int]:
    """The file's bytes in a uint8 array, placed so that its binary body starts 8-byte aligned.

    Returns (buffer, where the file starts in it). NumPy copies and converts unaligned fields
    through a slow buffered path (~3x), and the body starts wherever the text header ends.
    """
    try:
        with open(path, "rb", buffering=0) as f:
            head = f.read(4096)
            end = head.find(b"\nDATA")
            line_end = head.find(b"\n", end + 1) if end >= 0 else -1
            shift = (-(line_end + 1)) % 8 if line_end >= 0 else 0
            size = os.fstat(f.fileno()).st_size
            buf = np.empty(shift + max(size, len(head)), np.uint8)
            buf[shift : shift + len(head)] = np.frombuffer(head, np.uint8)
            got = len(head)
            view = memoryview(buf)[shift + got :]
            while view.nbytes:  # readinto can return less than asked; 0 = end of file
                k = f.readinto(view)
                if not k:
                    break
                got += k
                view = view[k:]
    except OSError as err:
        raise bad(path, "", f"cannot read: {err.strerror}") from None
    return buf[: shift + got], shift


def load_pcd(path) -> Cloud:
    """Reads one PCD file.

    Returns:
        A `Cloud` (one frame): points [N, 3], reflectivity or None, offsets or None, and
        the frame time when the file carries it.

    Raises:
        InputError: wrong header, a missing x/y/z field, or data shorter than the header says.
    """
    path = path if isinstance(path, Path) else Path(path)
    raw, start_hint = _read_aligned(path)
    first = raw[start_hint : start_hint + 4096].tobytes()  # the header, nearly always
    data = first.find(b"\nDATA")
    if data < 0 or first.find(b"\n", data + 1) < 0:
        first = raw[start_hint : start_hint + _HEADER_MAX].tobytes()
    head, start, time_s = _parse_header(path, first)
    start += start_hint
    dtype, names, counts = _dtype(path, head)
    points = _point_count(path, head)
    rec = _read_body(path, raw, start, head, dtype, names, counts, points)
    lower = {n.lower(): n for n in names if "__" not in n}
    missing = [a for a in "xyz" if a not in lower]
    if missing:
        raise bad(path, "header", f"no {'/'.join(missing)} field (fields: {' '.join(head['FIELDS'])})")
    fields = [dtype.fields[lower[a]] for a in "xyz"]
    if any(f[0].shape for f in fields):
        raise bad(path, "header", "field x, y or z has COUNT > 1")
    # one 1-D copy per axis: NumPy copies a strided [N, 3] view of records ~3x slower
    xyz = np.empty((points, 3), np.float32)
    for i, a in enumerate("xyz"):
        xyz[:, i] = rec[lower[a]]
    refl = next((rec[lower[n]].astype(np.float32) for n in _INTENSITY if n in lower and rec[lower[n]].ndim == 1), None)
    offset, finite = None, False
    tname = next((lower[n] for n in _TIME if n in lower and rec[lower[n]].ndim == 1), None)
    if tname is not None:
        # contiguous first: min/max and the checks that follow run ~2x faster on packed values
        t = np.ascontiguousarray(rec[tname])
        offset, start_s = split_time_field(t)
        finite = offset is t  # handed back as it is only once its min and max were found finite
        if start_s is not None and time_s is None:
            time_s = start_s
    return Cloud(points=xyz, reflectivity=refl, offset_s=offset, time_s=time_s, finite_offsets=finite)


def write_pcd(path, frame: Frame, *, binary: bool = True) -> Path:
    """Writes one frame as a PCD v0.7 file with float32 fields ``x y z intensity t``.

    Args:
        path: output file.
        frame: the frame; ``intensity`` = reflectivity (NaN where unknown), ``t`` = offset_s [s].
        binary: binary data (default) or ascii.

    Returns:
        The path written.
    """
    path = Path(path)
    n = frame.point_count
    rec = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<f4")])
    rec["x"], rec["y"], rec["z"] = frame.points[:, 0], frame.points[:, 1], frame.points[:, 2]
    rec["intensity"] = frame.reflectivity
    rec["t"] = frame.offset_s
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        f"# liswarm time_s={frame.time_s!r} index={frame.index}\n"
        "VERSION 0.7\nFIELDS x y z intensity t\nSIZE 4 4 4 4 4\nTYPE F F F F F\nCOUNT 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {'binary' if binary else 'ascii'}\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        if binary:
            f.write(rec.tobytes())
        else:
            table = np.column_stack([rec[k] for k in rec.dtype.names]).astype(np.float64)
            np.savetxt(f, table, fmt="%.9g")
    return path
