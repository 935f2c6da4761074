"""`eplcell record --duration S -o FILE`: save the event stream (with its labels), optionally the
frames, for replay and for the LDSI work.

Formats, chosen by the file name:
- ``.npz`` (numpy): ``events`` (EVENT_DTYPE: t µs, x, y, p ±1), ``labels`` (u1, EventLabel,
  index-aligned), ``truth`` (TRUTH_DTYPE), and with --frames ``frames`` (N, 480, 640 u8) and
  ``frame_meta`` (FRAME_META_DTYPE).
- ``.aedat4`` (iniVation, written with dv-processing; DV, dv-processing and tonic read it):
  stream ``events`` 128x128 and with --frames ``frames`` 640x480. AEDAT4 has no per-event
  label, so labels and truth go to ``FILE.labels.npz`` beside it (index-aligned with the events).
- ``.aedat`` (AEDAT 2.0, DVS128 address layout: jAER, AedatTools and tonic read it): events
  only (no frames), labels and truth beside it as for AEDAT4.
Live (default) it subscribes to a running plant; --offline runs the plant in-process instead
(seeded, valves from a cn_io path), as fast as it can.
"""
from __future__ import annotations

import pathlib
import time

import click
import numpy as np

from appliances.common import bus
from appliances.common.events import EVENT_DTYPE, LABEL_DTYPE
from appliances.common.npzfile import save_npz
from eplcell.commands.output_file import OutputFile

UNKNOWN_LABEL = 255  # an event batch whose label message never arrived


def _live(duration: float, frames: bool, connect: list[str]) -> dict[str, np.ndarray]:
    session = bus.open_session(listen=[], connect=connect)
    try:
        subs = {k: bus.BusSubscriber(session, k, maxsize=1_000_000)
                for k in (bus.Key.EVENTS, bus.Key.LABELS, bus.Key.TRUTH)}
        if frames:
            subs[bus.Key.FRAMES] = bus.BusSubscriber(session, bus.Key.FRAMES, maxsize=100_000)
        time.sleep(duration)
        got = {k: s.drain() for k, s in subs.items()}
        stats = {k: s.stats for k, s in subs.items()}
    finally:
        session.close()
    if not got[bus.Key.EVENTS]:
        raise click.ClickException(f"no events from a plant at {', '.join(connect)} in {duration} s")
    labels = {m.seq: m["labels"] for m in got[bus.Key.LABELS]}
    ev, lab = [], []
    for m in got[bus.Key.EVENTS]:
        e = m["events"]
        lb = labels.get(m.seq)
        ev.append(e)
        lab.append(lb if lb is not None and len(lb) == len(e) else np.full(len(e), UNKNOWN_LABEL, LABEL_DTYPE))
    out = {"events": np.concatenate(ev), "labels": np.concatenate(lab),
           "truth": np.concatenate([m["truth"] for m in got[bus.Key.TRUTH]]) if got[bus.Key.TRUTH]
           else np.zeros(0, bus.TRUTH_DTYPE)}
    if frames:
        fr = got[bus.Key.FRAMES]
        out["frames"] = np.stack([m["image"] for m in fr]) if fr else np.zeros((0, 480, 640), np.uint8)
        out["frame_meta"] = np.concatenate([m["meta"] for m in fr]) if fr else np.zeros(0, bus.FRAME_META_DTYPE)
    st = stats[bus.Key.EVENTS]
    click.echo(f"events: {st.received} messages, {st.gaps} lost, {st.reorders} reordered, "
               f"{st.malformed} malformed", err=True)
    return out


def _offline(duration: float, frames: bool, seed: int, path: str, speed: str) -> dict[str, np.ndarray]:
    from appliances.cn_io.paths import ValveSequencer
    from appliances.plant.core import Plant, PlantConfig

    try:
        seq = ValveSequencer(path, speed)
    except ValueError as e:
        raise click.BadParameter(str(e)) from None
    plant = Plant(seed=seed, config=PlantConfig(frames=frames))
    ticks = list(plant.run(duration, seq.step))
    out = {"events": np.concatenate([t.events for t in ticks]),
           "labels": np.concatenate([t.labels for t in ticks]),
           "truth": np.concatenate([t.truth for t in ticks])}
    if frames:
        fr = [f for t in ticks for f in t.frames]
        out["frames"] = np.stack([img for _, img in fr])
        out["frame_meta"] = np.concatenate([m for m, _ in fr])
    return out


def write_aedat4(path: pathlib.Path, events: np.ndarray, frames: np.ndarray | None = None,
                 frame_meta: np.ndarray | None = None) -> None:
    """Events (and frames) into an AEDAT4 file with dv-processing (timestamps in µs)."""
    import dv_processing as dv

    from appliances.common.geometry import EVENT_CAMERA, FRAME_CAMERA

    cfg = dv.io.MonoCameraWriter.Config("eplcell-plant")
    cfg.addEventStream((EVENT_CAMERA.width, EVENT_CAMERA.height))
    if frames is not None:
        cfg.addFrameStream((FRAME_CAMERA.width, FRAME_CAMERA.height))
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    store = dv.EventStore()
    push = store.push_back  # dv-processing has no bulk numpy import: ~1 µs per event, offline
    for t, x, y, p in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                          (events["p"] > 0).tolist()):
        push(t, x, y, p)
    if len(store):
        writer.writeEvents(store)
    if frames is not None:
        for meta, img in zip(frame_meta, frames):
            writer.writeFrame(dv.Frame(int(meta["t_start_ns"]) // 1000, np.ascontiguousarray(img)))
    del writer  # flushes and closes the file


@click.command()
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), required=True,
              help="seconds to record")
@click.option("-o", "--output", type=OutputFile(), required=True,
              help="FILE.npz, FILE.aedat4 or FILE.aedat (AEDAT 2.0)")
@click.option("--frames/--no-frames", default=False, show_default=True, help="also the frames")
@click.option("--connect", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True,
              help="zenoh endpoint of the plant (repeatable)")
@click.option("--offline", is_flag=True, help="simulate in-process instead of recording a cell")
@click.option("--seed", type=int, default=0, show_default=True, help="--offline: plant seed")
@click.option("--path", "path_name", default="loop", show_default=True, help="--offline: ball path")
@click.option("--speed", default="medium", show_default=True, help="--offline: low|medium|high")
def command(duration: float, output: str, frames: bool, connect: tuple[str, ...], offline: bool,
            seed: int, path_name: str, speed: str) -> None:
    """Record the event stream with ground-truth labels (and frames)."""
    out_path = pathlib.Path(output)
    if out_path.suffix not in (".npz", ".aedat4", ".aedat"):
        raise click.BadParameter("must end in .npz, .aedat4 or .aedat", param_hint="-o")
    if out_path.suffix == ".aedat" and frames:
        raise click.BadParameter("AEDAT 2.0 (.aedat) holds events only: no --frames",
                                 param_hint="--frames")
    for ep in connect:
        if "/" not in ep or ":" not in ep:
            raise click.BadParameter(f"{ep!r} is not a zenoh endpoint", param_hint="--connect")
    data = (_offline(duration, frames, seed, path_name, speed) if offline
            else _live(duration, frames, list(connect)))
    assert data["events"].dtype == EVENT_DTYPE
    try:
        _write(out_path, data)
    except OSError as exc:
        raise click.ClickException(f"{out_path}: {exc.strerror or exc}") from None
    click.echo(f"{out_path}: {len(data['events'])} events"
               + (f", {len(data['frames'])} frames" if frames else ""))


def _write(out_path: pathlib.Path, data: dict) -> None:
    """The recording as ``out_path``'s suffix says (AEDAT's labels beside it, .labels.npz)."""
    if out_path.suffix == ".npz":
        save_npz(out_path, compressed=True, **data)
    else:
        if out_path.suffix == ".aedat":
            from appliances.common.aedat import write_aedat2
            from appliances.common.geometry import EVENT_CAMERA

            write_aedat2(out_path, data["events"], EVENT_CAMERA.width, EVENT_CAMERA.height)
        else:
            write_aedat4(out_path, data["events"], data.get("frames"), data.get("frame_meta"))
        save_npz(out_path.with_name(out_path.name + ".labels.npz"), compressed=True,
                 labels=data["labels"], truth=data["truth"])
