"""Device names: every public call takes ``device=`` ("cpu", "cuda:0", None)."""

from __future__ import annotations

from liswarm.errors import InputError

__all__ = ["init_warp", "resolve_device"]

_warp_ready = False


# Warp's native library prints this on every machine without an NVIDIA driver (CI, laptops);
# liswarm falls back to the CPU by design, so the line is noise on stderr there.
_NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"


def init_warp():
    """Imports and initialises Warp once, quietly; returns the module."""
    global _warp_ready
    import warp as wp

    if not _warp_ready:
        if hasattr(wp, "LOG_WARNING"):  # Warp >= 1.19 replaced `quiet` by log levels
            wp.config.log_level = wp.LOG_WARNING
        else:
            wp.config.quiet = True
        _init_filtering_native_stderr(wp)
        _warp_ready = True
    return wp


def _init_filtering_native_stderr(wp) -> None:
    """Runs ``wp.init()`` with the process's fd 2 captured; re-emits all but the no-driver notice."""
    import os
    import sys
    import tempfile

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real fd 2 (embedded interpreters): init plainly
        wp.init()
        return
    with tempfile.TemporaryFile(mode="w+b") as capture:
        os.dup2(capture.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        capture.seek(0)
        text = capture.read().decode(errors="replace")
    kept = [line for line in text.splitlines() if _NO_DRIVER_NOTICE not in line]
    if kept:
        print("\n".join(kept), file=sys.stderr)


def resolve_device(device=None, like=None) -> str:
    """The Warp device name to run on.

    Args:
        device: "cpu", "cuda", "cuda:N" or None. None takes the device of ``like`` (a
            ``wp.array``) when given, else Warp's default device.
        like: an optional array whose device wins when ``device`` is None.

    Raises:
        InputError: for an unknown name or a CUDA device that is not present.
    """
    wp = init_warp()
    if device is None:
        if like is not None and hasattr(like, "device"):
            return str(like.device)
        return str(wp.get_device())
    name = str(device)
    if name == "cuda":
        name = "cuda:0"
    if name != "cpu" and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise InputError(f"device: unknown device {device!r} (use 'cpu' or 'cuda:N')")
    if name.startswith("cuda") and name not in {str(d) for d in wp.get_cuda_devices()}:
        raise InputError(
            f"device: {name} is not available on this machine (CUDA devices: {wp.get_cuda_device_count()})"
        )
    return name
