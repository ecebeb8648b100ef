"""The report of `gdn pick`: the trials summed up (success rate, attempts, failures by cause) and
printed as a table.

A trial's `outcome` is the pick's (`PickReport.pick_outcome`): the executed grasp's outcome, or
when no grasp in the list was feasible the commoner planning failure (no_ik, arm_collision), or
`no_grasp` when the service returned no grasp at all. Its `attempts` counts the grasps the robot
looked at down the ranked list: the skipped ones and the one it executed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gdn_client.floating_check import summarise_floating
from gdn_client.outcomes import SKIPPED, Outcome

NO_GRASP = "no_grasp"  # the service returned no grasp (all filtered out, e.g. by the table)
# Every way a pick can fail, in the order of the pipeline: service, planning, execution.
FAILURE_CAUSES = (
    NO_GRASP,
    *(o.value for o in SKIPPED),
    *(o.value for o in Outcome if o not in SKIPPED and o is not Outcome.SUCCESS),
)


def summarise(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Report fields of the trials (each as `gdn_client.pick.run_trial` returns it): success
    rate, outcome counts, failures by cause (every cause, zeros included), grasps skipped by
    reason, mean attempts and latency, and the floating-hand comparison when trials carry one."""
    outcomes: dict[str, int] = {}
    for t in trials:
        outcomes[t["outcome"]] = outcomes.get(t["outcome"], 0) + 1
    skipped = {reason.value: sum(t["skipped"][reason.value] for t in trials) for reason in SKIPPED}
    summary: dict[str, Any] = {
        "success_rate": float(np.mean([t["success"] for t in trials])) if trials else 0.0,
        "outcomes": outcomes,
        "failures": {cause: outcomes.get(cause, 0) for cause in FAILURE_CAUSES},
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
    for col in ("object", "pose", "attempts", "skipped no_ik/coll.", "outcome", "latency ms"):
        table.add_column(col)
    for t in report["trials"]:
        mark = "[green]success[/green]" if t["success"] else f"[red]{t['outcome']}[/red]"
        skipped = t["skipped"]
        table.add_row(
            t["object_id"], str(t["pose_seed"]), str(t["attempts"]),
            f"{skipped[Outcome.NO_IK.value]}/{skipped[Outcome.ARM_COLLISION.value]}", mark,
            f"{t['latency_ms']:.0f}",
        )  # fmt: skip
    console = Console()
    console.print(table)
    failures = "  ".join(f"{cause} {n}" for cause, n in report["failures"].items())
    console.print(
        f"success rate {report['success_rate']:.1%}  mean attempts {report['mean_attempts']:.2f}"
        f"  mean latency {report['mean_latency_ms']:.0f} ms  PNGs in {out}"
    )
    console.print(f"failures by cause: {failures}")
    floating = report.get("floating_check")
    if floating is not None:
        causes = "  ".join(f"{c} {n}" for c, n in floating["executor_failures_by_cause"].items())
        console.print(
            f"floating hand: {floating['floating_success']} of {floating['grasps']} grasps hold;"
            f" the executor failed {floating['executor_failed']}"
            f" ({floating['executor_failure_rate']:.1%}): {causes or 'none'}"
        )
