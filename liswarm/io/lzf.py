"""LZF decompression (the codec of PCD ``binary_compressed``), with a pure-Python fallback."""

from __future__ import annotations

__all__ = ["lzf_decompress"]


def lzf_decompress(data: bytes, size: int, *, native: bool = True) -> bytes:
    """Decompresses an LZF block to exactly `size` bytes.

    Uses the `lzf` C extension (python-lzf) when installed, else a pure-Python decoder of the
    same format (liblzf's lzf_d.c). Each control byte `c` is either a literal run (c < 32:
    copy c + 1 bytes) or a back-reference (length c >> 5, +1 extra byte when 7, + 2; distance
    ((c & 31) << 8) + next byte + 1).

    Raises:
        ValueError: a malformed stream (reference before the start, output overrun or underrun);
            callers turn it into an `InputError` naming the file.
    """
    if native:
        try:
            import lzf  # python-lzf / python-neo-lzf: ~100x faster than the loop below
        except ImportError:
            pass
        else:
            out = lzf.decompress(bytes(data), size + 1) if size else b""
            if out is None or len(out) != size:
                raise ValueError(f"LZF stream decodes to {0 if out is None else len(out)} bytes, expected {size}")
            return out
    return _decompress_py(memoryview(data).tobytes(), size)


def _decompress_py(src: bytes, size: int) -> bytes:
    out = bytearray(size)
    ip, op, n = 0, 0, len(src)
    while ip < n:
        ctrl = src[ip]
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n:
                raise ValueError(f"LZF literal run at input byte {ip - 1} passes the end of the input")
            if op + length > size:
                raise ValueError(f"LZF literal run at input byte {ip - 1} overruns the {size}-byte output")
            out[op : op + length] = src[ip : ip + length]
            ip += length
            op += length
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise ValueError("LZF stream ends inside a back-reference")
            length += src[ip]
            ip += 1
        if ip >= n:
            raise ValueError("LZF stream ends inside a back-reference")
        ref = op - ((ctrl & 0x1F) << 8) - src[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            raise ValueError(f"LZF back-reference at input byte {ip - 2} points before the output start")
        if op + length > size:
            raise ValueError(f"LZF back-reference at input byte {ip - 2} overruns the {size}-byte output")
        dist = op - ref
        if dist >= length:
            out[op : op + length] = out[ref : ref + length]
        else:  # overlapping copy repeats the last `dist` bytes
            pattern = bytes(out[ref:op])
            reps = -(-length // dist)
            out[op : op + length] = (pattern * reps)[:length]
        op += length
    if op != size:
        raise ValueError(f"LZF stream decodes to {op} bytes, expected {size}")
    return bytes(out)
