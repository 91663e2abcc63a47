"""Warp kernels of liswarm (device code only; wrappers live in liswarm/stages)."""
