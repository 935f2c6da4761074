"""Wireshark's POWERLINK dissector reads what the fast path writes.

Every frame type, with many seeded random field values, goes into two captures: raw Ethernet
(EtherType 0x88AB, the DS 301 multicast or unicast destination MAC, padded to 60 octets) and
POWERLINK/UDP (Ethernet/IPv4/UDP port 3819, built with scapy). tshark must read back every
field, find nothing malformed and raise no expert warning or error. SDO frames come as whole
conversations (connection set-up, expedited and segmented transfers both ways, aborts) with
valid sequence numbers, because the dissector tracks them; a segmented transfer must
reassemble to exactly the octets the fast path put in its segments.
"""
from __future__ import annotations

import datetime as dt
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from hypothesis import strategies as st
from scapy.layers.inet import IP, UDP
from scapy.layers.l2 import Ether

import epl
from epl.constants import (ETH_MIN_FRAME, ETHERTYPE_EPL, MAC_ASND, MAC_PRES, MAC_SOA, MAC_SOC,
                           UDP_PORT_EPL, NMTCommandId, SdoAbortCode, SdoCommandId, SdoSegmentation)
from epl.frames import encode_padded, IdentResponse, NMTCommand, PReq, PRes, Sdo, SdoCommand, SoA, SoC
from epltools.pcap import PcapWriter
from tests.epl import frame_strategies as fs
from tests.helpers import needs_tool

TSHARK = shutil.which("tshark")
pytestmark = needs_tool("tshark")

PER_TYPE = 30
T0 = 1_700_000_000_000_000_000


# ---- the frames --------------------------------------------------------------------------------

#: NMTCommandData sized as each command defines it (Wireshark reads these fixed sizes)
_NMT_DATA_SIZE = {NMTCommandId.NMT_NET_HOST_NAME_SET: 32, NMTCommandId.NMT_FLUSH_ARP_ENTRY: 1,
                  NMTCommandId.NMT_PUBLISH_TIME: 6}
_DNA = 0x2D  # NMTDNA: not a command of this stack, and Wireshark parses it differently


@st.composite
def nmt_command(draw: st.DrawFn) -> NMTCommand:
    cid = draw(st.sampled_from(NMTCommandId))
    if cid.is_extended:
        data = epl.frames.node_list_to_bits(draw(st.sets(fs.u8, max_size=8)))
    elif cid in _NMT_DATA_SIZE:
        n = _NMT_DATA_SIZE[cid]
        data = draw(st.binary(min_size=n, max_size=n))
    else:
        data = draw(st.binary(max_size=40))
    return NMTCommand(dst=draw(fs.u8), src=draw(fs.u8), command_id=cid, command_data=data)


#: host names as DS 301 wants them (a DNS label): Wireshark shows them as ASCII
_host = st.text("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-", max_size=32)
STRATEGIES = dict(fs.BY_TYPE)
STRATEGIES[IdentResponse] = st.builds(lambda f, h: f._replace(host_name=h), fs.ident_response, _host)
STRATEGIES[NMTCommand] = nmt_command()
del STRATEGIES[Sdo]  # SDO frames come as conversations, below

_INDICES = st.one_of(st.integers(0x2000, 0x5FFF).map(lambda i: (i, None)),
                     st.sampled_from([(0x1006, 4), (0x1F92, 4), (0x1600, 8), (0x1A00, 8)]))


@st.composite
def od_target(draw: st.DrawFn) -> tuple[bytes, int]:
    """Index, SubIndex and reserved octet of a ByIndex command, and the object's value size."""
    index, size = draw(_INDICES)
    sub = draw(st.integers(1, 0x40)) if size == 8 else draw(fs.u8) if size is None else 0
    return struct.pack("<HBx", index, sub), size if size else draw(st.integers(1, 96))


class _Conversation:
    """Builds the frames of one SDO connection with sequence numbers as DS 301 §6.3.2.3 counts
    them: the send number goes up by one with every frame, the receive number is the peer's
    last send number."""

    def __init__(self, client: int, server: int) -> None:
        self.client, self.server = client, server
        self.seq = {client: 0, server: 0}
        self.frames: list[Sdo] = [Sdo(server, client, 0, 1, 0, 1),
                                  Sdo(client, server, 0, 1, 0, 2)]

    def send(self, src: int, command: SdoCommand | None = None) -> None:
        dst = self.server if src == self.client else self.client
        self.seq[src] = (self.seq[src] + 1) % 64
        self.frames.append(Sdo(dst, src, self.seq[dst], 2, self.seq[src], 2, command))

    def segmented(self, src: int, tid: int, cid: int, response: bool,
                  parts: list[bytes]) -> None:
        dst = self.server if src == self.client else self.client
        size = sum(map(len, parts))
        for i, part in enumerate(parts):
            kind = (SdoSegmentation.INITIATE if i == 0 else SdoSegmentation.COMPLETE
                    if i == len(parts) - 1 else SdoSegmentation.SEGMENT)
            self.send(src, SdoCommand(tid, cid, response, False, kind,
                                      size if i == 0 else None, part))
            if i < len(parts) - 1:
                self.send(dst)  # the peer acknowledges the segment


WBI, RBI = SdoCommandId.WRITE_BY_INDEX, SdoCommandId.READ_BY_INDEX


@st.composite
def sdo_conversation(draw: st.DrawFn, client: int, server: int) -> list[Sdo]:
    """A connection and a few expedited transfers (writes, reads, aborts)."""
    c = _Conversation(client, server)
    for tid in draw(st.lists(fs.u8, min_size=1, max_size=6, unique=True)):
        target, size = draw(od_target())
        value = draw(st.binary(min_size=size, max_size=size))
        kind = draw(st.sampled_from(["write", "read", "abort"]))
        if kind == "write":
            c.send(client, SdoCommand(tid, WBI, payload=target + value))
            c.send(server, SdoCommand(tid, WBI, response=True))
        elif kind == "read":
            c.send(client, SdoCommand(tid, RBI, payload=target))
            c.send(server, SdoCommand(tid, RBI, response=True, payload=value))
        else:
            c.send(client, SdoCommand(tid, draw(st.sampled_from([WBI, RBI])), payload=target))
            code = draw(st.sampled_from(SdoAbortCode))
            c.send(server, SdoCommand(tid, WBI, response=True, abort=True,
                                      payload=struct.pack("<I", code)))
    return c.frames


#: the shortest segment data here: a frame of at least 60 octets, so no Ethernet padding;
#: Wireshark 4.0 takes a padded frame's padding into the reassembly, ignoring SegmentSize
MIN_SEGMENT = 30


@st.composite
def segmented_transfer(draw: st.DrawFn, client: int, server: int) -> list[Sdo]:
    """A connection carrying one segmented WriteByIndex (client to server) or ReadByIndex
    (server to client): initiate with DataSize, segments, complete, each acknowledged."""
    c = _Conversation(client, server)
    tid = draw(fs.u8)
    target, _ = draw(od_target())
    parts = draw(st.lists(st.binary(min_size=MIN_SEGMENT, max_size=400), min_size=2, max_size=5))
    if draw(st.booleans()):
        c.segmented(client, tid, WBI, False, [target + parts[0], *parts[1:]])
        c.send(server, SdoCommand(tid, WBI, response=True))
    else:
        c.send(client, SdoCommand(tid, RBI, payload=target))
        c.segmented(server, tid, RBI, True, parts)
        c.send(client)
    return c.frames


def all_frames() -> list[epl.Frame]:
    frames: list[epl.Frame] = []
    for cls, strategy in STRATEGIES.items():
        frames += fs.sample(strategy, PER_TYPE)
    pairs = [(240, 1), (240, 2), (240, 3), (1, 2), (17, 240)]
    for client, server in pairs:
        # one after the other: each starts with a new connection, as the dissector expects
        for conversation in fs.sample(sdo_conversation(client, server), 4, seed=client + server):
            frames += conversation
    return frames


def ethernet(frame: epl.Frame) -> bytes:
    dst = {SoC: MAC_SOC, PRes: MAC_PRES, SoA: MAC_SOA}.get(type(frame))
    if dst is None:
        # PReq is unicast to the CN (DS 301 §4.6.1.1.3); ASnd goes to the ASnd multicast group
        dst = bytes.fromhex("00111e0000") + bytes([frame.dst]) if isinstance(frame, PReq) \
            else MAC_ASND
    src = bytes.fromhex("00111e0000") + bytes([frame.src])
    eth = dst + src + ETHERTYPE_EPL.to_bytes(2, "big") + frame.encode()
    return eth.ljust(ETH_MIN_FRAME, b"\0")


def udp(frame: epl.Frame) -> bytes:
    """A POWERLINK/UDP datagram, padded like an Ethernet frame (epl.frames.encode_padded)."""
    return bytes(Ether(src="00:11:1e:00:00:01", dst="00:11:1e:00:00:02")
                 / IP(src=f"192.168.100.{frame.src}", dst=f"192.168.100.{frame.dst}")
                 / UDP(sport=UDP_PORT_EPL, dport=UDP_PORT_EPL) / encode_padded(frame))


def write_pcap(path: Path, packets: list[bytes]) -> None:
    with path.open("wb") as f:
        w = PcapWriter(f)
        for i, p in enumerate(packets):
            w.write(T0 + i * 1_000, p)


# ---- reading tshark ----------------------------------------------------------------------------

_TIME = re.compile(r"(\w{3}) +(\d+), (\d{4}) (\d\d):(\d\d):(\d\d)\.(\d{9}) UTC")


def _ns(text: str) -> int:
    m = _TIME.fullmatch(text)
    assert m, f"not a tshark UTC time: {text!r}"
    mon, day, year, h, mi, s, frac = m.groups()
    t = dt.datetime.strptime(f"{mon} {day} {year} {h}:{mi}:{s}", "%b %d %Y %H:%M:%S")
    epoch = int(t.replace(tzinfo=dt.timezone.utc).timestamp())
    return epoch * 1_000_000_000 + int(frac)


def _int(text: str) -> int:
    return int(text, 0)


def _hex(text: str) -> bytes:
    return bytes.fromhex(text.replace(":", ""))


def _text(text: str) -> str:
    return text


def _bool(text: str) -> bool:
    return {"1": True, "0": False, "True": True, "False": False}[text]


def _list(conv):  # noqa: ANN001, ANN202 - a parser of a '|'-joined repeated field
    return lambda text: [conv(x) for x in text.split("|")] if text else []


def expected(frame: epl.Frame, padding: int, udp_encap: bool) -> dict[str, tuple]:
    """tshark field -> (parser, value) that Wireshark must show for this frame."""
    e: dict[str, tuple] = {"epl.mtyp": (_int, int(frame.MESSAGE_TYPE))}
    if not udp_encap:  # the dissector leaves the node IDs out of POWERLINK/UDP frames
        e["epl.dest"] = (_int, frame.dst)
        e["epl.src"] = (_int, frame.src)
    if isinstance(frame, SoC):
        e.update({"epl.soc.mc": (_bool, frame.mc), "epl.soc.ps": (_bool, frame.ps),
                  "epl.soc.nettime": (_ns, frame.net_time),
                  "epl.soc.relativetime": (_int, frame.relative_time)})
    elif isinstance(frame, (PReq, PRes)):
        p = "epl.preq" if isinstance(frame, PReq) else "epl.pres"
        e.update({f"{p}.ms": (_bool, frame.ms), f"{p}.rd": (_bool, frame.rd),
                  f"{p}.pdov": (_int, frame.pdo_version),
                  f"{p}.size": (_int, len(frame.payload)), "payload": (None, frame.payload)})
        if isinstance(frame, PReq):
            e["epl.preq.ea"] = (_bool, frame.ea)
        else:
            e.update({"epl.pres.stat": (_int, frame.nmt_status), "epl.pres.en": (_bool, frame.en),
                      "epl.pres.pr": (_int, frame.pr), "epl.pres.rs": (_int, frame.rs)})
    elif isinstance(frame, SoA):
        e.update({"epl.soa.stat": (_int, frame.nmt_status), "epl.soa.ea": (_bool, frame.ea),
                  "epl.soa.er": (_bool, frame.er),
                  "epl.soa.svid": (_int, int(frame.requested_service_id)),
                  "epl.soa.svtg": (_int, frame.requested_service_target),
                  "epl.soa.eplv": (_int, frame.epl_version)})
    else:
        e["epl.asnd.svid"] = (_int, int(frame.SERVICE_ID))
        e.update(_expected_asnd(frame, padding))
    return e


def _expected_asnd(f: epl.Frame, padding: int) -> dict[str, tuple]:
    kind = type(f).__name__
    if kind == "IdentResponse":
        p = "epl.asnd.ires."
        return {p + "en": (_bool, f.en), p + "ec": (_bool, f.ec), p + "pr": (_int, f.pr),
                p + "rs": (_int, f.rs), p + "state": (_int, f.nmt_status),
                p + "eplver": (_int, f.epl_version), p + "features": (_int, f.feature_flags),
                p + "mtu": (_int, f.mtu), p + "pollinsize": (_int, f.poll_in_size),
                p + "polloutsizes": (_int, f.poll_out_size),
                p + "resptime": (_int, f.response_time),
                p + "devicetype": (_int, f.device_type & 0xFFFF),
                p + "devicetype.add": (_int, f.device_type >> 16),
                p + "vendorid": (_int, f.vendor_id), p + "productcode": (_int, f.product_code),
                p + "revisionno": (_int, f.revision_number),
                p + "serialno": (_int, f.serial_number),
                p + "vendorext1": (_int, f.vendor_specific_ext1),
                p + "confdate": (_int, f.verify_configuration_date),
                p + "conftime": (_int, f.verify_configuration_time),
                p + "appswdate": (_int, f.application_sw_date),
                p + "appswtime": (_int, f.application_sw_time),
                p + "ip": (_text, f.ip_address), p + "subnet": (_text, f.subnet_mask),
                p + "gateway": (_text, f.default_gateway), p + "hostname": (_text, f.host_name),
                p + "vendorext2": (_hex, f.vendor_specific_ext2)}
    if kind == "StatusResponse":
        p = "epl.asnd.sres."
        # Wireshark lists every whole 20 octets after the 18-octet header as an entry: the
        # terminator, the zeroed entry up to STATUS_RESPONSE_MIN_LEN and any padding included
        listed = (len(f.encode()) + padding - 18) // 20
        extra = [epl.ErrorEntry(0, 0, 0, 0)] * (listed - len(f.error_entries))
        entries = list(f.error_entries) + extra
        seb = f.static_error_bit_field
        return {p + "en": (_bool, f.en), p + "ec": (_bool, f.ec), p + "pr": (_int, f.pr),
                p + "rs": (_int, f.rs), p + "stat": (_int, f.nmt_status),
                "epl.asnd.res.seb.bit0": (_int, seb[0] & 1),
                "epl.asnd.res.seb.bit7": (_int, seb[0] >> 7),
                "epl.asnd.res.seb.devicespecific_err": (_hex, seb[2:]),
                p + "el.entry.type": (_list(_int), [x.entry_type for x in entries]),
                p + "el.entry.code": (_list(_int), [x.error_code for x in entries]),
                p + "el.entry.time": (_list(_ns), [x.time_stamp for x in entries]),
                p + "el.entry.add": (_list(_int), [x.additional_information for x in entries])}
    if kind == "NMTRequest":
        p = "epl.asnd.nmtrequest."
        data = f.requested_command_data + bytes(padding)
        return {p + "rcid": (_int, int(f.requested_command_id)),
                p + "rct": (_int, f.requested_command_target),
                p + "rcd": (_hex, data) if data else ("absent", None)}
    if kind == "NMTCommand":
        p = "epl.asnd.nmtcommand."
        data = f.command_data + bytes(padding)
        e = {p + "cid": (_int, int(f.command_id))}
        if f.command_id == NMTCommandId.NMT_NET_HOST_NAME_SET:
            e[p + "nmtnethostnameset.hn"] = (_hex, data[:32])
        elif f.command_id == NMTCommandId.NMT_FLUSH_ARP_ENTRY:
            e[p + "nmtflusharpentry.nid"] = (_int, data[0])
        elif f.command_id == NMTCommandId.NMT_PUBLISH_TIME:
            e[p + "nmtpublishtime.dt"] = (_hex, data[:6])
        elif f.command_id == NMTCommandId.NMT_RESET_NODE and any(data[:2]):
            e[p + "resetnode_reason"] = (_int, int.from_bytes(data[:2], "little"))
        elif data:
            e[p + "cdat"] = (_hex, data)
        return e
    if kind == "Sdo":
        p = "epl.asnd.sdo."
        e = {p + "seq.receive.sequence.number": (_int, f.receive_sequence_number),
             p + "seq.receive.con": (_int, f.receive_con),
             p + "seq.send.sequence.number": (_int, f.send_sequence_number),
             p + "seq.send.con": (_int, f.send_con)}
        c = f.command
        if c is not None:
            e.update({p + "cmd.transaction.id": (_int, c.transaction_id),
                      p + "cmd.response": (_int, int(c.response)),
                      p + "cmd.abort": (_int, int(c.abort)),
                      p + "cmd.segmentation": (_int, int(c.segmentation))})
            if c.segment_size:  # Wireshark shows CommandID and size only for a non-empty one
                e[p + "cmd.command.id"] = (_int, int(c.command_id))
                e[p + "cmd.segment.size"] = (_int, c.segment_size)
            if c.data_size is not None:
                e[p + "cmd.data.size"] = (_int, c.data_size)
            if c.abort:
                code = int.from_bytes(c.payload, "little")
                # Wireshark 4.0 declares this field FT_UINT8 (it keeps the low octet only); the
                # Info column has the whole UNSIGNED32
                e[p + "cmd.abort.code"] = (_int, code & 0xFF)
                e["_ws.col.Info"] = (lambda text: f"Abort:0x{code:08X}" in text, True)
        return e
    raise AssertionError(kind)


_PAYLOAD_FIELDS = ("data.data", "epl.od.data.uint")
_EXPERT = ("_ws.expert.severity", "_ws.expert.message", "_ws.malformed")


def tshark_fields(pcap: Path, fields: list[str]) -> list[dict[str, str]]:
    cmd = [TSHARK, "-r", str(pcap), "-n", "-T", "fields", "-E", "occurrence=a",
           "-E", "aggregator=|", "-E", "separator=\t"]
    for name in fields:
        cmd += ["-e", name]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=True)
    rows = [line.split("\t") for line in out.stdout.splitlines()]
    return [dict(zip(fields, row)) for row in rows]


def check_capture(pcap: Path, frames: list[epl.Frame], udp_encap: bool,
                  extra: tuple[str, ...] = ()) -> list[dict[str, str]]:
    """Every expected field of every frame as tshark shows it, nothing malformed, no expert
    note of any severity, nothing "Illegal" in the Info column; returns tshark's rows."""
    exp = [expected(f, len(encode_padded(f)) - len(f.encode()), udp_encap) for f in frames]
    fields = sorted({k for e in exp for k in e if k != "payload"} | set(_PAYLOAD_FIELDS)
                    | set(_EXPERT) | {"_ws.col.Info"} | set(extra))
    rows = tshark_fields(pcap, fields)
    assert len(rows) == len(frames)
    problems = []
    for i, (frame, row, e) in enumerate(zip(frames, rows, exp), start=1):
        if row["_ws.expert.severity"] or row["_ws.malformed"] or "Illegal" in row["_ws.col.Info"]:
            problems.append(f"frame {i} {frame!r}: expert {row['_ws.expert.message']!r} "
                            f"info {row['_ws.col.Info']!r}")
        for name, (parse, value) in e.items():
            if name == "payload":
                got = (_hex(row["data.data"]) if row["data.data"] else
                       int(row["epl.od.data.uint"]).to_bytes(len(value), "little")
                       if row["epl.od.data.uint"] else b"")
            elif parse == "absent":
                got = None if not row[name] else row[name]
            elif name == "_ws.col.Info":
                got = parse(row[name])
            else:
                got = parse(row[name]) if row[name] or parse in (_list, _text) else None
            if got != value:
                problems.append(f"frame {i} {type(frame).__name__} {name}: tshark {row[name]!r}"
                                f" expected {value!r}")
    assert not problems, "\n".join(problems[:30])
    verbose = subprocess.run([TSHARK, "-r", str(pcap), "-n", "-V"], capture_output=True,
                             text=True, timeout=60, check=True).stdout
    assert "Malformed" not in verbose
    return rows


@pytest.fixture(scope="module")
def frames() -> list[epl.Frame]:
    return all_frames()


def test_every_frame_type_reads_back_in_wireshark_over_ethernet(frames, tmp_path) -> None:
    pcap = tmp_path / "epltools.pcap"
    write_pcap(pcap, [ethernet(f) for f in frames])
    check_capture(pcap, frames, udp_encap=False)


def test_every_frame_type_reads_back_in_wireshark_over_udp(frames, tmp_path) -> None:
    pcap = tmp_path / "epl_udp.pcap"
    write_pcap(pcap, [udp(f) for f in frames])
    check_capture(pcap, frames, udp_encap=True)


SEGMENTED = [(240, 1), (240, 2), (1, 240), (3, 240)]


@pytest.mark.parametrize("transport", ["ethernet", "udp"])
def test_segmented_sdo_transfers_reassemble_to_the_segments_octets(transport, tmp_path) -> None:
    """Initiate (with DataSize), segments and complete reassemble in Wireshark to exactly the
    DataSize field and the data of every segment, with no expert note. One capture per
    transfer: the dissector keeps its reassembly state per capture, not per connection.

    SegmentSize counts every octet after the 8-octet command header, the initiate's DataSize
    included, as openPOWERLINK's SDO client sends it (its initiate's SegmentSize is the whole
    segment after the fixed header). Wireshark 4.0 cannot settle this: it takes a segment's
    data to the end of the frame whatever SegmentSize says (so both readings reassemble alike
    here, and a padded short segment reassembles with its padding). The wire check below pins
    the reading instead.
    """
    p = "epl.asnd.sdo.cmd."
    extra = (p + "reassembled.length", p + "reassembled.data", p + "fragment.count")
    wrap = ethernet if transport == "ethernet" else udp
    for n, (client, server) in enumerate(SEGMENTED):
        frames = fs.sample(segmented_transfer(client, server), 3, seed=n)[-1]  # not the minimal one
        pcap = tmp_path / f"sdo_{n}.pcap"
        write_pcap(pcap, [wrap(f) for f in frames])
        rows = check_capture(pcap, frames, udp_encap=transport == "udp", extra=extra)
        segments = [(f, row) for f, row in zip(frames, rows)
                    if f.command is not None and f.command.segmentation]
        first, last = segments[0][0].command, segments[-1]
        whole = struct.pack("<I", first.data_size) + b"".join(f.command.payload for f, _ in segments)
        for f, _ in segments:
            assert f.command.segment_size == len(f.encode()) - 16  # 4 ASnd+4 sequence+8 header
        assert "Message Reassembled" in last[1]["_ws.col.Info"], last[1]
        assert _int(last[1][p + "reassembled.length"]) == len(whole)
        assert _hex(last[1][p + "reassembled.data"]) == whole
        assert _int(last[1][p + "fragment.count"]) == len(segments)
