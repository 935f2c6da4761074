"""`eplcell button estop-cabinet|estop-robot|reset press|release`: a user at the cell.

Publishes one BUTTON_CMD on zenoh to the running plant and waits until the plant's published
button state shows it, so the user knows the press arrived (exit 1 if no plant answered).
An E-stop stays pressed until released (a latching mushroom button); reset is momentary, so
`press` then `release` it.
"""
from __future__ import annotations

import click

from appliances.common import bus
from eplcell.operator import BUTTONS, press


@click.command()
@click.argument("button", type=click.Choice(sorted(BUTTONS)))
@click.argument("action", type=click.Choice(["press", "release"]))
@click.option("--connect", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True,
              help="zenoh endpoint of the plant (repeatable)")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=5.0, show_default=True,
              help="seconds to wait for the plant to show the new state")
def command(button: str, action: str, connect: tuple[str, ...], timeout: float) -> None:
    """Press or release an E-stop or the reset button of the running cell."""
    for ep in connect:
        if "/" not in ep or ":" not in ep:
            raise click.BadParameter(f"{ep!r} is not a zenoh endpoint like tcp/127.0.0.1:7447",
                                     param_hint="--connect")
    pressed = action == "press"
    if not press(button, pressed, list(connect), timeout):
        raise click.ClickException(f"no plant confirmed {button} {action} within {timeout} s "
                                   f"(connect {', '.join(connect)})")
    click.echo(f"{button} {'pressed' if pressed else 'released'}")
