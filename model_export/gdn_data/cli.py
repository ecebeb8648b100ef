"""`gdn data …`: generate, summarise and look at the grasp dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

app = typer.Typer(help="The grasp dataset: generate, stats, show.", no_args_is_help=True)

# `--backend` of the commands that run per-object jobs (`gdn_data.jobs`)
BACKEND_HELP = (
    "local (worker processes) | ray (Ray tasks: the cluster RAY_ADDRESS names, else a"
    " local Ray; the `ray` extra). The same shards either way."
)


def _backend_option() -> Any:
    return typer.Option("local", help=BACKEND_HELP)


def _check_backend(backend: str) -> None:
    from gdn_data.jobs import BACKENDS

    if backend not in BACKENDS:
        raise typer.BadParameter(f"one of {BACKENDS}, got {backend!r}", param_hint="--backend")


def _root(out: Path | None, preset: str) -> Path:
    from gdn_data.config import DEFAULT_ROOT

    return out if out is not None else DEFAULT_ROOT / preset


@app.command()
def generate(
    small: bool = typer.Option(
        False, "--small", help="CI preset: 22 objects, 80 candidates each, ~2 min on 2 cores."
    ),
    preset: str = typer.Option(
        "default",
        help="default (600 objects) | small (as --small) | val (36 objects outside the default"
        " dataset, for tuning sampler settings) | extra (800 more training objects, outside both:"
        " train.extra_data) | table (the default objects resting on a table, robot cameras;"
        " with --small: table-small) | table-val (the val objects on a table: tuning on table"
        " scenes) | novel-table (72 objects of six new shape families on a"
        " table, its test split the held-out validation set; with --small: novel-table-small) |"
        " novel-table-extra (72 more of them, none shared).",
    ),
    out: Path | None = typer.Option(None, help="Dataset folder (default artifacts/data/<preset>)."),
    workers: int = typer.Option(0, help="Worker processes (0: one per core)."),
    backend: str = _backend_option(),
    max_objects: int | None = typer.Option(
        None,
        min=1,
        help="Generate only the first N objects: the test split first, every category in"
        " proportion (a later run with a larger N goes on).",
    ),
) -> None:
    """Generate the dataset, or resume an interrupted run (finished objects are skipped)."""
    import time

    from gdn_data.config import PRESETS
    from gdn_data.generate import generate_dataset
    from gdn_data.stats import dataset_stats, format_stats

    if preset not in PRESETS:
        raise typer.BadParameter(f"one of {sorted(PRESETS)}, got {preset!r}", param_hint="--preset")
    smaller = {"default": "small", "table": "table-small", "novel-table": "novel-table-small"}
    if small and preset not in smaller:
        raise typer.BadParameter(
            "--small is --preset small (or with --preset table, table-small; with --preset"
            " novel-table, novel-table-small)",
            param_hint="--small",
        )
    if small:
        preset = smaller[preset]
    root = _root(out, preset)
    t0 = time.perf_counter()
    _check_backend(backend)
    generate_dataset(PRESETS[preset], root, workers or None, max_objects, backend)
    typer.echo(f"dataset in {root} ({time.perf_counter() - t0:.0f} s this run)")
    typer.echo(format_stats(dataset_stats(root)))


@app.command()
def stats(
    out: Path | None = typer.Option(None, help="Dataset folder."),
    small: bool = typer.Option(False, "--small", help="The --small preset's folder."),
) -> None:
    """Objects per category, candidates, success rates, timings."""
    from gdn_data.stats import dataset_stats, format_stats

    typer.echo(format_stats(dataset_stats(_root(out, "small" if small else "default"))))


@app.command()
def agreement(
    out: Path | None = typer.Option(None, help="Dataset folder."),
    small: bool = typer.Option(False, "--small", help="The --small preset's folder."),
    num_grasps: int = typer.Option(1000, help="Stored candidates relabelled."),
    seed: int = typer.Option(1, help="Seed of the rerun (the stored labels used others)."),
    perturb_mm: float = typer.Option(0.0, help="Random translation of each pose, at most (mm)."),
    perturb_deg: float = typer.Option(0.0, help="Random rotation of each pose, at most (deg)."),
) -> None:
    """Re-simulation agreement: relabel stored candidates with another seed (and perturbation)."""
    import json

    from gdn_data.stats import relabel_agreement

    root = _root(out, "small" if small else "default")
    typer.echo(json.dumps(relabel_agreement(root, num_grasps, seed, perturb_mm, perturb_deg)))


@app.command()
def show(
    object_id: str = typer.Argument(..., help="e.g. mug_003 or random_042"),
    out: Path | None = typer.Option(None, help="Dataset folder."),
    small: bool = typer.Option(False, "--small", help="The --small preset's folder."),
    png: Path | None = typer.Option(None, help="Output PNG (default <dataset>/show/<id>.png)."),
    num_grasps: int = typer.Option(20, help="Grasps of each outcome drawn."),
    rest: int | None = typer.Option(
        None, help="A table-scene dataset: the resting pose to show (default 1; 0: floating)."
    ),
    sensor: str | None = typer.Option(
        None,
        help="Comma-separated sensor presets (ideal, d435, harsh): instead, one view of the "
        "object on the table as each camera and segmenter returns it (no dataset needed).",
    ),
    seed: int = typer.Option(0, help="With --sensor: the rest, the camera and the noise."),
) -> None:
    """PNG of the mesh with successful (green) and failed (red) grasps, beside one partial view
    (--sensor: the view through each sensor preset)."""
    from gdn_data.plots import plot_object_grasps, plot_sensor_views

    root = _root(out, "small" if small else "default")
    suffix = "" if sensor is None else "_sensor"
    png = png or root / "show" / f"{object_id}{suffix}.png"
    try:
        if sensor is not None:
            names = [n.strip() for n in sensor.split(",") if n.strip()]
            plot_sensor_views(object_id, png, names, seed=seed)
        else:
            plot_object_grasps(root, object_id, png, num_grasps=num_grasps, rest=rest)
    except ValueError as bad:
        raise typer.BadParameter(str(bad)) from None
    typer.echo(f"wrote {png}")


@app.command("sensor-views")
def sensor_views(
    data: Path = typer.Option(Path("artifacts/data/table"), help="A table-scene dataset."),
    sensor: str = typer.Option(
        "d435", help="The camera and segmenter (gdn_sim.sensor presets: ideal, d435, harsh)."
    ),
    out: Path | None = typer.Option(None, help="Output folder (default DATA/sensors/SENSOR)."),
    split: str = typer.Option("all", help="train | test | all: the dataset objects observed."),
    copies: int = typer.Option(1, min=1, help="Observations of each view (each its own noise)."),
    seed: int = typer.Option(0, help="The noise's seed."),
    workers: int = typer.Option(0, help="Worker processes (0: one per core)."),
    backend: str = _backend_option(),
) -> None:
    """A dataset's views seen again through a real camera and segmenter, then the service's
    cleaning (gdn_data.sensor_views): a dataset folder gdn train / eval / rank-check take."""
    import json
    import time

    from gdn_data.sensor_views import SensorViewsConfig, generate_sensor_views, refusal_summary

    _check_backend(backend)
    try:
        cfg = SensorViewsConfig(data=str(data), sensor=sensor, seed=seed, copies=copies)
    except ValueError as bad:
        raise typer.BadParameter(str(bad), param_hint="--sensor") from None
    t0 = time.perf_counter()
    try:
        where = generate_sensor_views(cfg, out, split, workers or None, backend=backend)
    except ValueError as bad:
        raise typer.BadParameter(str(bad), param_hint="--out") from None
    typer.echo(f"{sensor} views in {where} ({time.perf_counter() - t0:.0f} s this run)")
    typer.echo(json.dumps(refusal_summary(where), indent=1))


@app.command()
def evaluator(
    data: Path = typer.Option(Path("artifacts/data/table"), help="A table-scene dataset."),
    model: Path = typer.Option(Path("models/gdn-default"), help="The generator whose samples."),
    out: Path = typer.Option(Path("artifacts/data/evaluator"), help="Output folder."),
    split: str = typer.Option("all", help="train | test | all: the dataset objects used."),
    workers: int = typer.Option(0, help="Worker processes (0: one per core)."),
    backend: str = _backend_option(),
    max_objects: int | None = typer.Option(None, min=1, help="Only the first N objects."),
    guided: int = typer.Option(48, help="Service-sampler grasps per view."),
    diverse: int = typer.Option(16, help="Unguided temperature-1 grasps per view."),
    stored: int = typer.Option(32, help="Stored candidates per view (balanced)."),
    perturbed: int = typer.Option(16, help="Perturbed stored successes per view."),
    sensor: str | None = typer.Option(
        None,
        help="A sensor preset: the data of the dataset's sensor copy (DATA/sensors/PRESET, gdn"
        " data sensor-views) into OUT/sensors/PRESET, where gdn rank-check --sensor finds it.",
    ),
) -> None:
    """The learned evaluator's data: the generator's own grasps labelled by physics (resumable)."""
    import json
    import time

    from gdn_data.evaluator_data import (
        EvaluatorDataConfig,
        generate_evaluator_data,
        label_balance,
        load_evaluator_data,
    )

    if split not in ("train", "test", "all"):
        raise typer.BadParameter(f"train, test or all, got {split!r}", param_hint="--split")
    _check_backend(backend)
    if sensor is not None:
        from gdn_data.sensor_views import default_out

        data, out = default_out(data, sensor), default_out(out, sensor)
        if not (data / "manifest.json").exists():
            raise typer.BadParameter(
                f"{data} does not exist: gdn data sensor-views --sensor {sensor}",
                param_hint="--sensor",
            )
    cfg = EvaluatorDataConfig(
        data=str(data),
        model=str(model),
        guided=guided,
        diverse=diverse,
        stored=stored,
        perturbed=perturbed,
    )
    t0 = time.perf_counter()
    try:
        generate_evaluator_data(cfg, out, split, workers or None, max_objects, backend=backend)
    except ValueError as bad:
        raise typer.BadParameter(str(bad), param_hint="--out") from None
    typer.echo(f"evaluator data in {out} ({time.perf_counter() - t0:.0f} s this run)")
    typer.echo(json.dumps(label_balance(load_evaluator_data(out)), indent=1))
