"""The `gdn` command line. Each product area adds its sub-commands here, imported lazily so that
`gdn --help` and the service's commands never import torch or pybullet."""

from __future__ import annotations

import json

import typer

app = typer.Typer(help="Grasp Diffusion Network: data, training, export, serving and picking.")


@app.command()
def info() -> None:
    """Print the versions of the definitions a model records (gripper, diffusion schedule)."""
    from gdn_core import gripper

    typer.echo(json.dumps({"gripper_version": gripper.GRIPPER_VERSION}, indent=2))


if __name__ == "__main__":
    app()
