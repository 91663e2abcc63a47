"""Live input: Livox point packets over UDP (SDK1 and SDK2) as frames, and replay of recordings as packets.

`open_udp_source` receives passively on a port the sensor already sends to; `replay` plays any
readable recording to such a port. Both are for the CLI to wire (`liswarm run udp://...`,
`liswarm replay`).
"""

from __future__ import annotations

__all__ = ["open_udp_source", "replay"]


def open_udp_source(url: str, **kwargs):
    """A running receiver on udp://HOST:PORT; see `liswarm.live.receiver.open_udp_source`."""
    from liswarm.live.receiver import open_udp_source as _open

    return _open(url, **kwargs)


def replay(path, url: str, **kwargs):
    """Plays a recording as Livox packets to udp://HOST:PORT; see `liswarm.live.replay.replay`."""
    from liswarm.live.replay import replay as _replay

    return _replay(path, url, **kwargs)
