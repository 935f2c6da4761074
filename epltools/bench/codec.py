"""`eplcell bench codec`: encode/decode time per frame type, fast path against scapy.

Each operation runs in batches (a batch = many back-to-back calls, timed as one with
``perf_counter_ns``, the garbage collector off); the per-call time of a batch is its time over
its calls. We report, per frame type and operation, the median over batches (the typical cost)
and the 99th percentile (what a noisy, shared machine does to it), in µs per frame. The target
for the cycle: every cyclic frame (SoC, PReq, PRes, SoA) encodes and decodes in ≤ 2 µs.
"""
from __future__ import annotations

import json
import os
import platform
import statistics
import time
from typing import Callable

import click

import epl
from epl.constants import NMTCommandId, RequestedServiceId, SdoCommandId
from epl.frames import (ErrorEntry, IdentResponse, NMTCommand, PReq, PRes, Sdo, SdoCommand, SoA,
                        SoC, StatusResponse, node_list_to_bits)
from epltools.bench import gc_paused

CYCLIC = ("SoC", "PReq", "PRes", "SoA")
TARGET_US = 2.0

#: one frame of each type, sized as the cell sends them (PDOs of a few octets)
FRAMES: dict[str, epl.Frame] = {
    "SoC": SoC(mc=True, net_time=1_700_000_000_123_456_789, relative_time=123_456),
    "PReq": PReq(dst=2, rd=True, pdo_version=0x10, payload=bytes(range(12))),
    "PRes": PRes(src=1, nmt_status=0xFD, rd=True, pr=3, rs=1, pdo_version=0x10,
                 payload=bytes(range(16))),
    "SoA": SoA(nmt_status=0xFD, requested_service_id=RequestedServiceId.STATUS_REQUEST,
               requested_service_target=3),
    "IdentResponse": IdentResponse(src=1, nmt_status=0x1D, feature_flags=0x45,
                                   device_type=0x000F0191, vendor_id=0x1A,
                                   ip_address="192.168.100.1", subnet_mask="255.255.255.0",
                                   host_name="cn-camera"),
    "StatusResponse": StatusResponse(src=3, nmt_status=0xFD, error_entries=(
        ErrorEntry(0x1001, 0x8235, 1_700_000_000_000_000_001, 7),)),
    "NMTCommand": NMTCommand(dst=255, command_id=NMTCommandId.NMT_START_NODE_EX,
                             command_data=node_list_to_bits({1, 2, 3})),
    "Sdo": Sdo(dst=1, src=240, receive_con=2, send_sequence_number=1, send_con=2,
               command=SdoCommand(7, SdoCommandId.WRITE_BY_INDEX,
                                  payload=b"\x00\x20\x01\x00" + bytes(4))),
}


def _batches(fn: Callable[[], object], calls: int, batches: int) -> list[float]:
    """Per-call µs of each batch."""
    out = []
    with gc_paused():
        for _ in range(batches):
            t0 = time.perf_counter_ns()
            for _ in range(calls):
                fn()
            out.append((time.perf_counter_ns() - t0) / calls / 1000)
    return out


def _summary(per_call: list[float]) -> dict[str, float]:
    per_call = sorted(per_call)
    p99 = per_call[min(len(per_call) - 1, round(0.99 * (len(per_call) - 1)))]
    return {"median_us": round(statistics.median(per_call), 3), "p99_us": round(p99, 3),
            "min_us": round(per_call[0], 3)}


def measure(scapy: bool = True, calls: int = 200, batches: int = 200,
            scapy_calls: int = 5, scapy_batches: int = 40) -> dict:
    """Figures for every frame type: fast path encode, encode_into, decode; scapy build and
    dissect."""
    results: dict[str, dict] = {}
    buf = bytearray(1500)
    if scapy:
        from epltools.scapy_layers import EPL, from_frame
    for name, frame in FRAMES.items():
        raw = frame.encode()
        decode = epl.decode
        assert decode(raw) == frame
        row = {
            "octets": len(raw),
            "fast_encode": _summary(_batches(frame.encode, calls, batches)),
            "fast_encode_into": _summary(_batches(lambda: frame.encode_into(buf, 0), calls,
                                                  batches)),
            "fast_decode": _summary(_batches(lambda: decode(raw), calls, batches)),
        }
        if scapy:
            pkt = from_frame(frame)
            assert bytes(pkt) == raw
            row["scapy_encode"] = _summary(_batches(lambda: bytes(pkt), scapy_calls,
                                                    scapy_batches))
            row["scapy_decode"] = _summary(_batches(lambda: EPL(raw), scapy_calls,
                                                    scapy_batches))
        results[name] = row
    worst = max(results[n][op]["median_us"] for n in CYCLIC
                for op in ("fast_encode", "fast_decode"))
    return {
        "benchmark": "codec",
        "unit": "µs per frame",
        "statistics": f"median and p99 over {batches} batches of {calls} calls (scapy: "
                      f"{scapy_batches} x {scapy_calls}), gc off",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "load_average": [round(x, 2) for x in os.getloadavg()]},
        "target": {"cyclic_frames": list(CYCLIC), "median_us_at_most": TARGET_US,
                   "worst_cyclic_median_us": worst, "met": worst <= TARGET_US},
        "frames": results,
    }


def _table(r: dict) -> str:
    cols = ["fast_encode", "fast_encode_into", "fast_decode", "scapy_encode", "scapy_decode"]
    lines = [f"{'frame':<15}{'octets':>7}" + "".join(f"{c:>22}" for c in cols),
             f"{'':<22}" + "".join(f"{'median / p99 µs':>22}" for _ in cols)]
    for name, row in r["frames"].items():
        cells = []
        for c in cols:
            s = row.get(c)
            cells.append(f"{s['median_us']:>10.2f} / {s['p99_us']:<9.2f}" if s else f"{'-':>22}")
        lines.append(f"{name:<15}{row['octets']:>7}" + "".join(cells))
    t = r["target"]
    lines.append(f"\ncyclic frames (SoC PReq PRes SoA), worst fast-path median: "
                 f"{t['worst_cyclic_median_us']:.2f} µs; target ≤ {TARGET_US} µs: "
                 f"{'met' if t['met'] else 'NOT met'}")
    lines.append(f"{r['statistics']}; load average {r['machine']['load_average']} on "
                 f"{r['machine']['cpus']} CPUs")
    return "\n".join(lines)


@click.command()
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--no-scapy", is_flag=True, help="Measure the fast path only.")
@click.option("--calls", type=click.IntRange(1, 100_000), default=200, show_default=True,
              help="Calls per timed batch (fast path).")
@click.option("--batches", type=click.IntRange(5, 100_000), default=200, show_default=True,
              help="Timed batches per operation (fast path).")
def command(as_json: bool, no_scapy: bool, calls: int, batches: int) -> None:
    """Encode and decode time per POWERLINK frame type, fast path and scapy."""
    result = measure(scapy=not no_scapy, calls=calls, batches=batches)
    click.echo(json.dumps(result, indent=2, ensure_ascii=False) if as_json else _table(result))
