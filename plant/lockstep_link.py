"""The plant's end of the local lockstep link (``qdelay_sitl/local_link.py``, SITL config
``lockstep_link = "local"``): once the gateway is alive, ask for its socket and, if it is on this machine,
send the states there and take the commands from there; otherwise, or when the socket closes, Zenoh."""

from __future__ import annotations

from qdelay_sitl import local_link
from qdelay_sitl.wire import keys


def attach_local_link(node, session) -> bool:
    """Connect ``node`` (a ``PlantNode`` in lockstep) to its gateway's local socket; True if it did. The
    choice is logged either way (``lockstep link: ...``)."""
    log = node.log
    vid = node.cfg.vehicle_id

    def closed() -> None:  # the reader thread, once (a send that failed first already went back to Zenoh)
        node.states.local = None
        if not node.released:
            node.report.transport = "local, then zenoh (the local socket closed)"
            log.warning("lockstep link: the local socket closed: back to Zenoh")

    link, how = local_link.connect(session, keys.lockstep_local(vid),
                                   lambda buf: node.on_command_bytes(buf, "local lockstep link"), closed)
    if link is None:
        log.warning("lockstep link: zenoh (local asked for, but %s)", how)
        return False
    node.states.local = link
    node.local_link = link
    node.report.transport = "local"
    log.info("lockstep link: %s (states and commands bypass Zenoh)", how)
    return True
