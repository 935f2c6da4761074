"""A bare MN with the camera's mirror (0x2100/0x2101) that logs what CN 1's PRes carries.

Run by the integration test as its own process (so the test's own work never delays the
cycle): the stack's MN runner with a MnDevice over the MN profile extended by the camera's
LAYOUT, a control socket for `eplcell sdo`, and one line per cycle in which the camera's
values changed::

    t_ns stamp_ns x_16 y_16 events_in events_out valid

(t_ns: CLOCK_REALTIME when the MN had the PRes values in its dictionary). Lines are buffered
and written by a side thread every 50 ms, never from the cycle.
"""
from __future__ import annotations

import collections
import threading

import click

from appliances.cn_camera import process_data as pd
from epl.clock import now_ns
from epl.dll.mn import MnConfig
from epl.runtime.process import cn_specs_from_od, open_node_transport, run_mn, setup_process
from appliances.common.node_cli import node_options
from epl.device import MnAppHooks, MnDevice
from epl.profiles import node_profile


@click.command()
@node_options
@click.option("--control", type=click.Path(dir_okay=False), required=True)
@click.option("--out", type=click.Path(dir_okay=False), required=True)
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None)
def main(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, control,
         out, pres_timeout_us) -> None:
    setup_process(log_level, rt, cpu)
    od = node_profile("mn").extended(pd.LAYOUT.mn_entries(pd.MN_BASE)).object_dictionary()
    od.set(0x1006, 0, cycle_us)
    if pres_timeout_us is not None:
        od.set(0x1F92, 1, pres_timeout_us * 1000)
    pd.LAYOUT.configure_mn(od, 0, pd.MN_BASE)  # channel 0 of the MN profile is CN 1
    keys = [pd.LAYOUT.mn_key(pd.MN_BASE, v) for v in pd.LAYOUT.tpdo]
    rows: collections.deque[tuple] = collections.deque()
    values = od.values
    last: list[tuple] = [()]

    def on_process_data() -> None:
        row = tuple(values[k] for k in keys)
        if row != last[0]:
            last[0] = row
            rows.append((now_ns(), *row))

    halt = threading.Event()

    def writer() -> None:
        with open(out, "w") as f:
            while True:
                stopping = halt.wait(0.05)
                while rows:
                    f.write(" ".join(map(str, rows.popleft())) + "\n")
                f.flush()
                if stopping:
                    return

    w = threading.Thread(target=writer, daemon=True)
    w.start()
    t = open_node_transport(kind, 240, iface, (240, 1), udp_base)
    try:
        device = MnDevice(t, cn_specs_from_od(od, (1,)), MnConfig(cycle_us=cycle_us), od,
                          MnAppHooks(on_process_data=on_process_data))
        run_mn(device, duration=duration, status_file=status_file, control=control)
    finally:
        halt.set()
        w.join(5)


if __name__ == "__main__":
    main()
