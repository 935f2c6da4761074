"""What a CN says of itself in the asynchronous phase: its IdentResponse and StatusResponse
(DS 301 §7.3.3.2, §7.3.3.3), apart from the CN's cycle engine.

The cycle engine (:mod:`epl.dll.cn`) answers the PReq; when a SoA invites the node to an
IdentRequest or a StatusRequest it asks this module for the frame to send.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from epl import frames as fr
from epl.constants import NMTState

if TYPE_CHECKING:
    from epl.dll.cn import CnConfig


class CnStatus:
    """The IdentResponse and StatusResponse of one CN, and the error list they carry."""

    def __init__(self, config: "CnConfig") -> None:
        self.cfg = config
        #: StaticErrorBitField: octet 0 is ERR_ErrorRegister_U8 (0x1001)
        self.static_errors = bytearray(8)
        self.error_entries: list[fr.ErrorEntry] = []

    def ident_response(self, state: NMTState, pr: int, rs: int) -> fr.IdentResponse:
        cfg = self.cfg
        i = cfg.identity
        return fr.IdentResponse(
            src=cfg.node_id, dst=fr.MN, pr=pr, rs=rs,
            nmt_status=int(state), feature_flags=cfg.feature_flags, mtu=300,
            poll_in_size=cfg.preq_payload_size, poll_out_size=cfg.pres_payload_size,
            response_time=100_000, device_type=i.device_type, vendor_id=i.vendor_id,
            product_code=i.product_code, revision_number=i.revision_number,
            serial_number=i.serial_number, host_name=i.host_name)

    def status_response(self, state: NMTState, pr: int, rs: int) -> fr.StatusResponse:
        return fr.StatusResponse(src=self.cfg.node_id, dst=fr.MN, pr=pr, rs=rs,
                                 nmt_status=int(state),
                                 static_error_bit_field=bytes(self.static_errors),
                                 error_entries=tuple(self.error_entries[-14:]))
