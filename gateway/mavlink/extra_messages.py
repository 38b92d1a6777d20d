"""PROTOCOL_VERSION (#300), which pymavlink 2.4.50's dialects do not generate, defined the way
``mavgen`` would (fields and CRC extra 217 computed by ``pymavlink.generator.mavparse`` from the
common.xml definition) and registered in the dialect's ``mavlink_map`` so that it packs and parses."""

from __future__ import annotations

import struct

from gateway.mavlink.transport import mavlink

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300


class MAVLink_protocol_version_message(mavlink.MAVLink_message):  # noqa: N801  (pymavlink naming)
    """Version and capability of the MAVLink protocol: version, min_version, max_version (x100),
    spec_version_hash, library_version_hash (first 8 bytes of the git hashes)."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = list(fieldnames)
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version, min_version, max_version, spec_version_hash, library_version_hash):
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = list(spec_version_hash)
        self.library_version_hash = list(library_version_hash)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(
            mav,
            self.crc_extra,
            self.unpacker.pack(
                self.version, self.min_version, self.max_version, *self.spec_version_hash, *self.library_version_hash
            ),
            force_mavlink1=force_mavlink1,
        )


mavlink.mavlink_map.setdefault(MAVLINK_MSG_ID_PROTOCOL_VERSION, MAVLink_protocol_version_message)
