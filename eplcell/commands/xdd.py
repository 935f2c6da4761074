"""`eplcell xdd NODE [-o FILE]`: write a node's XML Device Description (EPSG DS 311)."""
from __future__ import annotations

import click

from eplcell.commands.output_file import OutputFile


@click.command("xdd")
@click.argument("node")
@click.option("-o", "--output", type=OutputFile(),
              help="file to write (default: standard output)")
@click.option("--actual", is_flag=True,
              help="also give each entry's current value (actualValue, XDC style)")
def command(node: str, output: str | None, actual: bool) -> None:
    """Write the XDD of NODE: a node ID or a name (mn, camera, drive, io)."""
    from epl.xdd import profile_xdd
    from eplcell.appliance_profiles import appliance_profile

    try:
        profile = appliance_profile(node)
    except KeyError as exc:
        raise click.BadParameter(str(exc.args[0]), param_hint="NODE") from None
    text = profile_xdd(profile, actual=actual)
    if output:
        with open(output, "w", encoding="utf-8") as f:
            f.write(text)
        click.echo(f"{profile.name} (node {profile.node_id}): "
                   f"{len(profile.entries)} objects -> {output}", err=True)
    else:
        click.echo(text, nl=False)
