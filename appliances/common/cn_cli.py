"""What every CN appliance's command line shares: the shared node options, the segment members,
the loss threshold, the zenoh endpoints; and the dictionary built from the appliance's layout.
"""
from __future__ import annotations

from typing import Callable

import click

from appliances.common import bus
from appliances.common.node_cli import node_options
from epl.od import ObjectDictionary
from epl.pdo_layout import CnPdoLayout


def endpoints(ctx: click.Context, param: click.Parameter, value: tuple[str, ...]) -> list[str]:
    for ep in value:
        if "/" not in ep or ":" not in ep:
            raise click.BadParameter(f"{ep!r} is not a zenoh endpoint like tcp/127.0.0.1:7447")
    return list(value)


def app_status_path(status_file: str | None) -> str | None:
    """``<name>.app.json`` beside the node's ``<name>.status.json``."""
    if not status_file:
        return None
    stem = status_file[:-len(".status.json")] if status_file.endswith(".status.json") \
        else status_file.rsplit(".", 1)[0]
    return stem + ".app.json"


def cn_app_options(fn: Callable) -> Callable:
    """the shared node options (node_cli) + --members, --loss-threshold, --zenoh-connect/-listen."""
    for opt in reversed([
        node_options,
        click.option("--members", default="240,1,2,3", show_default=True,
                     help="--transport udp: the segment's node IDs"),
        click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
                     help="override 0x1C0B/3 (DS 301 default: 15)"),
        click.option("--zenoh-connect", multiple=True, default=[bus.PLANT_ENDPOINT],
                     show_default=True, callback=endpoints,
                     help="zenoh endpoint to connect to (repeatable)"),
        click.option("--zenoh-listen", multiple=True, default=[], callback=endpoints,
                     help="zenoh endpoint to listen on (repeatable; default: zenoh's own)"),
    ]):
        fn = opt(fn)
    return fn


def parse_members(members: str) -> tuple[int, ...]:
    try:
        return tuple(int(n) for n in members.split(",") if n)
    except ValueError:
        raise click.BadParameter(f"{members!r} is not a list of node IDs", param_hint="--members")


def cn_dictionary(layout: CnPdoLayout, cycle_us: int,
                  loss_threshold: int | None) -> ObjectDictionary:
    """The CN's dictionary: its profile + the layout's objects, mapped, cycle and threshold set."""
    from epl.profiles import node_profile

    od = layout.cn_profile(node_profile(layout.node_id)).object_dictionary()
    layout.configure_cn(od)
    od.set(0x1006, 0, cycle_us)
    if loss_threshold is not None:
        od.set(0x1C0B, 3, loss_threshold)
    return od
