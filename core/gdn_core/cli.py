"""The `gdn` command line. Each product area adds its sub-commands here, imported lazily so that
`gdn --help` and the service's commands never import torch or pybullet."""

from __future__ import annotations

import json

import typer

from gdn_client import cli as client_cli
from gdn_data.cli import app as data_app
from gdn_service import cli as service_cli
from gdn_train import cli as train_cli

app = typer.Typer(help="Grasp Diffusion Network: data, training, export, serving and picking.")
gripper_app = typer.Typer(help="The Franka Panda gripper model: collision spheres, control points.")
app.add_typer(gripper_app, name="gripper")
app.add_typer(data_app, name="data")
app.command("train")(train_cli.train)
app.command("export")(train_cli.export)
app.command("eval")(train_cli.evaluate)
app.command("bench")(train_cli.bench)
app.command("rank-check")(train_cli.rank_check)
app.command("serve")(service_cli.serve)
app.command("openapi")(service_cli.openapi)
app.command("pick")(client_cli.pick)


@app.command()
def info() -> None:
    """Print the versions of the definitions a model records (gripper, diffusion schedule)."""
    from gdn_core import gripper
    from gdn_core.schedule import cosine_schedule

    info = {
        "gripper_version": gripper.GRIPPER_VERSION,
        "diffusion_schedule": cosine_schedule().to_metadata(),
    }
    typer.echo(json.dumps(info, indent=2))


@gripper_app.command("fit")
def gripper_fit() -> None:
    """Refit the collision spheres, bake the collision meshes' hulls; rewrite both JSONs."""
    from gdn_core.gripper_fit import (
        ASSET_PATH,
        HULL_ASSET_PATH,
        write_gripper_json,
        write_hull_json,
    )

    payload = write_gripper_json()
    hull = write_hull_json()
    from gdn_core import gripper  # imported after the writes, so it reads the new files

    typer.echo(f"wrote {ASSET_PATH} ({gripper.GRIPPER_VERSION})")
    typer.echo(json.dumps(payload["fit"]["stats"], indent=2))
    typer.echo(f"wrote {HULL_ASSET_PATH} ({gripper.HULL_VERSION}, {hull['num_vertices']} vertices)")


if __name__ == "__main__":
    app()
