"""`gdn bench` and `gdn rank-check`: measuring what ships, on the command line."""

from __future__ import annotations

import json
from pathlib import Path

import typer

DEFAULT_MODEL = Path("models/gdn-default")


def rank_check(
    model: Path = typer.Option(DEFAULT_MODEL, help="The GDN model folder."),
    data: Path = typer.Option(Path("artifacts/data/default"), help="Dataset folder."),
    objects: int = typer.Option(120, min=1, help="Random training-split objects."),
    views: int = typer.Option(2, min=1, help="Random stored views per object."),
    grasps: int = typer.Option(100, min=1, help="Grasps sampled per view."),
    seed: int = typer.Option(0),
    json_path: Path | None = typer.Option(None, "--json", help="Also write the rows here."),
    sensor: str | None = typer.Option(
        None,
        help="With --evaluator-data: also each folder's sensor copy's data (FOLDER/sensors/"
        "PRESET: gdn data evaluator --sensor PRESET), each a held-out set of its own.",
    ),
    evaluator_data: list[Path] = typer.Option(
        [],
        help="Instead: the model's learned evaluator against the heuristic on these evaluator"
        " data folders' test-split views (gdn data evaluator; repeat for several).",
    ),
    refine: str = typer.Option(
        "",
        help="Instead: refinement (a request's refine_steps) on held-out table scenes, these"
        " step counts (e.g. 1,3) against none: top-1 / top-10 physics success, the evaluator's"
        " predictions, the time it adds (MODEL.md, 'Refinement').",
    ),
    refine_data: list[Path] = typer.Option(
        [],
        help="With --refine: table-scene datasets whose test split is held out (repeat; default"
        " the table preset's and the novel-family presets').",
    ),
    refine_objects: int = typer.Option(
        30, min=1, help="With --refine: random test-split objects per dataset."
    ),
    refine_max_translation: float = typer.Option(
        0.005, min=1e-4, help="With --refine: the trust region's move of one step (m)."
    ),
    refine_max_rotation_deg: float = typer.Option(
        3.0, min=0.01, help="With --refine: the trust region's turn of one step (degrees)."
    ),
) -> None:
    """Top-1 / top-10 success of the service's ranking, and of the score without each factor.

    Or (--evaluator-data) the learned evaluator's, or (--refine) what refinement does to it."""
    if refine:
        import shlex
        import sys

        from gdn_eval.refine_check import (
            DEFAULT_SETS,
            RefineCheckConfig,
            latency_markdown,
            paired_markdown,
            run_refine_check,
        )
        from gdn_eval.refine_check import markdown as refine_markdown

        try:
            steps = tuple(sorted({0, *(int(x) for x in refine.split(",") if x.strip())}))
            cfg = RefineCheckConfig(
                model=str(model),
                data=tuple(str(d) for d in refine_data) or DEFAULT_SETS,
                objects=refine_objects,
                views=views,
                grasps=grasps,
                steps=steps,
                seed=seed,
                max_translation=refine_max_translation,
                max_rotation_deg=refine_max_rotation_deg,
            )
        except ValueError as bad:
            raise typer.BadParameter(str(bad), param_hint="--refine") from None
        report = run_refine_check(cfg)
        report = {"command": "gdn " + " ".join(shlex.quote(a) for a in sys.argv[1:]), **report}
        if json_path is not None:
            json_path.parent.mkdir(parents=True, exist_ok=True)
            json_path.write_text(json.dumps(report, indent=1))
        typer.echo(refine_markdown(report["rows"]))
        typer.echo(paired_markdown(report["rows"]))
        if report["latency"] is not None:
            typer.echo(latency_markdown(report["latency"]))
        typer.echo(f"{len(report['views'])} views in {report['wall_s']:.0f} s")
        return

    from gdn_eval.ranking_check import RankCheckConfig, ablation, labelled_views, markdown

    if evaluator_data:
        from gdn_eval.ranking_check import shipped_evaluator_check
        from gdn_train.evaluator_run import report_markdown

        folders = list(evaluator_data)
        if sensor is not None:
            from gdn_data.sensor_views import default_out

            copies = [default_out(f, sensor) for f in evaluator_data]
            missing = [c for c in copies if not (c / "config.json").exists()]
            if missing:
                raise typer.BadParameter(
                    f"{missing[0]} does not exist: gdn data evaluator --sensor {sensor} --out"
                    f" {evaluator_data[copies.index(missing[0])]}",
                    param_hint="--sensor",
                )
            folders += copies
        try:
            report = shipped_evaluator_check(str(model), [str(f) for f in folders])
        except ValueError as bad:
            raise typer.BadParameter(str(bad), param_hint="--evaluator-data") from None
        if json_path is not None:
            json_path.write_text(json.dumps(report, indent=1))
        typer.echo(report_markdown({**report, "calibration": []}).split("\n\n")[0])
        for row in report["calibration"]:
            typer.echo(f"ECE of the evaluator on {row['held_out']}: {row['ece']:.3f}")
        return

    cfg = RankCheckConfig(str(model), str(data), "train", objects, views, grasps, seed)
    rows = ablation(labelled_views(cfg), seed)
    if json_path is not None:
        json_path.write_text(json.dumps({"config": cfg.__dict__, "rows": rows}, indent=1))
    typer.echo(markdown(rows))


def bench(
    model: Path = typer.Option(DEFAULT_MODEL, help="The GDN model folder (with torch_state.pt)."),
    requests: int = typer.Option(200, min=10, help="Requests for the main latency figures."),
    quick: bool = typer.Option(False, help="Small counts (a smoke run, not figures)."),
    json_path: Path | None = typer.Option(None, "--json", help="Write every figure here."),
    markdown: str = typer.Option(
        "BENCHMARKS.md", help="Write the BENCHMARKS.md table here ('' to skip)."
    ),
    providers: str = typer.Option(
        "cpu",
        help="The service's onnxruntime providers (GDN_PROVIDERS): cpu, or cuda (needs "
        "onnxruntime-gpu, the [gpu] extra, and a CUDA device; untested here: no GPU was lent).",
    ),
    baseline: Path | None = typer.Option(
        None,
        exists=True,
        dir_okay=False,
        help="An earlier run's --json: its figures are printed (and written) beside this run's,"
        " before → after.",
    ),
) -> None:
    """Latency, throughput, memory and start-up of the service over HTTP vs torch eager."""
    from gdn_eval.bench import benchmarks_markdown, run_bench, write_outputs
    from gdn_inference.runtime import check_providers

    try:
        check_providers(providers)  # before the servers start: their error is in their logs
    except (ValueError, RuntimeError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--providers") from exc
    before = None
    if baseline is not None:  # read before the run: a bad file fails in a second, not minutes
        try:
            before = json.loads(baseline.read_text())
            _ = before["ddim10_guided"]["p50"], before["date"], before["machine"]
        except (ValueError, KeyError, TypeError) as exc:
            raise typer.BadParameter(
                f"{baseline} is not a `gdn bench --json` result ({exc!r})", param_hint="--baseline"
            ) from exc
    result = run_bench(model, requests, quick, providers.strip().lower())
    # a str, not a Path: Path("") is "." (the folder), so '' could not mean "skip"
    write_outputs(result, json_path, Path(markdown) if markdown else None, before)
    typer.echo(benchmarks_markdown(result, before))
