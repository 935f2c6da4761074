"""One way to declare and start a CN appliance (docs/DESIGN.md, "Node runtime").

A CN appliance is a :class:`CnAppliance`: its name, its process data (``process_data.LAYOUT``),
the function that builds its dictionary (``process_data.object_dictionary``) and the factory of
its application object. Its ``__main__.py`` is that declaration and one call, ``.main()``;
:func:`run_cn_appliance` does the rest, the same for every CN:

1. the shared options (appliances.common.node_cli): node, CN, zenoh;
2. the process set-up (logging, GIL switch interval), the declaration's ``prepare`` (e.g.
   compiling kernels before the first cycle, not in it), then real time (with --rt), so the
   start-up work never runs above the plant;
3. the dictionary, with the cycle and loss threshold of the command line;
4. the zenoh session, the node's port and its device (epl.device.CnDevice);
5. the application, made by the factory from a :class:`CnContext`, attached to the device
   through its hooks (one ``device.attach(app.app_hooks())``);
6. its figures in ``<name>.app.json`` beside the node's status file (app_status_path);
7. the node's loop (epl.runtime.process.run_cn) until SIGTERM/SIGINT or --duration; then the
   application, the session and the port are closed, in that order.

Every CN application object offers the same small interface, :class:`CnApplication`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Protocol

import click

from appliances.common.node_cli import (CnOptions, ZenohOptions, cn_options, zenoh_options)
from epl.device import CnAppHooks, CnDevice
from epl.dll.cn import CnConfig
from epl.od import ObjectDictionary
from epl.pdo_layout import CnPdoLayout
from epl.runtime.process import identity_from_od, run_cn
from epl.runtime.status import StatusWriter, app_status_path

log = logging.getLogger("appliances")


class CnApplication(Protocol):
    """What every CN application object offers its appliance.

    ``app_hooks()``: what it gives its device (epl.device.CnAppHooks: the RPDO listener, the
    step, the NMT listener, the descriptors that wake the node's loop), asked once, before the
    loop starts. ``snapshot(final)``: its figures as a JSON-able dict, called from the status
    thread (never from the cycle) for ``<name>.app.json``; ``final=True`` for the run's last
    write, which may cover what is too costly to compute live (the camera's latency parts over
    the whole run). ``save_samples(path)``: at the end of a run, the per-sample figures the
    self-score summarises over its own window (the camera's latency parts, each with its time),
    as an .npz at ``path`` (``<name>.latency.npz``); nothing, for an application without any.
    ``close()``: stop its threads and undeclare its zenoh publishers and subscribers (the
    session itself is the appliance's).
    """

    def app_hooks(self) -> CnAppHooks: ...

    def snapshot(self, final: bool = False) -> dict: ...

    def save_samples(self, path: str) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class CnContext:
    """What a CN application is made from: its device (the OD is ``device.od``, the cycle
    engine ``device.cn``), the appliance's zenoh session and the command line's options."""

    device: CnDevice
    session: object
    options: CnOptions

    @property
    def od(self) -> ObjectDictionary:
        return self.device.od


@dataclass(frozen=True)
class CnAppliance:
    """A CN appliance, declared once (module doc)."""

    #: the package under appliances/ (``python -m appliances.<name>``)
    name: str
    #: the command's help: what the node does
    summary: str
    #: its process data, shared with the MN (``process_data.LAYOUT``); its node ID is the CN's
    layout: CnPdoLayout
    #: a fresh dictionary with the default mapping written (``process_data.object_dictionary``)
    dictionary: Callable[[], ObjectDictionary]
    #: the application object, given the device, the zenoh session and the options
    make_app: Callable[[CnContext], CnApplication]
    #: run once before the node starts (after the process set-up)
    prepare: Callable[[], None] | None = None
    #: offer --node-id (default: the layout's node ID)
    node_id_option: bool = False
    #: the appliance's own power-up settings as command-line options (click options), and
    #: what each writes into its dictionary: ``power_up(od, values)`` with the options' values
    #: by name, after the shared options are configured (as stored parameters would be)
    own_options: tuple[Callable[[Callable], Callable], ...] = ()
    power_up: Callable[[ObjectDictionary, dict[str, object]], None] | None = None

    def command(self) -> click.Command:
        """The appliance's command line: the node, CN and zenoh options (node_cli)."""
        def main(**kwargs: object) -> None:
            zenoh = ZenohOptions.take(kwargs)
            node_id = kwargs.pop("node_id", self.layout.node_id)
            options = CnOptions.take(kwargs, node_id=node_id)
            run_cn_appliance(self, options, zenoh, own=kwargs)

        main.__doc__ = self.summary
        fn: Callable = zenoh_options(main)
        for opt in reversed(self.own_options):
            fn = opt(fn)
        if self.node_id_option:
            fn = click.option("--node-id", type=click.IntRange(1, 239),
                              default=self.layout.node_id, show_default=True)(fn)
        fn = cn_options(fn)
        return click.command(context_settings={"help_option_names": ["-h", "--help"]})(fn)

    def main(self) -> None:
        """``python -m appliances.<name>``."""
        self.command()(prog_name=f"python -m appliances.{self.name}")


def run_cn_appliance(appliance: CnAppliance, options: CnOptions, zenoh: ZenohOptions,
                     own: dict[str, object] | None = None) -> None:
    """Start the appliance's node with its application, run it, close everything (module doc).
    ``own``: the values of the appliance's own options (:attr:`CnAppliance.own_options`)."""
    # the start-up work before real time, so it never starves the plant or the other nodes
    options.setup_process(realtime=False)
    if appliance.prepare is not None:
        appliance.prepare()
    options.enter_realtime()  # before zenoh starts its threads: they inherit the policy
    od = appliance.dictionary()
    options.configure(od)
    if appliance.power_up is not None:
        appliance.power_up(od, own or {})
    session = zenoh.open_session()
    try:
        cfg = CnConfig(options.node_id, cycle_us=options.cycle_us, identity=identity_from_od(od))
        device = CnDevice(options.cn_transport(), cfg, od)
        try:
            app = appliance.make_app(CnContext(device, session, options))
        except BaseException:
            device.cn.t.close()
            raise
        try:
            device.attach(app.app_hooks())
            status = StatusWriter(app_status_path(options.status_file), app.snapshot,
                                  final=lambda: app.snapshot(final=True),
                                  save_samples=app.save_samples)
            status.start()
            log.info("%s: node %d, zenoh %s", appliance.name, options.node_id,
                     ", ".join(zenoh.zenoh_connect))
            try:
                run_cn(device, duration=options.duration, status_file=options.status_file)
            finally:
                status.stop()
        finally:
            app.close()
    finally:
        session.close()
