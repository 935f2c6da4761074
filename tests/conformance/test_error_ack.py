"""Exception signalling between our MN and CN (DS 301 §6.5.3): a CN with a new error entry
toggles EN in its PRes; the MN reads the entries with a StatusRequest and acknowledges with EA
in its PReqs, after which the CN may signal the next entries."""
from __future__ import annotations

import threading
import time

import pytest

from epl import frames as fr
from epl.constants import NMTState as S
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.dll.mn import CnSpec, MnConfig
from epl.profiles import node_profile
from epl.transport.memory import MemoryHub
from tests.helpers import wait_for

CYCLE_US = 4000  # threads sharing one GIL: a relaxed cycle


@pytest.fixture()
def segment():
    hub = MemoryHub()
    cn = CnDevice(hub.attach(2), CnConfig(2, cycle_us=CYCLE_US),
                  node_profile("drive").object_dictionary())
    od = node_profile("mn").object_dictionary()
    od.set(0x1006, 0, CYCLE_US)
    mn = MnDevice(hub.attach(240), [CnSpec(2, pres_timeout_us=CYCLE_US // 2)],
                  MnConfig(cycle_us=CYCLE_US, boot_listen_ms=5), od)
    stop = threading.Event()

    def cn_loop() -> None:
        while not stop.is_set():
            cn.cn.poll(0.005)

    threads = [threading.Thread(target=cn_loop, daemon=True),
               threading.Thread(target=mn.mn.run, args=(stop.is_set,), daemon=True)]
    for t in threads:
        t.start()
    try:
        wait_for(lambda: cn.cn.state == S.OPERATIONAL, 20, "CN 2 OPERATIONAL")
        # the error signalling's initialisation (ER/EC) clears the entries: let it end first
        wait_for(lambda: mn.mn.boot.cn[2].errsig.name == "READY", 20, "error signalling ready")
        yield mn.mn, cn.cn
    finally:
        stop.set()
        for t in threads:
            t.join(5)
        hub.close()


@pytest.mark.timeout(60)
def test_new_error_entries_are_read_and_acknowledged_one_signal_after_the_other(segment):
    mn, cn = segment
    view = mn.cns[2]
    first = fr.ErrorEntry(0x1001, 0x8235, 1_700_000_000_000_000_001, 7)
    assert cn.status.en == cn.status.ea == view.ea
    cn.add_error(first)
    signalled = cn.status.en
    assert signalled != cn.status.ea  # EN toggled: a new entry
    wait_for(lambda: first in view.error_entries, 10, "the MN reading the entry")
    # acknowledged: EA in the PReqs follows EN, so the CN's next entry toggles EN again
    wait_for(lambda: cn.status.ea == signalled, 10, "EA = EN in the PReqs")
    assert view.ea == signalled
    second = fr.ErrorEntry(0x1001, 0x8611, 1_700_000_000_000_000_002, 8)
    cn.add_error(second)
    assert cn.status.en != signalled
    wait_for(lambda: second in view.error_entries and cn.status.ea == cn.status.en, 10,
             "the second entry read and acknowledged")
    time.sleep(0.1)
    assert mn.state == S.OPERATIONAL and view.lost_count == 0
