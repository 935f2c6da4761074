"""The cell scores itself: `python -m eplcell.scorer` listens to the plant's ground truth.

It runs beside the cell (in the plant's namespace when the cell runs in namespaces) and records,
from zenoh, what the physical world did: the ball and the robot's TCP (truth, 1 kHz), and how
much each sensor put out (the plant's own cumulative counts of event and frame messages and
bytes, `cell/plant/sensor_output` at 10 Hz: taking every frame only to count it cost the
scorer a tenth of a core and the plant a second copy of 20 MB/s). On SIGTERM
it writes ``score.npz`` (the trajectories) and ``score.json`` (counts and rates) into the run
folder; :mod:`eplcell.report` joins them with the nodes' own figures.
"""
from __future__ import annotations

import faulthandler
import json
import signal
import threading
import time
from pathlib import Path

import click
import numpy as np

from appliances.common import bus
from appliances.common.npzfile import save_npz
from epl.clock import now_ns
from eplcell.report import tracking_error


#: the last second's tracking error, rewritten every 0.5 s while the cell runs
LIVE_FILE = "score.live.json"
#: makes the scorer write every thread's Python stack to its log (faulthandler)
STACKS_SIGNAL = signal.SIGUSR1


class Scorer:
    def __init__(self, connect: list[str]) -> None:
        self._lock = threading.Lock()
        self.truth: list[np.ndarray] = []
        self.sizes = {"events": [0, 0], "frames": [0, 0], "truth": [0, 0]}
        self.n_events = 0
        self.malformed = 0
        self.t_start_ns = now_ns()
        #: the first and the latest sensor-output record heard: the rates are their difference
        self.output_first: np.void | None = None
        self.output_last: np.void | None = None
        self.session = bus.open_session(listen=[], connect=connect)
        self._subs = [
            bus.subscribe(self.session, bus.Key.TRUTH, self._on_truth(bus.SCHEMAS[bus.Key.TRUTH])),
            bus.subscribe(self.session, bus.Key.SENSOR_OUTPUT,
                          self._on_output(bus.SCHEMAS[bus.Key.SENSOR_OUTPUT])),
        ]

    def _on_truth(self, schema):
        def cb(sample) -> None:
            raw = bytes(sample.payload.to_bytes())
            try:
                msg = bus.decode(schema, raw)
            except bus.PayloadError:
                self.malformed += 1
                return
            with self._lock:
                self.truth.append(np.array(msg["truth"]))
                s = self.sizes["truth"]
                s[0] += 1
                s[1] += len(raw)
        return cb

    def _on_output(self, schema):
        def cb(sample) -> None:
            try:
                rec = bus.decode(schema, bytes(sample.payload.to_bytes()))["output"]
            except (bus.PayloadError, KeyError):
                self.malformed += 1
                return
            if len(rec) != 1:
                self.malformed += 1
                return
            with self._lock:
                if self.output_first is None:
                    self.output_first = rec[0].copy()
                self.output_last = rec[0].copy()
        return cb

    def sensor_output(self) -> tuple[dict[str, list[int]], int, float]:
        """Messages and bytes per sensor stream, events, and the seconds they span: between the
        first and the latest sensor-output record heard (zero without two of them)."""
        a, b = self.output_first, self.output_last
        if a is None or b is None or b["t_ns"] <= a["t_ns"]:
            return {"events": [0, 0], "frames": [0, 0]}, 0, 0.0
        d = {k: int(b[k]) - int(a[k]) for k in bus.SENSOR_OUTPUT_DTYPE.names if k != "t_ns"}
        return ({"events": [d["event_messages"], d["event_bytes"]],
                 "frames": [d["frame_messages"], d["frame_bytes"]]},
                d["events"], (int(b["t_ns"]) - int(a["t_ns"])) / 1e9)

    def write(self, run_dir: Path) -> None:
        with self._lock:
            truth = (np.concatenate(self.truth) if self.truth
                     else np.zeros(0, dtype=bus.TRUTH_DTYPE))
            sizes = {k: list(v) for k, v in self.sizes.items()}
            output, n_events, span = self.sensor_output()
        wall = (now_ns() - self.t_start_ns) / 1e9
        rates = {k: v[1] / span for k, v in output.items()} if span else {}
        rates["truth"] = sizes["truth"][1] / wall
        sizes.update(output)
        # uncompressed: an hour of 1 kHz truth (~200 MB) is written in about a second, where
        # compressing it outlasted the cell's 10 s stop budget and the score was lost
        # in small writes: one 16 MiB write() holds a core against the nodes (npzfile)
        save_npz(run_dir / "score.npz", truth=truth)
        (run_dir / "score.json").write_text(json.dumps({
            "wall_s": wall, "truth_records": int(truth.size), "messages": sizes,
            "raw_events": n_events, "malformed": self.malformed,
            "sensor_output_s": span, "rates_bytes_per_s": rates,
        }, indent=1))

    def live(self, window_s: float = 1.0) -> dict:
        """The tracking error (TCP to ball, mm) over the last `window_s` of truth: the live
        status line of `eplcell up` shows it."""
        need = int(window_s * 1000)  # the plant's 1 kHz truth
        with self._lock:
            recent, n = [], 0
            for a in reversed(self.truth):
                recent.append(a)
                n += len(a)
                if n >= need:
                    break
        if not recent:
            return {}
        tr = np.concatenate(recent[::-1])[-need:]
        _, e = tracking_error(tr, 0.0)  # the report's own measure
        e = e[np.isfinite(e)]
        if not len(e):
            return {}
        return {"t_ns": int(tr["t_ns"][-1]), "window_s": window_s,
                "error_rms_mm": float(np.sqrt(np.mean(e ** 2))), "error_now_mm": float(e[-1])}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


@click.command()
@click.option("--connect", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True)
@click.option("--run-dir", type=click.Path(file_okay=False), required=True)
@click.option("--duration", type=float, default=None)
def main(connect: tuple[str, ...], run_dir: str, duration: float | None) -> None:
    """Record the plant's ground truth and the sensors' output until SIGTERM."""
    stop = threading.Event()
    # the cell asks for every thread's stack (into this process's log) before it kills a
    # scorer that did not stop when told: its score is lost, so at least say where it hung
    faulthandler.register(STACKS_SIGNAL, all_threads=True)
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    scorer = Scorer(list(connect))
    end = time.monotonic() + duration if duration else None
    try:
        live = Path(run_dir, LIVE_FILE)
        while not stop.wait(0.5):
            if end is not None and time.monotonic() >= end:
                break
            now = scorer.live()
            if now:
                tmp = live.with_suffix(".tmp")
                tmp.write_text(json.dumps(now))
                tmp.replace(live)
    finally:
        scorer.write(Path(run_dir))
        scorer.close()


if __name__ == "__main__":
    main()
