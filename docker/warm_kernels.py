"""Compile the numba kernels of the compose services into the image's cache at build time.

Run as the image's runtime user (its NUMBA_CACHE_DIR), once per ``CONFIG:SCENARIO[:SPLIT]`` the compose file
starts: building a ``PlantNode`` and a ``GatewayNode`` runs exactly the warm-up each process runs before it
declares itself ready (``plant/process.py``, ``gateway/process.py``), so a container's first start loads
compiled kernels (~0.5 s) instead of compiling them (~40 s: the plant's watchdog would trip). No Zenoh
session is opened (a MAVLink gateway binds its UDP ports in the build container and closes them). The
cache is keyed on the kernels' sources (``qdelay_sitl/jit.py``) and on this CPU.

    python warm_kernels.py docker:table2/0 docker-gcs:sitl docker:table2/0.2:full ...

``SPLIT`` is a service's ``--split`` (the full split's gateway runs the full-split predictor's kernels).
"""

from __future__ import annotations

import logging
import sys
import threading
import time

from gateway.process import GatewayNode
from plant.process import PlantNode
from qdelay_sitl.console.settings import load_sitl_config


def main(pairs: list[str]) -> int:
    log = logging.getLogger("warm")
    for pair in pairs:
        config, _, rest = pair.partition(":")
        scenario, _, split = rest.partition(":")
        t0 = time.monotonic()
        cfg, scen = load_sitl_config(config, scenario=scenario or None, split=split or None)
        PlantNode(cfg, scen, threading.Event(), log)
        gw = GatewayNode(cfg, scen, threading.Event(), log)
        if gw.mav is not None:
            gw.mav.close()  # its MAVLink sockets, bound in the build container only
        print(f"warm {pair}: {time.monotonic() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
