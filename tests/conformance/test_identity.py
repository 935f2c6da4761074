"""The MN's expectations of a CN come from its configuration (0x1F84..0x1F88, 0 = do not
check); a mismatch is logged once, with what was expected and what came, not every cycle."""
from __future__ import annotations

import logging
import threading
import time

import pytest

from epl.constants import NMTState as S
from epl.dll.cn import CnConfig, ControlledNode, Identity
from epl.dll.mn import CnSpec, ManagingNode, MnConfig
from epl.transport.memory import MemoryHub

DEMO = Identity(device_type=0x000F0191, vendor_id=0, product_code=0, revision_number=2)


def _run(spec: CnSpec, seconds: float, *, until_operational: bool = False
         ) -> tuple[ManagingNode, ControlledNode]:
    hub = MemoryHub()
    cn = ControlledNode(hub.attach(1), CnConfig(1, cycle_us=5000, identity=DEMO))
    mn = ManagingNode(hub.attach(240), [spec], MnConfig(cycle_us=5000, boot_listen_ms=5))
    stop = threading.Event()
    ts = [threading.Thread(target=cn.run, args=(stop.is_set, 0.005), daemon=True),
          threading.Thread(target=mn.run, args=(stop.is_set,), daemon=True)]
    for t in ts:
        t.start()
    end = time.monotonic() + seconds
    while time.monotonic() < end and not (until_operational and cn.state == S.OPERATIONAL):
        time.sleep(0.02)
    stop.set()
    for t in ts:
        t.join(5)
    hub.close()
    return mn, cn


@pytest.mark.timeout(30)
def test_a_mismatch_is_logged_once_and_the_cn_not_booted(caplog) -> None:
    caplog.set_level(logging.INFO, logger="epl.dll.mn")
    mn, cn = _run(CnSpec(1, product_code=1, revision_number=0x0001_0000,
                         pres_timeout_us=3000), 2.0)
    lines = [r.getMessage() for r in caplog.records if "identity mismatch" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "ProductCode expected 0x00000001 (0x1F86/1), received 0x00000000" in lines[0]
    assert "RevisionNo expected 0x00010000 (0x1F87/1), received 0x00000002" in lines[0]
    assert mn.boot.cn[1].step.name == "IDENTIFY" and cn.state != S.OPERATIONAL
    assert cn.counters.asnd_sent > 5  # asked again and again, logged once


@pytest.mark.timeout(30)
def test_zero_means_not_checked() -> None:
    mn, cn = _run(CnSpec(1, device_type=0x000F0191, pres_timeout_us=3000), 10.0,
                  until_operational=True)
    assert mn.cns[1].ident is not None and mn.cns[1].ident.product_code == 0
    assert cn.state == S.OPERATIONAL
