"""Units of one plant vehicle (plant/node.py) without a Zenoh session: what a command arriving after the
flight does (found by a 30 min soak: a command appended to the ages while the report copied them broke
the report)."""

from __future__ import annotations

import logging
import threading

from _proc_helpers import loopback_config

from plant.node import PlantNode
from plant.realtime import RealtimeStepper
from qdelay_sitl import wire
from qdelay_sitl.console.settings import load_fleet


class _Pub:
    def __init__(self) -> None:
        self.n = 0

    def put(self, _buf) -> None:
        self.n += 1


class _Sample:
    def __init__(self, payload: bytes, key: str = "qdelay/uav1/outer") -> None:
        self.payload, self.key_expr = payload, key


def _node(tmp_path) -> PlantNode:
    cfg_file = loopback_config(tmp_path, "uav1", {"duration_s": 1.0, "sim": {"control_dt_s": 0.004}},
                               mode="realtime", split="outer")
    [(cfg, scen)] = load_fleet(cfg_file)
    node = PlantNode(cfg, scen, threading.Event(), logging.getLogger("test"))
    node.states.pub, node.telemetry.link_pub = _Pub(), _Pub()
    RealtimeStepper(node).start(0.0)
    return node


def _counts(node: PlantNode) -> tuple[int, int, int]:
    return node.tracker.received, len(node.ages.column), node.core.line.stats.pushed


def test_given_a_finished_flight_when_a_command_arrives_then_nothing_the_report_reads_changes(tmp_path):
    node = _node(tmp_path)
    outer = wire.encode_outer(node.vh, 0, 0.0, [0.0, 0.0, 9.81], 0.0)
    before = _counts(node)
    node._on_command(_Sample(outer))  # during the flight: counted (the control)
    during = _counts(node)
    assert during[0] == before[0] + 1 and during[1] == before[1] + 1 and during[2] > before[2]
    node.finish(1.0, 0.5)
    node._on_command(_Sample(wire.encode_outer(node.vh, 1, 0.004, [0.0, 0.0, 9.81], 0.0)))
    assert _counts(node) == during
