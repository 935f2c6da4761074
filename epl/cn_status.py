"""What a CN says of itself in the asynchronous phase: its IdentResponse and StatusResponse
(DS 301 §7.3.3.2, §7.3.3.3), apart from the CN's cycle engine.

The cycle engine (:mod:`epl.dll.cn`) answers the PReq; when a SoA invites the node to an
IdentRequest or a StatusRequest it asks this module for the frame to send. Both carry:

* the error-signalling flags (DS 301 §6.5): EC (exception clear) is 1 after every reset, so the
  MN sees the CN rebooted; when the MN's StatusRequest changes ER (exception reset), EC follows
  it: ER = 1 clears the error list and EN and sets EC, ER = 0 clears EC. openPOWERLINK's MN
  sends ER = 1 until it has seen EC = 1 twice, then ER = 0 until it sees EC = 0: a CN whose EC
  never follows is asked again every cycle. EN (exception new) toggles when an error entry is
  added while the last one is acknowledged (the MN's EA equals EN);
* in the IdentResponse, VerifyConfigurationDate/Time as 0x1020/1,2 hold them now: an MN that
  wrote them with the configuration (openPOWERLINK's with CFM_ExpConfDate/TimeList, 0x1F26/27)
  finds the CN configured and downloads nothing again.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable

from epl import frames as fr
from epl.constants import NMTState

if TYPE_CHECKING:
    from epl.dll.cn import CnConfig


class CnStatus:
    """The IdentResponse and StatusResponse of one CN, and the error list they carry."""

    def __init__(self, config: "CnConfig",
                 verify_configuration: Callable[[], tuple[int, int]] | None = None) -> None:
        self.cfg = config
        #: 0x1020/1,2 (ConfDate_U32, ConfTime_U32) as they are now; None: both 0
        self.verify_configuration = verify_configuration
        #: StaticErrorBitField: octet 0 is ERR_ErrorRegister_U8 (0x1001)
        self.static_errors = bytearray(8)
        self.error_entries: list[fr.ErrorEntry] = []
        self.ec = True
        self.en = False
        #: the EA flag of the MN's last PReq (or SoA): EN == EA means "acknowledged"
        self.ea = False
        self._er = False  # the ER flag of the MN's last StatusRequest

    def reset(self) -> None:
        """NMT_GS_RESET_COMMUNICATION: error signalling starts over, EC = 1."""
        self.ec, self.en, self.ea, self._er = True, False, False, False
        self.error_entries.clear()

    def on_status_request(self, er: bool) -> None:
        """A StatusRequest to this node: ER changed by the MN moves EC (DS 301 §6.5)."""
        if er != self._er:
            self._er = er
            self.ec = er
            if er:
                self.en = False
                self.error_entries.clear()

    def add_error(self, entry: fr.ErrorEntry) -> bool:
        """A new entry for the StatusResponse; True if EN toggled (the PRes must show it)."""
        self.error_entries.append(entry)
        if self.en == self.ea:
            self.en = not self.en
            return True
        return False

    def ident_response(self, state: NMTState, pr: int, rs: int) -> fr.IdentResponse:
        cfg = self.cfg
        i = cfg.identity
        date, time_ = self.verify_configuration() if self.verify_configuration else (0, 0)
        return fr.IdentResponse(
            src=cfg.node_id, dst=fr.MN, en=self.en, ec=self.ec, pr=pr, rs=rs,
            nmt_status=int(state), feature_flags=cfg.feature_flags, mtu=300,
            poll_in_size=cfg.preq_payload_size, poll_out_size=cfg.pres_payload_size,
            response_time=100_000, device_type=i.device_type, vendor_id=i.vendor_id,
            product_code=i.product_code, revision_number=i.revision_number,
            serial_number=i.serial_number, verify_configuration_date=date,
            verify_configuration_time=time_, host_name=i.host_name)

    def status_response(self, state: NMTState, pr: int, rs: int) -> fr.StatusResponse:
        return fr.StatusResponse(src=self.cfg.node_id, dst=fr.MN, en=self.en, ec=self.ec,
                                 pr=pr, rs=rs,
                                 nmt_status=int(state),
                                 static_error_bit_field=bytes(self.static_errors),
                                 error_entries=tuple(self.error_entries[-14:]))
