"""Hypothesis strategies producing valid fast-path frame objects of every DS 301 frame type.

"Valid" means: every field inside the range DS 301 gives it, so the frame encodes, and the
frame is the one its bytes decode to (a few encodings are ambiguous on the wire and are left
out here, each with its reason below).
"""
from __future__ import annotations

import ipaddress

import hypothesis

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from epl.constants import NMTCommandId, RequestedServiceId, SdoCommandId, SdoSegmentation
from epl.frames import (MAX_ERROR_ENTRIES, MAX_PDO_PAYLOAD, ErrorEntry, IdentResponse, NMTCommand,
                        NMTRequest, PReq, PRes, Sdo, SdoCommand, SoA, SoC, StatusResponse)

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
u64 = st.integers(0, 0xFFFF_FFFF_FFFF_FFFF)
u3 = st.integers(0, 7)
#: NETTIME: UNSIGNED32 seconds + nanoseconds below 10^9, held as ns since the epoch
net_time = st.builds(lambda s, ns: s * 1_000_000_000 + ns, u32, st.integers(0, 999_999_999))
ipv4 = u32.map(lambda n: str(ipaddress.IPv4Address(n)))
#: host names: any latin-1, NUL inside too, but not at the end (trailing NULs are the field's
#: padding, so a name ending in NUL would not come back)
host_name = st.text(st.characters(max_codepoint=255), max_size=32).filter(
    lambda s: not s.endswith("\0"))
def payload(max_size: int) -> st.SearchStrategy[bytes]:
    """Mostly small payloads (the cell's PDOs are a few octets), sometimes up to the limit."""
    any_size = st.integers(0, max_size).flatmap(lambda n: st.binary(min_size=n, max_size=n))
    return st.one_of(st.binary(max_size=min(64, max_size)), any_size)


soc = st.builds(SoC, dst=u8, src=u8, mc=st.booleans(), ps=st.booleans(), net_time=net_time,
                relative_time=u64)
preq = st.builds(PReq, dst=u8, src=u8, ms=st.booleans(), ea=st.booleans(), rd=st.booleans(),
                 pdo_version=u8, payload=payload(MAX_PDO_PAYLOAD))
pres = st.builds(PRes, src=u8, dst=u8, nmt_status=u8, ms=st.booleans(), en=st.booleans(),
                 rd=st.booleans(), pr=u3, rs=u3, pdo_version=u8,
                 payload=payload(MAX_PDO_PAYLOAD))
soa = st.builds(SoA, dst=u8, src=u8, nmt_status=u8, ea=st.booleans(), er=st.booleans(),
                requested_service_id=st.sampled_from(RequestedServiceId),
                requested_service_target=u8, epl_version=u8)
ident_response = st.builds(
    IdentResponse, src=u8, dst=u8, en=st.booleans(), ec=st.booleans(), pr=u3, rs=u3,
    nmt_status=u8, epl_version=u8, feature_flags=u32, mtu=u16, poll_in_size=u16,
    poll_out_size=u16, response_time=u32, device_type=u32, vendor_id=u32, product_code=u32,
    revision_number=u32, serial_number=u32, vendor_specific_ext1=u64,
    verify_configuration_date=u32, verify_configuration_time=u32, application_sw_date=u32,
    application_sw_time=u32, ip_address=ipv4, subnet_mask=ipv4, default_gateway=ipv4,
    host_name=host_name, vendor_specific_ext2=st.binary(min_size=48, max_size=48))
error_entry = st.builds(ErrorEntry, entry_type=st.integers(1, 0xFFFF), error_code=u16,
                        time_stamp=net_time, additional_information=u64)
status_response = st.builds(
    StatusResponse, src=u8, dst=u8, en=st.booleans(), ec=st.booleans(), pr=u3, rs=u3,
    nmt_status=u8, static_error_bit_field=st.binary(min_size=8, max_size=8),
    error_entries=st.one_of(st.lists(error_entry, max_size=4),
                            st.lists(error_entry, max_size=MAX_ERROR_ENTRIES)).map(tuple))
#: NMT data runs to the end of the frame (no length field), so the frames here are exact;
#: the padding case is tested separately
nmt_request = st.builds(NMTRequest, src=u8, dst=u8,
                        requested_command_id=st.sampled_from(NMTCommandId),
                        requested_command_target=u8,
                        requested_command_data=st.binary(max_size=64))
nmt_command = st.builds(NMTCommand, dst=u8, src=u8, command_id=st.sampled_from(NMTCommandId),
                        command_data=st.binary(max_size=64))


@st.composite
def sdo_command(draw: st.DrawFn, max_payload: int = 1480) -> SdoCommand:
    segmentation = draw(st.sampled_from(SdoSegmentation))
    data = draw(payload(max_payload))
    data_size = None
    if segmentation == SdoSegmentation.INITIATE:
        # DataSize covers the whole transfer: at least this segment's data
        data_size = draw(st.integers(len(data), 0xFFFF_FFFF))
    cmd = SdoCommand(transaction_id=draw(u8), command_id=draw(st.sampled_from(SdoCommandId)),
                     response=draw(st.booleans()), abort=draw(st.booleans()),
                     segmentation=segmentation, data_size=data_size, payload=data)
    return cmd


def _has_header_bits(c: SdoCommand | None) -> bool:
    # an all-zero command header is read as "no command layer" (a padded ack frame)
    return c is None or bool(c.transaction_id or c.command_id or c.response or c.abort
                             or c.segmentation or c.payload)


sdo = st.builds(Sdo, dst=u8, src=u8, receive_sequence_number=st.integers(0, 63),
                receive_con=st.integers(0, 3), send_sequence_number=st.integers(0, 63),
                send_con=st.integers(0, 3),
                command=st.one_of(st.none(), sdo_command())).filter(
                    lambda f: _has_header_bits(f.command))

BY_TYPE: dict[type, st.SearchStrategy] = {
    SoC: soc, PReq: preq, PRes: pres, SoA: soa, IdentResponse: ident_response,
    StatusResponse: status_response, NMTRequest: nmt_request, NMTCommand: nmt_command, Sdo: sdo,
}
any_frame = st.one_of(*BY_TYPE.values())


def sample(strategy: st.SearchStrategy, n: int, seed: int = 301) -> list:
    """``n`` values of a strategy, the same on every run for a given seed: seeded test data
    for tests that need a batch at once (one capture for tshark), not one example a time."""
    out: list = []

    @hypothesis.seed(seed)
    @settings(max_examples=n, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck), deadline=None)
    @given(strategy)
    def collect(value: object) -> None:
        out.append(value)

    collect()
    return out[:n]
