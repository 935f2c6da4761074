"""The cell's topology: per-appliance settings, and the command line each appliance gets.

One table says who the appliances are; :func:`settings` says, for a run, where each one lives
(namespace, interface, address) and how it reaches the others (zenoh endpoints, Modbus/TCP);
:func:`argv` turns that into the appliance's own command line. `eplcell up` starts them all from
here, `eplcell node NAME` starts one of them with explicit settings, and docker compose uses the
same entry points with the same options, so the three cannot drift apart.

Links (docs/DESIGN.md, "Hosts and links"): POWERLINK between the MN and the CNs; zenoh from every appliance to the
plant (which listens); Modbus/TCP from the vision PC to the panel (which listens). In
namespaces all of them cross the one segment bridge (the raw POWERLINK sockets take EtherType
0x88AB only, IP passes beside them); on loopback they use 127.0.0.1.
"""
from __future__ import annotations

import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: every appliance: name -> POWERLINK node ID, or None for a plain IP host
APPLIANCES: dict[str, int | None] = {
    "plant": None, "cn_camera": 1, "cn_drive": 2, "cn_io": 3, "vision_pc": None,
    "mn_panel": 240,
}
#: the plant first (everyone connects to it), the CNs before the MN (it finds them listening)
START_ORDER = ("plant", "cn_camera", "cn_drive", "cn_io", "vision_pc", "mn_panel")
POWERLINK = tuple(n for n in START_ORDER if APPLIANCES[n] is not None)
HOSTS = tuple(n for n in START_ORDER if APPLIANCES[n] is None)
ZENOH_PORT = 7447
#: POWERLINK/UDP's default loopback base (epl.transport.udp.DEFAULT_BASE)
UDP_DEFAULT_BASE = "127.0.1.0"
#: Modbus/TCP: the standard port in namespaces (root), 5020 on loopback (no root needed)
MODBUS_PORT_NETNS = 502
MODBUS_PORT_LOOPBACK = 5020


@dataclass
class CellOptions:
    """What the user chose for the run (the `eplcell up` options)."""

    cycle_us: int = 1000
    rt: bool = False
    seed: int | None = None
    source: str | None = None  # event | frame | manual | home
    path: int | None = None
    speed: str | None = None
    modbus_port: int | None = None
    #: acknowledge the safety relay once at start, as the operator does after power-on
    operator_ack: bool = True
    #: the HMI's port: the panel's on its segment address (namespaces), and on the host's
    #: 127.0.0.1 (or the next free one) through the forwarder to its UNIX socket; None: no HMI
    hmi_port: int | None = 8080
    #: POWERLINK/UDP: node N listens on this base + N (several cells on one host each take
    #: their own 127.x.y.0)
    udp_base: str = UDP_DEFAULT_BASE
    #: the plant's zenoh port (it listens; every other appliance connects)
    zenoh_port: int = ZENOH_PORT
    #: run the self-score recorder beside the plant
    score: bool = True
    #: the orchestrator forwards the host's 127.0.0.1 to the HMI's UNIX socket (`eplcell up`);
    #: a panel on the host itself then needs no TCP listener of its own
    hmi_forwarded: bool = False
    #: a recording the plant publishes as its event camera (absolute path), or None
    events_from: str | None = None
    #: the camera's tracker at power-up: "fresh" | "paper" | None (its dictionary's default)
    tracker: str | None = None
    #: how the drive follows: "cyclic" | "profile" | None (the panel's default)
    motion: str | None = None
    #: boot the panel from this CDC (`eplcell cdc`): its CN list, cycle and each CN's DCF
    cdc: str | None = None
    #: foreign CNs on the segment besides the cell's (`--cns`: N, N=any, N=VENDOR:PRODUCT)
    foreign_cns: str = ""

    def panel_cns(self, names: tuple[str, ...]) -> str:
        """The panel's --cns: the cell's CNs in this run, the foreign ones, or the CDC's."""
        if self.cdc:
            from epl.cdc import Cdc

            with open(self.cdc, "rb") as f:
                nodes = sorted(Cdc.parse(f.read()).nodes())
            foreign = {t.partition("=")[0]: t for t in self.foreign_cns.split(",") if t}
            return ",".join(foreign.get(str(n), str(n)) for n in nodes)
        own = [str(APPLIANCES[n]) for n in START_ORDER if n in names
               and APPLIANCES[n] not in (None, 240)]
        extra = [t.strip() for t in self.foreign_cns.split(",") if t.strip()]
        replaced = {t.partition("=")[0] for t in extra}
        return ",".join([n for n in own if n not in replaced] + extra)

    def foreign_nodes(self) -> tuple[int, ...]:
        """Node IDs of the foreign CNs: each gets a host on the segment, nothing started."""
        return tuple(int(t.partition("=")[0]) for t in self.foreign_cns.split(",") if t.strip())


@dataclass
class NodeSettings:
    """Where one appliance runs and how it reaches the others."""

    name: str
    node_id: int | None
    ipv4: str
    netns: str | None = None
    iface: str | None = None  # the POWERLINK interface (raw)
    mac: str | None = None
    udp: str | None = None  # POWERLINK/UDP address (udp)
    zenoh_listen: list[str] = field(default_factory=list)
    zenoh_connect: list[str] = field(default_factory=list)
    modbus_listen: str | None = None  # host:port (the panel)
    modbus_connect: str | None = None  # host:port (the vision PC)


def settings(names: tuple[str, ...], transport: str, segment: object | None,
             opts: CellOptions) -> dict[str, NodeSettings]:
    """Per-appliance settings for a run on ``segment`` (raw) or on loopback (udp)."""
    out: dict[str, NodeSettings] = {}
    for name in names:
        nid = APPLIANCES[name]
        if segment is not None:
            h = segment.host(nid if nid is not None else name)
            s = NodeSettings(name, nid, h.ipv4, netns=h.netns, mac=h.mac.hex(":"),
                             iface="epl0" if nid is not None else None)
        else:
            s = NodeSettings(name, nid, "127.0.0.1")
            if nid is not None:
                from epl.transport.udp import node_address

                s.udp = "%s:%d" % node_address(nid, opts.udp_base)
        out[name] = s
    plant_ip = out["plant"].ipv4 if "plant" in out else "127.0.0.1"
    plant_ep = f"tcp/{plant_ip}:{opts.zenoh_port}"
    modbus_port = opts.modbus_port or (MODBUS_PORT_NETNS if segment is not None
                                       else MODBUS_PORT_LOOPBACK)
    for s in out.values():
        if s.name == "plant":
            s.zenoh_listen = [plant_ep]
        elif "plant" in out and s.name != "mn_panel":  # the panel has no zenoh link
            s.zenoh_connect = [plant_ep]
        if s.name == "mn_panel" and "vision_pc" in out:
            s.modbus_listen = f"{s.ipv4}:{modbus_port}"
    if "vision_pc" in out and "mn_panel" in out:
        out["vision_pc"].modbus_connect = out["mn_panel"].modbus_listen
    return out


def argv(s: NodeSettings, opts: CellOptions, run_dir: Path, *, python: str = sys.executable
         ) -> list[str]:
    """The command line of one appliance (the same `python -m appliances.<name>` compose runs)."""
    a = [python, "-m", f"appliances.{s.name}"]
    status = str(run_dir / f"{s.name}.status.json")
    if s.node_id is not None:
        a += ["--cycle-us", str(opts.cycle_us), "--status-file", status]
        a += ["--transport", "raw", "--iface", s.iface] if s.iface else ["--transport", "udp"]
        if not s.iface and opts.udp_base != UDP_DEFAULT_BASE:
            a += ["--udp-base", opts.udp_base]
        if opts.rt:
            a.append("--rt")
        for ep in s.zenoh_connect:
            a += ["--zenoh-connect", ep]
        if s.name == "cn_camera" and opts.tracker:
            a += ["--tracker-mode", opts.tracker]
    if s.name == "plant":
        for ep in s.zenoh_listen:
            a += ["--listen", ep]
        if opts.rt:
            a.append("--rt")
        if opts.seed is not None:
            a += ["--seed", str(opts.seed)]
        if opts.events_from:
            a += ["--events-from", opts.events_from]
    if s.name == "mn_panel":
        a += ["--control", str(run_dir / "mn_panel.sock")]
        if opts.cdc or opts.foreign_cns:
            a += ["--cns", opts.panel_cns(tuple(APPLIANCES))]
        if opts.cdc:
            a += ["--cdc", opts.cdc]  # the CDC's own 0x1F92
        if s.modbus_listen:
            host, port = s.modbus_listen.rsplit(":", 1)
            a += ["--modbus-host", host, "--modbus-port", port]
        else:  # no vision PC in this run: no Modbus server (nor a port to clash over)
            a += ["--modbus-host", "off"]
        if opts.source:
            a += ["--source", opts.source]
        if opts.path is not None:
            a += ["--path", str(opts.path)]
        if opts.speed:
            a += ["--speed", opts.speed]
        if opts.motion:
            a += ["--motion", opts.motion]
        # the HMI on a UNIX socket in the run folder, which `eplcell up` forwards to from the
        # host's loopback in every mode; in namespaces on the panel's segment address too (for
        # the segment's hosts). The operator token comes from a file, never argv
        if opts.hmi_port is None:
            a += ["--hmi-host", "off"]
        else:
            tcp = "off" if opts.hmi_forwarded and not s.netns else s.ipv4
            a += ["--hmi-host", tcp, "--hmi-port", str(opts.hmi_port),
                  "--hmi-socket", str(run_dir / "hmi.sock"),
                  "--hmi-token-file", str(run_dir / "hmi.token")]
    if s.name == "vision_pc":
        a += ["--status-file", status]
        for ep in s.zenoh_connect:
            a += ["--connect", ep]
        if s.modbus_connect:
            host, port = s.modbus_connect.rsplit(":", 1)
            a += ["--modbus-host", host, "--modbus-port", port]
    return a


def as_dict(all_settings: dict[str, NodeSettings]) -> dict[str, dict]:
    return {n: asdict(s) for n, s in all_settings.items()}
