"""Weights files: ``NAME.safetensors`` (tensors only: no code can run on load) + ``NAME.json`` (meta).

A file that is not ours — a pickle, garbage bytes, other keys or shapes, a missing or foreign
meta file — raises `InputError`; torch.load is never used.
"""

from __future__ import annotations

import json
from pathlib import Path

from liswarm.errors import InputError

__all__ = ["FORMAT", "SHIPPED", "SHIPPED_BY_NAME", "load_weights", "meta_path", "save_weights", "shipped_weights"]

FORMAT = "liswarm-pointnet"
VERSION = 1
SHIPPED = Path(__file__).parent / "weights" / "pointnet.safetensors"
# weights shipped beside the default, chosen by name in `classify.weights`: "near" is the default
# fine-tuned on the wider world (every scan pattern, 1-300 m, many airframes, reflectivity absent):
# near, reflectivity-free drones (counter-UAV) labelled far better (44 -> 81 % of frames on the
# real-case scenes) at a cost of about 1 point on the rosette show world, so it is not the default
# (benchmarks/results/issue16_cpu_2026-12-19/near_weights/)
SHIPPED_BY_NAME = {"": SHIPPED, "default": SHIPPED, "near": SHIPPED.with_name("pointnet-near.safetensors")}


def shipped_weights(weights) -> Path:
    """The weights file of ``classify.weights``: a shipped set by name (`SHIPPED_BY_NAME`; None or ""
    = the default) or a path."""
    if weights is None:
        return SHIPPED
    return SHIPPED_BY_NAME.get(str(weights), Path(weights))


def meta_path(path: Path) -> Path:
    return Path(path).with_suffix(".json")


def save_weights(path, state_dict: dict, meta: dict) -> Path:
    """Writes ``path`` (.safetensors) and its .json meta beside it; returns the weights path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    file_meta = {"format": FORMAT, "version": str(VERSION)}
    try:
        from safetensors.torch import save_file
    except ImportError:  # a training box without safetensors: the format is simple enough to write
        _write_safetensors(path, tensors, file_meta)
    else:
        save_file(tensors, str(path), metadata=file_meta)
    meta = dict(meta, format=FORMAT, version=VERSION)
    meta_path(path).write_text(json.dumps(meta, indent=1, sort_keys=True))
    return path


_DTYPES = {"float32": "F32", "float64": "F64", "float16": "F16", "bfloat16": "BF16", "int64": "I64", "int32": "I32"}


def _write_safetensors(path: Path, tensors: dict, metadata: dict):
    """A safetensors file (8-byte header length, JSON header, raw little-endian data) without the
    safetensors package; the package reads it back."""
    import torch

    header, blobs, offset = {"__metadata__": metadata}, [], 0
    for name in sorted(tensors):
        t = tensors[name]
        dtype = _DTYPES.get(str(t.dtype).removeprefix("torch."))
        if dtype is None:
            raise InputError(f"{path}: cannot write tensor {name!r} of dtype {t.dtype}")
        blob = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
        header[name] = {"dtype": dtype, "shape": list(t.shape), "data_offsets": [offset, offset + len(blob)]}
        blobs.append(blob)
        offset += len(blob)
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # the data starts 8-byte aligned
    with Path(path).open("wb") as fh:
        fh.write(len(text).to_bytes(8, "little"))
        fh.write(text)
        for blob in blobs:
            fh.write(blob)


def load_weights(path) -> tuple[dict, dict]:
    """(state_dict of CPU tensors, meta) of a weights file written by `save_weights`.

    Raises:
        InputError: missing file, not a safetensors file, not ours, or a bad meta file.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if path.is_dir():
        path = path / SHIPPED.name
    if not path.is_file():
        raise InputError(f"{path}: weights file not found")
    try:
        with path.open("rb") as fh:
            head = fh.read(8)
        header_len = int.from_bytes(head, "little") if len(head) == 8 else -1
        # a safetensors file starts with the length of its JSON header; pickles and zip files do not
        if header_len <= 0 or header_len > min(path.stat().st_size - 8, 100_000_000):
            raise InputError(f"{path}: not a safetensors weights file")
        state = load_file(str(path))
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as fh:
            file_meta = fh.metadata() or {}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise InputError(f"{path}: not a safetensors weights file ({type(exc).__name__})") from None
    if file_meta.get("format") != FORMAT:
        raise InputError(f"{path}: not a liswarm weights file (format {file_meta.get('format')!r})")
    mpath = meta_path(path)
    if not mpath.is_file():
        raise InputError(f"{mpath}: meta file of the weights not found")
    try:
        meta = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError(f"{mpath}: not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f"{mpath}: not a liswarm weights meta file")
    if meta.get("version") != VERSION:
        raise InputError(f"{mpath}: weights version {meta.get('version')!r}, this liswarm reads {VERSION}")
    return state, meta
