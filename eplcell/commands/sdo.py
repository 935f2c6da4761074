"""`eplcell sdo read|write NODE INDEX SUB [VALUE]`: SDO against a running cell, via the MN."""
from __future__ import annotations

import glob
import os

import click

from epl.od import DataType, decode_value, encode_value

_TYPES = {
    "bool": DataType.BOOLEAN, "i8": DataType.INTEGER8, "i16": DataType.INTEGER16,
    "i32": DataType.INTEGER32, "i64": DataType.INTEGER64, "u8": DataType.UNSIGNED8,
    "u16": DataType.UNSIGNED16, "u32": DataType.UNSIGNED32, "u64": DataType.UNSIGNED64,
    "f32": DataType.REAL32, "f64": DataType.REAL64, "str": DataType.VISIBLE_STRING,
    "hex": DataType.OCTET_STRING,
}


def find_control(run_dir: str | None) -> str:
    """The control socket of the given run, or of the newest run that is still up."""
    from eplcell.run_folder import RUNS_ROOT, RunFolder

    if run_dir:
        path = str(RunFolder(run_dir).control_socket)
    else:
        name = RunFolder(RUNS_ROOT).control_socket.name
        socks = sorted(glob.glob(os.path.join(RUNS_ROOT, "*", name)), key=os.path.getmtime)
        if not socks:
            raise click.ClickException(f"no running cell found under {RUNS_ROOT} (give "
                                       "--run-dir)")
        path = socks[-1]
    if not os.path.exists(path):
        raise click.ClickException(f"no running cell: {path} does not exist")
    return path


def _int(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a number (use 0x1006 or 4102)")


def _type_of(node: int, index: int, sub: int, given: str | None) -> DataType:
    if given:
        return _TYPES[given]
    from eplcell.appliance_profiles import appliance_profile

    try:
        return appliance_profile(node).object_dictionary().variable(index, sub).data_type
    except Exception:
        raise click.UsageError(f"0x{index:04X}/{sub} is not in node {node}'s profile: give --type")


def _call(run_dir: str | None, req: dict) -> dict:
    from epl.runtime.control import request

    try:
        reply = request(find_control(run_dir), req)
    except OSError as exc:
        raise click.ClickException(f"cannot reach the cell's MN: {exc}")
    if not reply.get("ok"):
        raise click.ClickException(reply.get("error", "failed"))
    return reply


@click.group()
def command() -> None:
    """Read or write a node's object dictionary by SDO through the running MN."""


_opts = [
    click.option("--run-dir", type=click.Path(file_okay=False), default=None),
    click.option("--type", "type_", type=click.Choice(sorted(_TYPES)), default=None,
                 help="data type (default: from the node's profile)"),
]


def _common(fn):
    for o in reversed(_opts):
        fn = o(fn)
    return fn


@command.command()
@click.argument("node", type=click.IntRange(1, 254))
@click.argument("index")
@click.argument("sub")
@_common
def read(node: int, index: str, sub: str, run_dir: str | None, type_: str | None) -> None:
    """Print the value of NODE's INDEX/SUB."""
    i, s = _int(index), _int(sub)
    dt = _type_of(node, i, s, type_)
    reply = _call(run_dir, {"op": "sdo_read", "node": node, "index": i, "sub": s})
    value = decode_value(dt, bytes.fromhex(reply["data"]))
    click.echo(value.hex() if isinstance(value, bytes) else value)


@command.command()
@click.argument("node", type=click.IntRange(1, 254))
@click.argument("index")
@click.argument("sub")
@click.argument("value")
@_common
def write(node: int, index: str, sub: str, value: str, run_dir: str | None,
          type_: str | None) -> None:
    """Write VALUE to NODE's INDEX/SUB."""
    i, s = _int(index), _int(sub)
    dt = _type_of(node, i, s, type_)
    try:
        if dt in (DataType.OCTET_STRING, DataType.DOMAIN):
            v: object = bytes.fromhex(value)
        elif dt is DataType.VISIBLE_STRING:
            v = value
        elif dt in (DataType.REAL32, DataType.REAL64):
            v = float(value)
        elif dt is DataType.BOOLEAN:
            v = value.lower() in ("1", "true", "yes", "on")
        else:
            v = int(value, 0)
        data = encode_value(dt, v)
    except (ValueError, OverflowError, Exception) as exc:
        raise click.BadParameter(f"{value!r} is not a valid {dt.name}: {exc}")
    _call(run_dir, {"op": "sdo_write", "node": node, "index": i, "sub": s, "data": data.hex()})
    click.echo("ok")
