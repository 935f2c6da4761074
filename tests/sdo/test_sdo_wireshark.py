"""Every SDO frame of a real transfer decodes in Wireshark's epl dissector, without notes."""
from __future__ import annotations

import struct
import subprocess

from sdo_loop import Wire, cn_od

from epl import frames as fr
from epl.od import Access, DataType, var
from epltools.pcap import PcapWriter
from tests.helpers import needs_tool

pytestmark = needs_tool("tshark")


def test_transfers_decode_in_tshark(tmp_path):
    wire = Wire()
    wire.server(cn_od("camera", [var(0x2000, "Blob_DOM", DataType.DOMAIN, Access.RW, b"")]))
    c = wire.client()
    blob = bytes(range(256)) * 4
    futs = [c.write(1, 0x2000, 0, blob), c.read(1, 0x2000, 0),
            c.write(1, 0x1006, 0, struct.pack("<I", 2000)), c.read(1, 0x2FFF, 0)]
    wire.run(*futs)
    path = tmp_path / "sdo.pcap"
    with open(path, "wb") as f:
        w = PcapWriter(f)
        for i, x in enumerate(wire.log):
            eth = bytes([0, 0x11, 0x1E, 0, 0, x.dst, 0, 0x11, 0x1E, 0, 0, x.src]) + b"\x88\xab"
            w.write(1_000_000_000 + i * 1_000_000, (eth + fr.encode(x)).ljust(60, b"\0"))
        w.flush()

    def tshark(*args: str) -> list[str]:
        out = subprocess.run(["tshark", "-n", "-r", str(path), *args], capture_output=True,
                             text=True, timeout=60, check=True).stdout
        return [line for line in out.splitlines() if line.strip()]

    assert len(tshark("-Y", "epl.asnd.svid == 5")) == len(wire.log)
    assert tshark("-Y", "_ws.malformed || _ws.expert") == []
    # Wireshark reassembles both segmented transfers, and reads the abort code
    summary = tshark()
    assert sum("Message Reassembled" in line for line in summary) == 2
    assert any("Abort:0x06020000" in line for line in summary)
