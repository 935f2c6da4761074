"""Real processes: the plant, cn_drive and cn_io over POWERLINK/UDP (base 127.0.12.0) with an
in-process MN (MnDevice + harness.Panel) — for the integration test and the E-stop bench.

`python -m tests.cn_drive_node.cell --runs 5 --json` measures the E-stop: press (the plant's
button sample that opened the relay) -> relay open (cn_io) -> STO seen by the drive -> enable removal in the PRes
at the MN -> both axes at zero speed; plus valves closed in the plant's truth.
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import click

from appliances.common import bus
from epl.device import MnAppHooks, MnDevice
from epl.dll.mn import CnSpec, MnConfig
from epl.runtime.process import open_node_transport
from eplcell.cell import Cell
from eplcell.topology import CellOptions
from tests.cn_drive_node.harness import Panel, mn_dictionary, sine
from tests.helpers import free_port, wait_for

UDP_BASE = "127.0.12.0"


class DriveCell(Cell):
    """Start with `with DriveCell(tmp) as cell:`; every process is stopped on exit. The
    processes (plant, cn_drive, cn_io) are the cell's; the MN runs here, in a thread."""

    def __init__(self, run_dir: Path, cycle_us: int = 1000, seed: int = 5) -> None:
        opts = CellOptions(seed=seed, udp_base=UDP_BASE, zenoh_port=free_port(),
                           operator_ack=False, score=False)
        members = ["--members", "240,2,3"]
        super().__init__(str(run_dir), "udp", cycle_us, options=opts,
                         appliances=("plant", "cn_drive", "cn_io"),
                         extra_args={"plant": ["--no-frames"], "cn_drive": members,
                                     "cn_io": members})
        self.dir = self.run_dir
        self.halt = threading.Event()
        self.session = None
        self.truth: list = []
        self.button_cmds: list = []

    @property
    def endpoint(self) -> str:
        return self.settings["plant"].zenoh_listen[0]

    def start(self) -> None:
        super().start()
        self.session = bus.open_session(listen=[], connect=[self.endpoint])
        self.subs = [bus.BusSubscriber(self.session, bus.Key.TRUTH,
                                       lambda m: self.truth.append(m["truth"].copy())),
                     bus.BusSubscriber(self.session, bus.Key.BUTTONS,
                                       lambda m: self.button_cmds.append(
                                           (m.t_data_ns, m["buttons"].copy())))]
        od = mn_dictionary()
        od.set(0x1006, 0, self.cycle_us)
        self.panel = Panel(od)
        self.panel.motion = sine(0.2, 0.5)
        self.binding = MnDevice(
            open_node_transport("udp", 240, None, (240, 2, 3), UDP_BASE),
            [CnSpec(n, pres_timeout_us=max(400, self.cycle_us // 2)) for n in (2, 3)],
            MnConfig(cycle_us=self.cycle_us), od,
            MnAppHooks(on_process_data=self.panel.on_cycle))
        self.mn = self.binding.mn
        self.mn_thread = threading.Thread(target=self.mn.run, args=(self.halt.is_set,),
                                          daemon=True)
        self.mn_thread.start()

    def stop(self) -> None:
        self.halt.set()
        mn_thread = self.__dict__.pop("mn_thread", None)
        if mn_thread is not None:
            mn_thread.join(5)
            self.mn.t.close()
        if self.session is not None:
            for s in getattr(self, "subs", []):
                s.close()
            self.session.close()
            self.session = None
        super().stop()

    # -- helpers ------------------------------------------------------------------------------
    def wait(self, cond, timeout: float, what: str) -> None:
        def check() -> bool:
            for p in self.failed():
                raise AssertionError(f"{p.name} exited {p.popen.returncode}: "
                                     + p.log_path.read_text()[-2000:])
            return bool(cond())

        wait_for(check, timeout, what, step=0.01, transient=())

    def button(self, name: str, action: str) -> None:
        r = subprocess.run([sys.executable, "-m", "eplcell", "button", name, action, "--connect",
                            self.endpoint], capture_output=True, text=True, timeout=30)
        if r.returncode:
            raise AssertionError(f"eplcell button {name} {action}: {r.stderr}")

    def app_status(self, name: str) -> dict:
        return json.loads((self.dir / f"{name}.app.json").read_text())

    def running(self) -> bool:
        return self.panel._t_motion is not None and self.panel.samples[-1].relay == 2

    def start_running(self, timeout: float = 60) -> None:
        self.wait(lambda: self.mn.cns[2].boot.name == "OPERATIONAL"
                  and self.mn.cns[3].boot.name == "OPERATIONAL", timeout, "both CNs OPERATIONAL")
        self.wait(lambda: self.panel.samples and not self.panel.samples[-1].io_flags & 2, 90,
                  "button samples reach cn_io")
        self.panel.pulse_reset()
        self.wait(self.running, 15, "relay closed, axes enabled, homed and moving")

    def measure_estop(self) -> dict:
        """Press estop-robot while the axes move and valve 5 is open; ms from the press."""
        p = self.panel
        p.manual = 1 << 4
        self.wait(lambda: max(abs(v) for v in p.samples[-1].vel) > 0.2e6
                  and p.samples[-1].io_out & 0x10, 5, "moving > 0.2 rad/s, valve 5 open")
        n0, t0 = len(p.samples), len(self.truth)
        self.button("estop-robot", "press")
        self.wait(lambda: all(s.vel == (0, 0) for s in list(p.samples)[-3:])
                  and p.samples[-1].relay == 0, 5, "axes at rest, relay open")
        time.sleep(0.3)
        io = self.app_status("cn_io")["safety"]
        drv = self.app_status("cn_drive")["stats"]
        # the press: the plant's button sample that opened the relay (stamped at the end of
        # the plant tick in which the press took effect); the CLI's travel is not the cell's
        press = io["last_open_input_ns"]
        run = [s for s in list(p.samples)[max(0, n0 - 200):] if s.t_ns >= press - 50_000_000]
        before = [s for s in run if s.t_ns < press]
        v_press = max(abs(v) for v in before[-1].vel) / 1e6 if before else float("nan")
        after = [s for s in run if s.t_ns > press]
        oe_lost = next(s.t_ns for s in after if s.sw[0] & 0x6F != 0x27)
        stopped = next(s.t_ns for s in after if s.vel == (0, 0))
        relay_open_pres = next(s.t_ns for s in after if s.relay == 0)
        valves_closed = next((int(r["t_ns"]) for m in self.truth[t0:] for r in m
                              if int(r["t_ns"]) > press and r["valves"] == 0), None)
        p.manual = 0
        ms = lambda t, ref=press: round((t - ref) / 1e6, 3) if t else None  # noqa: E731
        relay = io["last_open_ns"]
        return {"speed_at_press_rad_s": round(v_press, 3),
                "relay_open_cn_io": ms(relay),
                "sto_in_drive": ms(drv["sto_ns"]),
                "enable_removed_in_drive": ms(drv["enable_lost_ns"]),
                "enable_removed_at_mn": ms(oe_lost),
                "relay_open_at_mn": ms(relay_open_pres),
                "zero_speed_in_drive": ms(drv["stopped_ns"]),
                "zero_speed_at_mn": ms(stopped),
                "valves_closed_in_plant": ms(valves_closed),
                "relay_to_enable_removed_cycles": round(
                    (drv["enable_lost_ns"] - relay) / (self.cycle_us * 1e3), 2),
                "relay_to_mn_sees_enable_removed_cycles": round(
                    (oe_lost - relay) / (self.cycle_us * 1e3), 2),
                "cycle_us": self.cycle_us}


def _summary(runs: list[dict]) -> dict:
    out = {}
    for k in runs[0]:
        vals = [r[k] for r in runs if isinstance(r[k], (int, float))]
        if vals:
            out[k] = {"median": statistics.median(vals), "max": max(vals), "min": min(vals)}
    return out


@click.command()
@click.option("--runs", type=click.IntRange(1, 50), default=5, show_default=True)
@click.option("--cycle-us", type=click.IntRange(500, 20_000), default=1000, show_default=True)
@click.option("--json", "as_json", is_flag=True)
@click.option("--dir", "run_dir", type=click.Path(file_okay=False), default="/tmp/eplcell-estop")
def main(runs: int, cycle_us: int, as_json: bool, run_dir: str) -> None:
    """E-stop latency of the emulated cell (real processes, UDP loopback)."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    results = []
    with DriveCell(Path(run_dir), cycle_us) as cell:
        cell.start_running()
        for i in range(runs):
            results.append(cell.measure_estop())
            cell.button("estop-robot", "release")
            cell.button("reset", "press")
            cell.button("reset", "release")
            cell.wait(cell.running, 15, "running again")
            time.sleep(1.0)
            if not as_json:
                click.echo(f"run {i + 1}: {results[-1]}", err=True)
    report = {"runs": results, "summary": _summary(results), "cycle_us": cycle_us,
              "note": "shared 2-core host; ms from the plant's button sample of the press"}
    click.echo(json.dumps(report, indent=None if as_json else 2))


if __name__ == "__main__":
    main()
