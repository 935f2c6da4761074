"""`eplcell cdc [-o mnobd.cdc]`: the cell's network as a concise device configuration (CDC),
the file an openPOWERLINK MN loads (and `eplcell up --cdc`, the panel, `bare_node mn --cdc`).

Per CN (camera 1, drive 2, io 3, and any foreign `--cns N`): its PDO mapping as its appliance
declares it, the cycle length, the loss thresholds, VerifyConfiguration (0x1020); on the MN's
side: the CN list (0x1F81), the expected identities (0x1F84..0x1F88), PRes timeouts, and each
channel mapped onto the MN's DS 302-4 process image (see epl/cdc.py, docs/interop.md)."""
from __future__ import annotations

import datetime as dt
import importlib

import click

from appliances.common import node_cli
from epl import cdc as cdcmod
from epl.profiles import (
    CELL_LOSS_THRESHOLD,
    CELL_PRES_TIMEOUT_NS,
    IDENTITIES,
    node_profile,
)
from eplcell.appliance_profiles import APPLIANCE_OF
from eplcell.commands.output_file import OutputFile

#: DS 301 TIME_OF_DAY: days since 1984-01-01 and ms since midnight
EPOCH_1984 = dt.datetime(1984, 1, 1, tzinfo=dt.UTC)


def conf_stamp(when: dt.datetime | None = None) -> tuple[int, int]:
    when = when or dt.datetime.now(dt.UTC)
    d = when - EPOCH_1984
    return d.days, (d.seconds * 1000 + d.microseconds // 1000)


def cell_cns(foreign: dict[int, tuple[int, int] | None] | None = None,
             *, loss_threshold: int = CELL_LOSS_THRESHOLD,
             pres_timeout_ns: int = CELL_PRES_TIMEOUT_NS) -> list[cdcmod.CnConfiguration]:
    """The cell's CNs as the CDC describes them, then foreign ones (node -> (vendor, product)
    to expect, None: any identity; no PDO mapping, optional)."""
    out = []
    for name in ("camera", "drive", "io"):
        prof = node_profile(name)
        layout = importlib.import_module(f"appliances.{APPLIANCE_OF[name]}.process_data").LAYOUT
        od = layout.cn_profile(prof).object_dictionary()
        i = IDENTITIES[name]
        out.append(cdcmod.mapping_configuration(
            prof.node_id, od, [(v.index, v.sub) for v in layout.rpdo],
            [(v.index, v.sub) for v in layout.tpdo],
            identity=(i.device_type, i.vendor_id, i.product_code, i.revision_number,
                      i.serial_number),
            loss_threshold=loss_threshold, pres_timeout_ns=pres_timeout_ns))
    for node, ident in sorted((foreign or {}).items()):
        out = [c for c in out if c.node_id != node]
        out.append(cdcmod.CnConfiguration(
            node, (), (), (), mandatory=False,
            identity=(0, ident[0], ident[1], 0, 0) if ident else (0, 0, 0, 0, 0),
            loss_threshold=loss_threshold, pres_timeout_ns=pres_timeout_ns))
    return out


def parse_cns(text: str) -> dict[int, tuple[int, int] | None]:
    """`110,1=any,5=0x12:0x34`: foreign CNs, each with the identity to expect (None: any)."""
    if not text.strip():
        return {}
    cns = node_cli.parse_cns(text)
    return {n: cns.foreign.get(n) for n in cns}


@click.command("cdc")
@click.option("-o", "--output", type=OutputFile(),
              default="mnobd.cdc", show_default=True)
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--cns", "cns", default="", help="foreign CNs besides the cell's: N, N=any, "
              "N=VENDOR:PRODUCT (a cell node ID replaces that appliance)")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=CELL_LOSS_THRESHOLD,
              show_default=True, help="0x1C09 / 0x1C0B/3 (DS 301 default: 15)")
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000),
              default=CELL_PRES_TIMEOUT_NS // 1000, show_default=True, help="0x1F92")
@click.option("--nodes", default="1,2,3", show_default=True,
              help="which of the cell's CNs (camera 1, drive 2, io 3) it lists")
@click.option("--target", type=click.Choice(["eplcell", "openpowerlink"]), default="eplcell",
              show_default=True, help="the MN that loads it: openpowerlink = its demo MN "
              "(process image of 4 octets each way, 0x1F84 the only identity list it has)")
@click.option("--mn-image", type=click.IntRange(0, 1490), default=None,
              help="the MN's process image holds this many octets each way: the MN maps only "
                   "that much of the CNs' PDOs (default: all; --target openpowerlink: 4)")
@click.option("--text", "as_text", is_flag=True, help="print it as openCONFIGURATOR's "
              "mnobd.txt shows a CDC, besides writing it")
def command(output: str, cycle_us: int, cns: str, loss_threshold: int, pres_timeout_us: int,
            nodes: str, target: str, mn_image: int | None, as_text: bool) -> None:
    """Write the cell's network as a CDC (mnobd.cdc) for an openPOWERLINK MN or `eplcell up
    --cdc`."""
    date, time_ = conf_stamp()
    try:
        keep = {int(n) for n in nodes.split(",") if n.strip()}
    except ValueError:
        raise click.BadParameter(f"{nodes!r}: node IDs like 1,2", param_hint="--nodes") from None
    foreign = parse_cns(cns)
    chosen = [c for c in cell_cns(foreign, loss_threshold=loss_threshold,
                                  pres_timeout_ns=pres_timeout_us * 1000)
              if c.node_id in keep or c.node_id in foreign]
    if target == "openpowerlink":
        # its MN polls each CN's StatusResponse back to back while it is in PRE_OPERATIONAL_1
        # (nmtmnu: "request next StatusResponse immediately"), which starves its own SDO
        # frames until its asynchronous transmit buffer overflows and it stops; with optional
        # CNs it goes on to PRE_OPERATIONAL_2 after MNTimeoutPreOp1 and configures them there
        import dataclasses

        chosen = [dataclasses.replace(c, mandatory=False) for c in chosen]
    raw = cdcmod.cell_cdc(chosen,
                          cycle_us=cycle_us, conf_date=date, conf_time=time_,
                          mn_loss_threshold=loss_threshold,
                          mn_image=4 if mn_image is None and target == "openpowerlink" else mn_image,
                          identity_objects=(0x1F84,) if target == "openpowerlink"
                          else (0x1F84, 0x1F85, 0x1F86, 0x1F87, 0x1F88))
    with open(output, "wb") as f:
        f.write(raw)
    parsed = cdcmod.Cdc.parse(raw)
    click.echo(f"{output}: {len(raw)} octets, {len(parsed.mn)} MN entries, CNs "
               + ", ".join(f"{n} ({len(e)} entries)" for n, e in parsed.cns.items()), err=True)
    if as_text:
        click.echo(cdcmod.text(cdcmod.decode(raw)))
