"""`gdn train`, `gdn export`, `gdn eval`: the model's life cycle on the command line."""

from __future__ import annotations

from pathlib import Path

import typer

DEFAULT_MODEL = Path("models/gdn-default")


def train(
    config: Path = typer.Argument(..., exists=True, dir_okay=False, help="TOML config."),
    device: str = typer.Option("auto", help="cpu, cuda, cuda:N or auto (a GPU when present)."),
) -> None:
    """Train (or resume) the model of CONFIG; writes checkpoint.pt, loss.png under train.out.

    Several GPUs or hosts: `torchrun --nproc_per_node N -m gdn_train.train CONFIG`.
    """
    from gdn_train.config import load_config
    from gdn_train.train import train as run

    out = run(load_config(config), device)
    typer.echo(f"checkpoint in {out}")


def export(
    run: Path = typer.Argument(..., exists=True, file_okay=False, help="A training run folder."),
    out: Path = typer.Option(DEFAULT_MODEL, help="Folder for the ONNX graphs."),
) -> None:
    """Export a run's EMA weights to ONNX (encoder + denoiser/decoder) with their metadata."""
    from gdn_train.export import dataset_record, export_model, load_trained

    cfg, _, _ = load_trained(run)
    metadata = export_model(run, out, dataset_record(Path(cfg.train.data)))
    typer.echo(f"exported {metadata['model_kind']} model to {out}")
