"""The report of `gdn pick`: the trials summed up (success rate, attempts, failures by cause) and
printed as a table.

A trial is up to `tries` tries (closed loop, `gdn_pick.pick.run_trial`). A try's `outcome` is
its pick's (`PickReport.pick_outcome`): the executed grasp's outcome, or when no grasp in the list
was feasible the commoner planning failure (no_ik, arm_collision), or `no_grasp` when the service
returned no grasp at all; the trial's is its last try's. `attempts` counts the grasps the robot
looked at down the ranked lists: the skipped ones and the ones it executed.

`gdn pick --clutter` (`gdn_pick.clutter`) has its own summary and table: per scene, per object
(picked, lifted along with a picked one, lost off the table, or left) and per try (its cause,
`CLUTTER_CAUSES`); the clearance rate (objects cleared / objects) and success per execution.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gdn_pick.floating_check import summarise_floating
from gdn_pick.outcomes import SKIPPED, Outcome

NO_GRASP = "no_grasp"  # the service returned no grasp (all filtered out, e.g. by the table)
# Every way a pick can fail, in the order of the pipeline: service, planning, execution.
FAILURE_CAUSES = (
    NO_GRASP,
    *(o.value for o in SKIPPED),
    *(o.value for o in Outcome if o not in SKIPPED and o is not Outcome.SUCCESS),
)


def summarise(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Report fields of the trials (each as `gdn_pick.pick.run_trial` returns it): success
    rate, outcome counts, failures by cause (every cause, zeros included), grasps skipped by
    reason, mean attempts and latency, and the floating-hand comparison when trials carry one."""
    outcomes: dict[str, int] = {}
    for t in trials:
        outcomes[t["outcome"]] = outcomes.get(t["outcome"], 0) + 1
    skipped = {reason.value: sum(t["skipped"][reason.value] for t in trials) for reason in SKIPPED}
    max_tries = max((len(t["tries"]) for t in trials), default=0)
    # failures by cause of each try k: the tries that got that far and failed
    failures_by_try = [
        {
            cause: sum(len(t["tries"]) > k and t["tries"][k]["outcome"] == cause for t in trials)
            for cause in FAILURE_CAUSES
        }
        for k in range(max_tries)
    ]
    summary: dict[str, Any] = {
        "success_rate": float(np.mean([t["success"] for t in trials])) if trials else 0.0,
        "first_try_success_rate": (
            float(np.mean([t["first_try_success"] for t in trials])) if trials else 0.0
        ),
        "mean_tries": float(np.mean([len(t["tries"]) for t in trials])) if trials else 0.0,
        "grasps_requested": sum(t["grasps_requested"] for t in trials),
        "outcomes": outcomes,
        "failures": {cause: outcomes.get(cause, 0) for cause in FAILURE_CAUSES},
        "failures_by_try": failures_by_try,
        "skipped_grasps": skipped,
        "mean_attempts": float(np.mean([t["attempts"] for t in trials])) if trials else 0.0,
        "mean_latency_ms": float(np.mean([t["latency_ms"] for t in trials])) if trials else 0.0,
    }
    checks = [t["floating_check"] for t in trials if t.get("floating_check") is not None]
    if checks:
        summary["floating_check"] = summarise_floating(checks)
    return summary


def print_report(report: dict[str, Any], out: str) -> None:
    """Print the trials as a table, then the success rate, failures by cause, mean attempts
    and (when run) the floating-hand comparison."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"gdn pick: {len(report['trials'])} trials")
    columns = (
        "object",
        "pose",
        "tries",
        "attempts",
        "skipped no_ik/coll.",
        "outcome",
        "latency ms",
    )
    for col in columns:
        table.add_column(col)
    for t in report["trials"]:
        mark = "[green]success[/green]" if t["success"] else f"[red]{t['outcome']}[/red]"
        skipped = t["skipped"]
        table.add_row(
            t["object_id"], str(t["pose_seed"]),
            " → ".join(x["outcome"] for x in t["tries"]), str(t["attempts"]),
            f"{skipped[Outcome.NO_IK.value]}/{skipped[Outcome.ARM_COLLISION.value]}", mark,
            f"{t['latency_ms']:.0f}",
        )  # fmt: skip
    console = Console()
    console.print(table)
    failures = "  ".join(f"{cause} {n}" for cause, n in report["failures"].items())
    tries = len(report["failures_by_try"])
    console.print(
        f"success rate {report['success_rate']:.1%} within {tries} tries, "
        f"{report['first_try_success_rate']:.1%} on the first"
        f"  mean tries {report['mean_tries']:.2f}"
        f"  mean attempts {report['mean_attempts']:.2f}  grasps requested "
        f"{report['grasps_requested']}  mean latency {report['mean_latency_ms']:.0f} ms"
        f"  PNGs in {out}"
    )
    console.print(f"failures by cause (last try): {failures}")
    for k, by_cause in enumerate(report["failures_by_try"], 1):
        row = "  ".join(f"{cause} {n}" for cause, n in by_cause.items() if n)
        console.print(f"  try {k} failed: {row or 'none'}")
    floating = report.get("floating_check")
    if floating is not None:
        causes = "  ".join(f"{c} {n}" for c, n in floating["executor_failures_by_cause"].items())
        console.print(
            f"floating hand: {floating['floating_success']} of {floating['grasps']} grasps hold;"
            f" the executor failed {floating['executor_failed']}"
            f" ({floating['executor_failure_rate']:.1%}): {causes or 'none'}"
        )


# -- gdn pick --clutter --------------------------------------------------------------------------

WRONG_OBJECT = "wrong_object"  # the fingers closed on another object than the target
# Every way a clutter try can fail, in the order of the pipeline (no not_in_box: it does not
# place), then success.
CLUTTER_CAUSES = (
    NO_GRASP,
    *(o.value for o in SKIPPED),
    Outcome.MISSED.value,
    WRONG_OBJECT,
    Outcome.SLIPPED.value,
)
OBJECT_STATUSES = ("picked", "lifted_along", "lost", "left")


def summarise_clutter(scenes: list[dict[str, Any]]) -> dict[str, Any]:
    """Report fields of the clutter scenes (each as `gdn_pick.clutter.run_scene` returns it):
    the clearance rate (objects cleared, picked or lifted along with a picked one, over objects),
    success per execution and per try, objects by status, failures by cause over the tries
    (every cause, zeros included), tries that disturbed a neighbour, stops by reason."""
    objects = [o for s in scenes for o in s["objects"]]
    tries = [t for s in scenes for t in s["tries"]]
    executions = sum(s["executions"] for s in scenes)
    successes = sum(t["success"] for t in tries)
    cleared = sum(s["cleared"] for s in scenes)
    stops: dict[str, int] = {}
    for s in scenes:
        stops[s["stop"]] = stops.get(s["stop"], 0) + 1
    return {
        "n_scenes": len(scenes),
        "n_objects": len(objects),
        "cleared": cleared,
        "clearance_rate": cleared / len(objects) if objects else 0.0,
        "scenes_cleared": sum(s["cleared"] == s["n_objects"] for s in scenes),
        "executions": executions,
        "successes": successes,
        "success_per_execution": successes / executions if executions else 0.0,
        "tries": len(tries),
        "success_per_try": successes / len(tries) if tries else 0.0,
        "first_try_pick_rate": (
            sum(o["picked_on_try"] == 1 for o in objects) / len(objects) if objects else 0.0
        ),
        "objects_by_status": {k: sum(o["status"] == k for o in objects) for k in OBJECT_STATUSES},
        "failures": {c: sum(t["outcome"] == c for t in tries) for c in CLUTTER_CAUSES},
        "tries_disturbing": sum(bool(t["disturbed"]) for t in tries),
        "skipped_grasps": {r.value: sum(t["skipped"][r.value] for t in tries) for r in SKIPPED},
        "stops": stops,
        "mean_latency_ms": float(np.mean([t["latency_ms"] for t in tries])) if tries else 0.0,
    }


def print_clutter_report(report: dict[str, Any], out: str) -> None:
    """Print the objects of every clutter scene as a table (its tries' outcomes in order), then
    the clearance rate, success per execution and failures by cause."""
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"gdn pick --clutter: {report['n_scenes']} scenes, {report['n_objects']} objects"
    )
    for col in ("scene", "object", "tries", "status", "disturbed others"):
        table.add_column(col)
    for s in report["scenes"]:
        disturbed: dict[str, int] = {}
        for t in s["tries"]:
            disturbed[t["object_id"]] = disturbed.get(t["object_id"], 0) + len(t["disturbed"])
        for o in s["objects"]:
            status = o["status"]
            colour = "green" if status in ("picked", "lifted_along") else "red"
            table.add_row(
                str(s["seed"]), o["object_id"], " → ".join(o["outcomes"]) or "-",
                f"[{colour}]{status}[/{colour}]", str(disturbed.get(o["object_id"], 0)),
            )  # fmt: skip
        table.add_section()
    console = Console()
    console.print(table)
    statuses = "  ".join(f"{k} {n}" for k, n in report["objects_by_status"].items())
    console.print(
        f"clearance rate {report['clearance_rate']:.1%} ({report['cleared']} of "
        f"{report['n_objects']} objects; {report['scenes_cleared']} of {report['n_scenes']} "
        "scenes cleared)"
    )
    console.print(
        f"success per execution {report['success_per_execution']:.1%} ({report['successes']} "
        f"of {report['executions']}), per try {report['success_per_try']:.1%} "
        f"({report['tries']} tries)"
    )
    console.print(
        f"first-try picks {report['first_try_pick_rate']:.1%}  mean latency "
        f"{report['mean_latency_ms']:.0f} ms  PNGs in {out}"
    )
    console.print(f"objects: {statuses}")
    failures = "  ".join(f"{cause} {n}" for cause, n in report["failures"].items())
    console.print(f"failures by cause (every try): {failures}")
    stops = "  ".join(f"{k} {n}" for k, n in report["stops"].items())
    console.print(
        f"tries that disturbed a neighbour {report['tries_disturbing']}  scenes stopped: {stops}"
    )


def sensor_rows(reports: dict[str, dict[str, Any]], clutter: bool = False) -> list[dict[str, Any]]:
    """One row per sensor preset of `gdn pick --sensor a,b` (the same trials through each):
    single objects' success within the tries, on the first, and the worst category's
    successes / trials; or (clutter) clearance, success per execution and scenes cleared."""
    rows = []
    for name, r in reports.items():
        if clutter:
            rows.append(
                {
                    "sensor": name,
                    "clearance": r["clearance_rate"],
                    "per_execution": r["success_per_execution"],
                    "scenes_cleared": f"{r['scenes_cleared']} / {r['n_scenes']}",
                }
            )
            continue
        per: dict[str, list[bool]] = {}
        for t in r["trials"]:
            per.setdefault(t["category"], []).append(bool(t["success"]))
        worst = min(per.items(), key=lambda kv: sum(kv[1]) / len(kv[1]))
        rows.append(
            {
                "sensor": name,
                "within": r["success_rate"],
                "first": r["first_try_success_rate"],
                "worst": f"{worst[0]} {sum(worst[1])} / {len(worst[1])}",
                "latency": r["mean_latency_ms"],
            }
        )
    return rows


def print_sensor_comparison(reports: dict[str, dict[str, Any]], clutter: bool = False) -> None:
    """The presets' rows (`sensor_rows`) side by side."""
    from rich.console import Console
    from rich.table import Table

    rows = sensor_rows(reports, clutter)
    if clutter:
        columns = ("sensor", "clearance", "success per execution", "scenes cleared")
        cells = [
            (r["sensor"], f"{r['clearance']:.1%}", f"{r['per_execution']:.1%}", r["scenes_cleared"])
            for r in rows
        ]
    else:
        columns = ("sensor", "within the tries", "first try", "worst category", "latency ms")
        cells = [
            (r["sensor"], f"{r['within']:.1%}", f"{r['first']:.1%}", r["worst"],
             f"{r['latency']:.0f}")
            for r in rows
        ]  # fmt: skip
    table = Table(title="gdn pick: the same trials through each sensor")
    for col in columns:
        table.add_column(col)
    for c in cells:
        table.add_row(*c)
    Console().print(table)
