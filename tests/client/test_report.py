"""The report of `gdn pick`: failures by cause, skipped grasps, mean attempts, the table."""

from __future__ import annotations

from gdn_client.report import FAILURE_CAUSES, print_report, summarise


def _trial(
    outcome: str, attempts: int, no_ik: int, collision: int, earlier: tuple[str, ...] = (), **extra
) -> dict:
    """A trial whose last try ended in `outcome`, after failed tries ending in `earlier`."""
    outcomes = [*earlier, outcome]
    return {
        "object_id": f"mug_{attempts:03d}",
        "pose_seed": 0,
        "attempts": attempts,
        "skipped": {"no_ik": no_ik, "arm_collision": collision},
        "outcome": outcome,
        "success": outcome == "success",
        "first_try_success": outcomes[0] == "success",
        "tries": [{"outcome": o} for o in outcomes],
        "grasps_requested": 100 * len(outcomes),
        "latency_ms": 10.0 * attempts,
        **extra,
    }


TRIALS = [
    _trial("success", 1, 0, 0),
    _trial("success", 3, 1, 1),
    _trial("slipped", 2, 0, 1),
    _trial("no_ik", 4, 3, 1),  # nothing feasible, mostly for want of IK
    _trial("no_grasp", 0, 0, 0),  # the service returned nothing
]


def test_summary_counts_failures_by_cause_and_attempts():
    summary = summarise(TRIALS)
    assert summary["success_rate"] == 0.4
    assert summary["outcomes"] == {"success": 2, "slipped": 1, "no_ik": 1, "no_grasp": 1}
    # every cause is listed, in pipeline order, zeros included; success is not a failure
    assert list(summary["failures"]) == list(FAILURE_CAUSES) == [
        "no_grasp", "no_ik", "arm_collision", "missed", "slipped", "not_in_box",
    ]  # fmt: skip
    assert summary["failures"] == {
        "no_grasp": 1, "no_ik": 1, "arm_collision": 0, "missed": 0, "slipped": 1, "not_in_box": 0,
    }  # fmt: skip
    assert sum(summary["failures"].values()) == 5 - 2
    assert summary["skipped_grasps"] == {"no_ik": 4, "arm_collision": 3}
    assert summary["mean_attempts"] == (1 + 3 + 2 + 4 + 0) / 5
    assert summary["mean_latency_ms"] == 20.0
    assert "floating_check" not in summary
    assert summarise([])["success_rate"] == 0.0


def test_closed_loop_summary_counts_first_tries_and_failures_per_try():
    trials = [
        _trial("success", 1, 0, 0),
        _trial("success", 2, 0, 0, earlier=("missed",)),
        _trial("slipped", 3, 0, 0, earlier=("missed", "slipped")),
    ]
    summary = summarise(trials)
    assert summary["success_rate"] == 2 / 3 and summary["first_try_success_rate"] == 1 / 3
    assert summary["mean_tries"] == 2.0 and summary["grasps_requested"] == 600
    by_try = summary["failures_by_try"]
    assert len(by_try) == 3
    assert {c: n for c, n in by_try[0].items() if n} == {"missed": 2}
    assert {c: n for c, n in by_try[1].items() if n} == {"slipped": 1}
    assert {c: n for c, n in by_try[2].items() if n} == {"slipped": 1}
    # the trial's outcome is its last try's
    assert summary["failures"]["slipped"] == 1 and summary["failures"]["missed"] == 0


def test_summary_sums_the_floating_checks():
    check = {
        "floating": {"success": 2, "empty": 1},
        "floating_success": 2,
        "executor": {"success": 1, "arm_collision": 1},
        "grasps": [{}, {}, {}],
    }
    trials = [_trial("success", 1, 0, 0, floating_check=check), _trial("no_grasp", 0, 0, 0)]
    floating = summarise(trials)["floating_check"]
    assert floating["floating_success"] == 2 and floating["executor_failed"] == 1
    assert floating["executor_failures_by_cause"] == {"arm_collision": 1}


def test_printed_report_shows_trials_causes_and_rates(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    report = {"trials": TRIALS, **summarise(TRIALS)}
    print_report(report, "artifacts/pick")
    text = capsys.readouterr().out
    assert "mug_004" in text and "3/1" in text  # a trial row: its skipped no_ik / collisions
    assert "success rate 40.0% within 1 tries, 40.0% on the first" in text
    assert "mean attempts 2.00" in text
    assert "no_grasp 1  no_ik 1  arm_collision 0  missed 0  slipped 1  not_in_box 0" in text
