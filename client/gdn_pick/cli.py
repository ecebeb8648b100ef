"""`gdn pick`: the product's main job, end to end (`--clutter`: clear a cluttered table)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import typer


def pick(
    url: str | None = typer.Option(None, help="A running service; default: start one locally."),
    model: Path | None = typer.Option(None, help="Model folder for the local service."),
    categories: str = typer.Option(
        "cat10", help="Comma-separated categories, or cat10 for the ten CAT10 ones."
    ),
    poses: int = typer.Option(5, min=1, help="Trials (random stable poses) per category."),
    tries: int = typer.Option(
        3,
        min=1,
        help="Closed loop: after a failed execution re-observe, ask again, retry (with "
        "--clutter: tries per object).",
    ),
    seed: int = typer.Option(0),
    num_grasps: int | None = typer.Option(
        None,
        min=1,
        help="Grasps the service samples per request; default 100 from a model that knows the"
        " table (its metadata says), else 1000 (a floating-object model's mostly reach into it).",
    ),
    sampler: str = typer.Option("ddim", help="ddim or ddpm."),
    guidance: bool = typer.Option(True, help="Collision-cost guidance."),
    table_guidance: bool = typer.Option(
        True, help="The table's cost in the guidance (off: the table is only filtered)."
    ),
    cleaning: bool = typer.Option(
        True,
        help="The service's default cleaning of each cloud (off: the request turns its table "
        "band and detached-part stages off, the cloud as the camera and segmenter gave it).",
    ),
    gui: bool = typer.Option(False, help="Open PyBullet's window."),
    out: Path | None = typer.Option(
        None,
        help="PNGs (one per trial) and the GIF; default artifacts/pick (with --clutter "
        "artifacts/pick_clutter, a PNG per executed try).",
    ),
    json_path: Path | None = typer.Option(None, "--json", help="Every trial and success_rate."),
    camera_roll: float = typer.Option(
        0.0, help="Degrees: the scene camera turned about its optical axis (on its side: 90)."
    ),
    input_form: str = typer.Option(
        "points",
        "--input",
        help="What each request sends: points (the object's back-projected cloud), depth (the "
        "rendered depth image, its intrinsics and the object's mask) or target (the whole "
        "depth image and a pixel of the object, no mask: the service segments it).",
    ),
    sensor: str = typer.Option(
        "ideal",
        help="The camera and segmenter the scene is seen through (gdn_sim.sensor): ideal "
        "(perfect depth and mask), d435 (a RealSense D435 and a good segmenter) or harsh; "
        "comma-separated (ideal,d435): the same trials through each, side by side.",
    ),
    compare_floating: bool = typer.Option(
        False,
        "--compare-floating",
        help="Also run the dataset's floating-hand test on every returned grasp and execute "
        "each one it holds: how many of those the executor fails, and why (slow).",
    ),
    clutter: bool = typer.Option(
        False,
        "--clutter",
        help="Clear cluttered tables instead: --objects-min … --objects-max test objects near "
        "each other, a target chosen each round (the most exposed), its mask sent with the "
        "rest as the scene, picked (lifted and held) until the table is clear or after 2 × N "
        "executions.",
    ),
    scenes: int = typer.Option(5, min=1, help="With --clutter: scenes (seeds seed …)."),
    objects_min: int = typer.Option(3, min=1, help="With --clutter: fewest objects a scene."),
    objects_max: int = typer.Option(6, min=1, help="With --clutter: most objects a scene."),
    table: str = typer.Option(
        "known",
        help="With --clutter: the table at its known height, or estimate (the service fits "
        "the plane to the scene).",
    ),
) -> None:
    """Pick test objects off a table with a simulated Panda, grasps from the service."""
    from gdn_pick.pick import INPUTS
    from gdn_pick.report import print_sensor_comparison
    from gdn_sim.sensor import SENSORS

    if input_form not in INPUTS:
        raise typer.BadParameter(f"--input must be one of {', '.join(INPUTS)}, got {input_form}")
    sensors = [name.strip() for name in sensor.split(",") if name.strip()]
    if not sensors or any(n not in SENSORS for n in sensors) or len(set(sensors)) < len(sensors):
        raise typer.BadParameter(
            f"--sensor must be distinct names of {', '.join(SENSORS)}, got {sensor}"
        )
    chosen = [c.strip() for c in categories.split(",") if c.strip()]
    if clutter:
        from gdn_pick.clutter import TABLES

        if table not in TABLES:
            raise typer.BadParameter(f"--table must be one of {', '.join(TABLES)}, got {table}")
        if compare_floating:
            raise typer.BadParameter("--compare-floating is not available with --clutter")
        if input_form == "target":
            raise typer.BadParameter("--input target is not available with --clutter")
        if objects_min > objects_max:
            raise typer.BadParameter("--objects-min must not exceed --objects-max")
    settings = dict(
        categories=chosen, poses=poses, tries=tries, seed=seed, num_grasps=num_grasps,
        sampler=sampler, guidance=guidance, table_guidance=table_guidance, cleaning=cleaning,
        gui=gui, camera_roll_deg=camera_roll, input=input_form, compare_floating=compare_floating,
        clutter=clutter, scenes=scenes, objects_min=objects_min, objects_max=objects_max,
        table=table,
    )  # fmt: skip
    reports = {}
    for name in sensors:
        where = out if len(sensors) == 1 or out is None else out / name
        reports[name] = _pick_through(name, where, url, model, settings)
    if len(sensors) > 1:
        print_sensor_comparison(reports, clutter)
    if json_path is not None:
        saved = reports[sensors[0]] if len(sensors) == 1 else {"sensors": reports}
        json_path.write_text(json.dumps(saved, indent=1))


def _pick_through(
    sensor: str, out: Path | None, url: str | None, model: Path | None, s: dict
) -> dict:
    """One `gdn pick` run (single objects, or with s["clutter"] cluttered tables) through the
    sensor preset `sensor`; prints its report and returns it."""
    from gdn_pick.pick import CAT10, PickConfig, run_picks
    from gdn_pick.report import print_report

    chosen_categories = CAT10 if s["categories"] == ["cat10"] else tuple(s["categories"])
    common = dict(
        categories=chosen_categories, tries=s["tries"], seed=s["seed"],
        num_grasps=s["num_grasps"], sampler=s["sampler"], guidance=s["guidance"],
        table_guidance=s["table_guidance"], cleaning=s["cleaning"], gui=s["gui"],
        camera_roll_deg=s["camera_roll_deg"], input=s["input"], sensor=sensor,
    )  # fmt: skip
    if s["clutter"]:
        from gdn_pick.clutter import ClutterConfig, run_clutter
        from gdn_pick.report import print_clutter_report

        out = out if out is not None else Path("artifacts/pick_clutter")
        clutter_cfg = ClutterConfig(
            **common, scenes=s["scenes"], objects_min=s["objects_min"],
            objects_max=s["objects_max"], table=s["table"], out=str(out),
        )  # fmt: skip
        report = _serve(url, model, lambda u: run_clutter(clutter_cfg, u))
        print_clutter_report(report, str(out))
        return report
    out = out if out is not None else Path("artifacts/pick")
    cfg = PickConfig(
        **common, poses=s["poses"], out=str(out), compare_floating=s["compare_floating"]
    )
    report = _serve(url, model, lambda u: run_picks(cfg, u))
    print_report(report, str(out))
    return report


def _serve(url: str | None, model: Path | None, run: Callable[[str], dict]) -> dict:
    """run(url) against the service at url or, without one, a local one serving `model`."""
    if url is not None:
        return run(url)
    from gdn_pick.pick import local_service
    from gdn_service.settings import ServiceSettings

    folder = model if model is not None else ServiceSettings().model_dir
    if not (Path(folder) / "encoder.onnx").is_file():
        raise typer.BadParameter(
            f"no exported model in {folder}: train and export one (MODEL.md), or pass --url"
        )
    with local_service(model) as local_url:
        return run(local_url)
