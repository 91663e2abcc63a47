"""Live input: Livox point packets over UDP (SDK1 and SDK2) as frames, and replay of recordings as packets.

`open_udp_source` receives passively on a port the sensor already sends to (or, with
``handshake=SENSOR_IP``, connects to an SDK1 sensor first); `replay` plays any readable recording
to such a port. Both are for the CLI to wire (`liswarm run udp://...`, `liswarm replay`).

Modules: `packets` (decoder), `framing` (reorder, duplicates, loss, frames), `receiver` (the UDP
thread), `replay` (encoder and sender), `handshake` (SDK1 control link), `alerts` (geofence
zones and JSON-line alerts).
"""

from __future__ import annotations

# imported here, not lazily: a lazy `import liswarm.live.replay` would rebind the package's
# `replay` to the submodule (the package stays light: numpy, socket and threading only)
from liswarm.live.receiver import open_udp_source
from liswarm.live.replay import replay

__all__ = ["open_udp_source", "replay"]
