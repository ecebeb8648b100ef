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
    from gdn_train.train import TrainingInterruptedError
    from gdn_train.train import train as run

    try:
        out = run(load_config(config), device)
    except TrainingInterruptedError as stopped:
        typer.echo(str(stopped), err=True)
        raise typer.Exit(128 + stopped.signum) from None
    typer.echo(f"checkpoint in {out}")


def export(
    run: Path = typer.Argument(..., exists=True, file_okay=False, help="A training run folder."),
    out: Path = typer.Option(DEFAULT_MODEL, help="Folder for the ONNX graphs."),
) -> None:
    """Export a run's EMA weights to ONNX (encoder + denoiser/decoder) with their metadata."""
    from gdn_train.export import export_model

    metadata = export_model(run, out)
    typer.echo(f"exported {metadata['model_kind']} model to {out}")


def quantize(
    model: Path = typer.Argument(
        ..., exists=True, file_okay=False, help="An exported model folder."
    ),
) -> None:
    """Write the generator's int8 twin (denoiser.int8.onnx) beside its fp32 graph."""
    from gdn_train.export import quantize_generator

    typer.echo(f"wrote {quantize_generator(model)}")


def evaluate(
    model: Path = typer.Option(DEFAULT_MODEL, help="The GDN model folder."),
    euclidean: Path | None = typer.Option(None, help="A GDN-Euclidean model folder (a row)."),
    cvae: Path | None = typer.Option(None, help="A CVAE model folder (a row)."),
    data: Path = typer.Option(Path("artifacts/data/default"), help="Dataset folder."),
    views: int = typer.Option(5, min=1, help="Random stored views per object."),
    grasps: int = typer.Option(100, min=1, help="Grasps per view and method."),
    objects_per_category: int | None = typer.Option(
        None, min=1, help="Evaluate only the first N test objects of each category."
    ),
    split: str = typer.Option(
        "test", help="test | train | all (all: a validation dataset such as --preset val's)."
    ),
    rows: str = typer.Option(
        "paper",
        help="paper: the paper's rows; headline: those of the issue's targets (ground truth,"
        " guided DDPM and DDIM, the service's sampler, the baselines); service: ground truth and"
        " the service's sampler; ddim-noise: DDIM(10) +"
        " guidance over DDIM's η and "
        "low temperature α; ddim-guidance: DDIM(10) at η = 1 over α and guidance K, M (both "
        "for tuning, on a validation dataset); evaluator-guidance: the service's sampler with"
        " the learned evaluator's guidance over the late steps (issue 32, lever 3; tuning).",
    ),
    guidance_grid: bool = typer.Option(
        True, help="All K ∈ {0,1,3} × M ∈ {1,2,3} guidance rows (else only K=3, M=2)."
    ),
    camera_roll: float = typer.Option(
        0.0, help="Degrees: see every view from its camera rolled about the optical axis."
    ),
    scenes: str = typer.Option(
        "floating",
        help="floating | table: a table-scene dataset's (--preset table) views of the objects"
        " resting on the table, scored with the table present (success, table collision).",
    ),
    sensor: str | None = typer.Option(
        None,
        help="A sensor preset (d435, harsh): evaluate the dataset's views as the ideal sensor and"
        " as this one return them, each through the service's cleaning (the sensor copies"
        " DATA/sensors/ideal and DATA/sensors/PRESET: gdn data sensor-views), side by side.",
    ),
    workers: int = typer.Option(0, help="Worker processes (0: one per core)."),
    seed: int = typer.Option(0),
    out: Path = typer.Option(Path("artifacts/eval"), help="Folder for results.md and plots."),
    json_path: Path | None = typer.Option(None, "--json", help="Also write every number here."),
) -> None:
    """Success (physics), EMD and collision rate of each method on the test split."""
    from gdn_train.evaluate import (
        DDIM_GRIDS,
        SCENES,
        SPLITS,
        EvalConfig,
        ddim_grid_methods,
        evaluator_guidance_methods,
        headline_methods,
        paper_methods,
        run_evaluation,
        service_methods,
        write_report,
    )

    if split not in SPLITS:
        raise typer.BadParameter(f"one of {SPLITS}, got {split!r}", param_hint="--split")
    if scenes not in SCENES:
        raise typer.BadParameter(f"one of {SCENES}, got {scenes!r}", param_hint="--scenes")
    if rows == "paper":
        methods = paper_methods(model, euclidean, cvae, full=guidance_grid)
    elif rows == "headline":
        methods = headline_methods(model, euclidean, cvae)
    elif rows == "service":
        methods = service_methods(model)
    elif rows in DDIM_GRIDS:
        if euclidean is not None or cvae is not None:
            raise typer.BadParameter(f"the {rows} rows are GDN's only", param_hint="--rows")
        methods = ddim_grid_methods(model, rows)
    elif rows == "evaluator-guidance":
        methods = evaluator_guidance_methods(model)
    else:
        raise typer.BadParameter(
            "paper, headline, service, ddim-noise, ddim-guidance or evaluator-guidance,"
            f" got {rows!r}",
            param_hint="--rows",
        )
    cfg = EvalConfig(
        data=str(data),
        split=split,
        views=views,
        grasps=grasps,
        objects_per_category=objects_per_category,
        seed=seed,
        workers=workers,
        methods=methods,
        camera_roll_deg=camera_roll,
        scenes=scenes,
    )
    if sensor is not None:
        _evaluate_sensors(cfg, sensor, out, json_path)
        return
    # finished (object, method) rows are kept in OUT/rows: rerunning an interrupted evaluation
    # goes on from there, and a method added later (a baseline) is the only one evaluated
    report = run_evaluation(cfg, rows_dir=out / "rows")
    table = write_report(report, out, json_path)
    typer.echo(table.read_text())
    resumed = f", {report['resumed_rows']} (object, method) rows from earlier runs"
    typer.echo(
        f"report in {out} ({report['wall_time_s']:.0f} s"
        + (resumed if report["resumed_rows"] else "")
        + ")"
    )


def _evaluate_sensors(cfg, sensor: str, out: Path, json_path: Path | None) -> None:
    """`gdn eval --sensor`: the same evaluation on the ideal and the preset's sensor copies of
    cfg.data, each reported in OUT/<preset>, then the two side by side (OUT/sensors.md)."""
    import dataclasses
    import json

    from gdn_data.sensor_views import default_out, refusal_summary
    from gdn_sim.sensor import SENSORS
    from gdn_train.evaluate import run_evaluation, sensor_comparison, write_report

    if sensor not in SENSORS or sensor == "ideal":
        raise typer.BadParameter(
            f"one of {', '.join(n for n in SENSORS if n != 'ideal')}, got {sensor}",
            param_hint="--sensor",
        )
    reports = {}
    for name in ("ideal", sensor):
        copy = default_out(Path(cfg.data), name)
        if not (copy / "manifest.json").exists():
            raise typer.BadParameter(
                f"{copy} does not exist: gdn data sensor-views --data {cfg.data} --sensor {name}",
                param_hint="--sensor",
            )
        report = run_evaluation(dataclasses.replace(cfg, data=str(copy)), rows_dir=out / "rows")
        report["sensor_views"] = refusal_summary(copy)
        write_report(report, out / name)
        reports[name] = report
    text = sensor_comparison(reports)
    (out / "sensors.md").write_text(text)
    if json_path is not None:
        json_path.write_text(json.dumps(reports, indent=1))
    typer.echo(text)
    typer.echo(f"reports in {out}/ideal and {out}/{sensor}, side by side in {out}/sensors.md")


def train_evaluator(
    data: list[Path] = typer.Option(
        [Path("artifacts/data/evaluator")],
        help="Evaluator data folders (gdn data evaluator; repeat the option for several): their"
        " training objects train, each dataset's test split is a held-out set.",
    ),
    model: Path = typer.Option(DEFAULT_MODEL, help="The generator the data was sampled with."),
    out: Path = typer.Option(Path("artifacts/evaluator"), help="Report, graph and weights here."),
    designs: str = typer.Option("latent,crop,both", help="Designs to train and measure."),
    chosen: str = typer.Option("crop", help="The design exported to <out>/evaluator.onnx."),
    epochs: int = typer.Option(12, min=1),
    hidden: int = typer.Option(128, min=8, help="Width of the evaluator's hidden layers."),
    install: bool = typer.Option(
        False, help="Copy the exported evaluator into the model folder (the service ranks with it)."
    ),
) -> None:
    """Train the learned grasp evaluator's designs, calibrate, measure on held-out views."""
    import shutil

    from gdn_core.model_metadata import EVALUATOR_FILE
    from gdn_train.evaluator import DESIGNS, EvaluatorConfig
    from gdn_train.evaluator_run import report_markdown, train_evaluators

    chosen_designs = tuple(d.strip() for d in designs.split(",") if d.strip())
    unknown = [d for d in (*chosen_designs, chosen) if d not in DESIGNS]
    if unknown:
        raise typer.BadParameter(f"designs are {DESIGNS}, got {unknown}", param_hint="--designs")
    if chosen not in chosen_designs:
        raise typer.BadParameter(f"{chosen!r} is not among --designs", param_hint="--chosen")
    try:
        report = train_evaluators(
            data, model, out, chosen_designs, chosen, EvaluatorConfig(epochs=epochs, hidden=hidden)
        )
    except ValueError as bad:
        raise typer.BadParameter(str(bad), param_hint="--data") from None
    typer.echo(report_markdown(report))
    if install:
        shutil.copy2(out / EVALUATOR_FILE, model / EVALUATOR_FILE)
        typer.echo(f"installed {out / EVALUATOR_FILE} into {model}")
    typer.echo(f"report in {out / 'evaluator_report.json'} ({report['total_s']:.0f} s)")
