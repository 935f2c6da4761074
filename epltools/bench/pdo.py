"""`eplcell bench pdo`: the PDO copy plans' cost per call (TxPdo.pack_into, RxPdo.unpack_from)."""
from __future__ import annotations

import json
import time

import click

from epl.constants import C_DLL_ISOCHR_MAX_PAYL
from epl.od import DataType, ObjectDictionary
from epl.pdo import RPDO_MAPPING, TPDO_MAPPING, RxPdo, TxPdo, configure_mapping, mapping_entries


def benchmark(n_objects: int = 10, iterations: int = 200_000, repeats: int = 7) -> dict:
    """Cost of one TxPdo.pack_into and one RxPdo.unpack_from over an ``n_objects`` mapping.

    The mapping mixes the types a cell PDO carries (U8/U16/I32/U32/U64/REAL32). Returns the
    median and best of ``repeats`` runs, µs per call.
    """
    from epl.od import Access, var

    types = [DataType.UNSIGNED32, DataType.INTEGER32, DataType.UNSIGNED16, DataType.UNSIGNED8,
             DataType.REAL32, DataType.UNSIGNED64, DataType.INTEGER16]
    app = [var(0x2000 + i, f"Bench_{i}", types[i % len(types)], Access.RW, pdo=True)
           for i in range(n_objects)]
    from epl.profiles import cn_communication, DeviceIdentity

    od = ObjectDictionary(cn_communication(1, DeviceIdentity()) + app, node_id=1)
    objects = [(0x2000 + i, 0) for i in range(n_objects)]
    configure_mapping(od, TPDO_MAPPING, mapping_entries(od, objects))
    configure_mapping(od, RPDO_MAPPING, mapping_entries(od, objects))
    tx, rx = TxPdo(od, 0), RxPdo(od, 0)
    buf = bytearray(C_DLL_ISOCHR_MAX_PAYL)

    def timed(fn, *args) -> list[float]:
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter_ns()
            for _ in range(iterations):
                fn(*args)
            runs.append((time.perf_counter_ns() - t0) / iterations / 1000)
        return sorted(runs)

    pack = timed(tx.pack_into, buf, 10)
    unpack = timed(rx.unpack_from, buf, 10, tx.size)
    return {"objects": n_objects, "payload_octets": tx.size, "iterations": iterations,
            "repeats": repeats,
            "pack_us_median": pack[len(pack) // 2], "pack_us_best": pack[0],
            "unpack_us_median": unpack[len(unpack) // 2], "unpack_us_best": unpack[0]}


@click.command("pdo")
@click.option("--objects", default=10, show_default=True, help="objects in the mapping")
@click.option("--iterations", default=200_000, show_default=True)
@click.option("--repeats", default=7, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def command(objects: int, iterations: int, repeats: int, as_json: bool) -> None:
    """PDO copy cost: TxPdo.pack_into / RxPdo.unpack_from per call (µs)."""
    if objects < 1 or objects > 32:
        raise click.BadParameter("must be 1..32", param_hint="--objects")
    if iterations < 1 or repeats < 1:
        raise click.BadParameter("must be positive", param_hint="--iterations/--repeats")
    r = benchmark(objects, iterations, repeats)
    if as_json:
        click.echo(json.dumps(r))
    else:
        click.echo(f"{r['objects']} objects, {r['payload_octets']} octets: "
                   f"pack {r['pack_us_median']:.3f} µs (best {r['pack_us_best']:.3f}), "
                   f"unpack {r['unpack_us_median']:.3f} µs "
                   f"(best {r['unpack_us_best']:.3f}), median of {r['repeats']}")
