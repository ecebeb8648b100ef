"""`gdn pick`: the product's main job, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def pick(
    url: str | None = typer.Option(None, help="A running service; default: start one locally."),
    model: Path | None = typer.Option(None, help="Model folder for the local service."),
    categories: str = typer.Option(
        "cat10", help="Comma-separated categories, or cat10 for the ten CAT10 ones."
    ),
    poses: int = typer.Option(5, min=1, help="Trials (random stable poses) per category."),
    seed: int = typer.Option(0),
    sampler: str = typer.Option("ddim", help="ddim or ddpm."),
    guidance: bool = typer.Option(True, help="Collision-cost guidance."),
    gui: bool = typer.Option(False, help="Open PyBullet's window."),
    out: Path = typer.Option(Path("artifacts/pick"), help="PNGs (one per trial) and the GIF."),
    json_path: Path | None = typer.Option(None, "--json", help="Every trial and success_rate."),
) -> None:
    """Pick test objects off a table with a simulated Panda, grasps from the service."""
    from rich.console import Console
    from rich.table import Table

    from gdn_client.pick import CAT10, PickConfig, local_service, run_picks

    chosen = [c.strip() for c in categories.split(",") if c.strip()]
    cfg = PickConfig(
        categories=CAT10 if chosen == ["cat10"] else tuple(chosen),
        poses=poses, seed=seed, sampler=sampler, guidance=guidance, out=str(out), gui=gui,
    )  # fmt: skip
    if url is None:
        from gdn_service.settings import ServiceSettings

        folder = model if model is not None else ServiceSettings().model_dir
        if not (Path(folder) / "encoder.onnx").is_file():
            raise typer.BadParameter(
                f"no exported model in {folder}: train and export one (MODEL.md), or pass --url"
            )
        with local_service(model) as local_url:
            report = run_picks(cfg, local_url)
    else:
        report = run_picks(cfg, url)
    table = Table(title=f"gdn pick: {len(report['trials'])} trials")
    for col in ("object", "pose", "attempts", "outcome", "latency ms"):
        table.add_column(col)
    for t in report["trials"]:
        mark = "[green]success[/green]" if t["success"] else f"[red]{t['outcome']}[/red]"
        table.add_row(
            t["object_id"], str(t["pose_seed"]), str(t["attempts"]), mark,
            f"{t['latency_ms']:.0f}",
        )  # fmt: skip
    console = Console()
    console.print(table)
    console.print(
        f"success rate {report['success_rate']:.1%}  outcomes {report['outcomes']}  "
        f"mean attempts {report['mean_attempts']:.2f}  PNGs in {out}"
    )
    if json_path is not None:
        json_path.write_text(json.dumps(report, indent=1))
