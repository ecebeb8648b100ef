"""Load tests of the GDN service: capacity, steady load, overload and recovery, SIGTERM.

Starts the real service (`gdn serve`, loopback only, the shipped model models/gdn-default,
2 workers × 1 intra-op thread, otherwise `gdn bench`'s settings) and drives it headless with
locust as a library (docker/loadtest/locustfile.py: the `gdn bench` request):

a. capacity: closed-loop users 1, 2, … up to 4 (never more than one worker admits, so nothing
   is shed), until one more user adds under 5 %; capacity C is the best requests/s (--short:
   one step of 4 users).
b. steady: 0.8 C offered by those users on a fixed schedule ⇒ zero errors (however the kernel
   spreads their connections over the workers, no worker can be asked for more than it admits);
   p50/p95/p99.
c. overload: 3 C offered by many users on a fixed schedule, each with a period about twice what
   an admitted request takes at saturation (so the offered rate holds: open loop in effect) ⇒
   shedding with 503 + Retry-After and no other error; admitted requests' p95 ≤ S × the steady
   p50 (S = workers × GDN_MAX_CONCURRENCY: one shares the machine with at most S − 1 others) and
   their mean ≤ 1.25 × S / served rate (Little's law: at most S in the service; without admission
   both grow with the backlog); each worker's peak RSS (sampled from /proc) ≤ 300 MB. Then the
   steady load again: recovery is the time from the end of the overload until the median latency
   of 5 consecutive 200s is within 20 % of the steady p50 (target ≤ 5 s).
d. SIGTERM while that load runs, with requests in flight ⇒ they complete with 200, the server
   exits 0 within its graceful period (30 s), no client sees a reset (a connection refused after
   the listener closed is expected: nothing was sent; a reset loses a request).

Every scenario is bounded in time and in requests and stops by itself; --short runs them all in
under 60 s. Writes loadtest.json (every figure) and server.log to --out, prints a table, exits 1
when a check fails.

    python docker/loadtest/run.py --out artifacts/loadtest [--short] [--write-md LOADTEST.md]
    python docker/loadtest/run.py --from-json artifacts/loadtest/loadtest.json \
        --write-md LOADTEST.md
"""

from __future__ import annotations

# locust monkey-patches the standard library (gevent) on import: before anything imports ssl
from locust.env import Environment  # isort: split

import argparse
import contextlib
import datetime as dt
import json
import logging
import math
import os
import signal
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gevent
from locustfile import CONNECT_TIMEOUT_S, benchmark_request, user_class
from outcomes import (
    OK,
    RECOVERY_TOLERANCE,
    REFUSED_AFTER_CLOSE,
    RESET,
    SHED,
    Recorder,
    counts,
    latency_ms,
    rate,
    recovery_time,
)

from gdn_service.local import LocalServer
from gdn_train.bench import _SERVER_ENV as BENCH_SERVER_ENV
from gdn_train.bench import machine, worker_rss_mb

REPO = Path(__file__).resolve().parents[2]
MODEL_DIR = REPO / "models" / "gdn-default"
WORKERS = 2
STEADY_USERS = 4  # closed-loop and steady users (at most the per-worker admission limit)
STEADY_FRACTION = 0.8
OVERLOAD_FACTOR = 3.0
RAMP_MIN_GAIN = 0.05  # the capacity ramp stops when one more user adds less than this
LITTLE_MARGIN = 1.25  # admitted requests in the service (by Little's law) ≤ this × slots
# the steady load must reach this × its target (pacing falls short when latency nears the
# period, as on a machine whose other jobs take CPU between the capacity and the steady runs)
STEADY_MIN_ACHIEVED = 0.75
RSS_LIMIT_MB = 300.0  # per worker: BENCHMARKS.md's target
RECOVERY_TARGET_S = 5.0  # back to the steady latency within this long after the overload
GRACE_S = 30.0  # `gdn serve`'s timeout_graceful_shutdown
MAX_PERIOD_S = 3.0  # of an overload user: bounds the users when there are very many slots
MAX_RPS = 100.0  # request budget of a closed-loop step: far above what 2 cores serve
RSS_PERIOD_S = 0.2
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
MD_START = "<!-- loadtest:figures:start -->"
MD_END = "<!-- loadtest:figures:end -->"


@dataclass(frozen=True)
class Plan:
    capacity_s: float  # per ramp step
    ramp: bool  # users 1 … limit (else one step at the limit)
    steady_s: float
    overload_s: float
    recovery_s: float
    warmup_s: float = 1.0  # left out of throughput windows


FULL = Plan(capacity_s=10.0, ramp=True, steady_s=60.0, overload_s=30.0, recovery_s=15.0)
SHORT = Plan(capacity_s=6.0, ramp=False, steady_s=10.0, overload_s=10.0, recovery_s=8.0)


class RssSampler:
    """VmRSS of the worker processes every RSS_PERIOD_S, in a greenlet, until `stop`."""

    def __init__(self, server: LocalServer):
        self.server = server
        self.samples: list[tuple[float, list[float]]] = []
        self.greenlet = gevent.spawn(self._loop)

    def _loop(self) -> None:
        while True:
            with contextlib.suppress(OSError):  # a worker exiting between listing and reading
                self.samples.append((time.monotonic(), worker_rss_mb(self.server)))
            gevent.sleep(RSS_PERIOD_S)

    def stop(self) -> None:
        self.greenlet.kill()

    def growth(self, start: float, end: float) -> float:
        """Total RSS (MB) over the last quarter of [start, end] minus over its first quarter."""
        quarter = (end - start) / 4

        def mean_total(a: float, b: float) -> float:
            return statistics.fmean(sum(r) for t, r in self.samples if a <= t <= b and r)

        return mean_total(end - quarter, end) - mean_total(start, start + quarter)

    def peak(self, start: float, end: float) -> dict[str, float]:
        window = [rss for t, rss in self.samples if start <= t <= end and rss]
        if not window:
            return {"total_mb": math.nan, "per_worker_mb": math.nan, "samples": 0}
        return {
            "total_mb": max(sum(r) for r in window),
            "per_worker_mb": max(max(r) for r in window),
            "samples": len(window),
        }


def tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process and all its descendants (from /proc)."""
    total, stack = 0.0, [pid]
    while stack:
        p = stack.pop()
        with contextlib.suppress(OSError):  # exited meanwhile
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / CLOCK_TICKS
            for task in Path(f"/proc/{p}/task").iterdir():
                stack.extend(int(c) for c in (task / "children").read_text().split())
    return total


def machine_cpu_s() -> tuple[float, float]:
    """CPU seconds since boot all cores spent busy (user, nice, system, irq, softirq), and
    stolen (a virtual machine's cores running another guest: the host is contended)."""
    cpu = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    return sum(int(cpu[i]) for i in (0, 1, 2, 5, 6)) / CLOCK_TICKS, int(cpu[7]) / CLOCK_TICKS


class CpuMeter:
    """Cores kept busy over a phase: by the server, by this load generator, by the machine; and
    the cores' time stolen by the host."""

    def __init__(self, server: LocalServer):
        self.pid = server.proc.pid
        self.t0 = time.monotonic()
        self.start = (tree_cpu_s(self.pid), time.process_time(), *machine_cpu_s())

    def cores(self) -> dict[str, float]:
        wall = time.monotonic() - self.t0
        now = (tree_cpu_s(self.pid), time.process_time(), *machine_cpu_s())
        used = [(b - a) / wall for a, b in zip(self.start, now, strict=True)]
        return dict(zip(("server", "load_generator", "machine", "stolen"), used, strict=True))


@contextmanager
def running(url: str, cls: type, users: int) -> Iterator[list[str]]:
    """`users` of `cls` load the server while the block runs; yields the users' own errors
    (exceptions in their code, not failed requests)."""
    env = Environment(user_classes=[cls], host=url)
    user_errors: list[str] = []
    env.events.user_error.add_listener(
        lambda user_instance, exception, tb, **kw: user_errors.append(repr(exception))
    )
    runner = env.create_local_runner()
    runner.start(users, spawn_rate=min(20.0 * users, 100.0))
    try:
        yield user_errors
    finally:
        runner.stop()
        runner.quit()


def hold(seconds: float, recorder: Recorder) -> None:
    """Let the load run for `seconds`, or until its request budget is spent."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and recorder.sent < recorder.limit:
        gevent.sleep(0.05)


def measure_capacity(server: LocalServer, plan: Plan, limit: int) -> dict[str, Any]:
    """Closed-loop throughput of 1 … `limit` users (at most one worker's admission limit)."""
    steps = []
    for users in range(1, limit + 1) if plan.ramp else (limit,):
        recorder = Recorder(limit=math.ceil(MAX_RPS * plan.capacity_s))
        cls = user_class(f"Capacity{users}", 0.0, False, recorder)
        t0, cpu = time.monotonic(), CpuMeter(server)
        with running(server.url, cls, users) as errs:
            hold(plan.capacity_s, recorder)
        t1 = time.monotonic()
        done = [r for r in recorder.records if r.end >= t0 + plan.warmup_s]
        steps.append(
            {
                "users": users,
                "requests_per_s": sum(r.outcome == OK for r in done) / (t1 - t0 - plan.warmup_s),
                "outcomes": counts(recorder.records),
                "user_errors": len(errs),
                **latency_ms(recorder.records),
                "cores": cpu.cores(),
                "records": recorder.records,
            }
        )
        best = max((s["requests_per_s"] for s in steps[:-1]), default=0.0)
        if len(steps) > 1 and steps[-1]["requests_per_s"] < best * (1 + RAMP_MIN_GAIN):
            break
    return {"requests_per_s": max(s["requests_per_s"] for s in steps), "steps": steps}


def run_steady(
    server: LocalServer, plan: Plan, capacity: float, users: int, rss: RssSampler
) -> dict[str, Any]:
    target = STEADY_FRACTION * capacity
    per_user = target / users
    recorder = Recorder(limit=math.ceil(1.2 * target * plan.steady_s) + users)
    t0, cpu = time.monotonic(), CpuMeter(server)
    with running(server.url, user_class("Steady", per_user, False, recorder), users) as errs:
        hold(plan.steady_s, recorder)
    t1 = time.monotonic()
    phased_in = t0 + 1.0 / per_user  # every user has sent its first request
    return {
        "target_rps": target,
        "users": users,
        "rate_per_user": per_user,
        "duration_s": t1 - t0,
        "achieved_rps": rate(recorder.records, phased_in, t1),
        "requests": len(recorder.records),
        "outcomes": counts(recorder.records),
        "errors": sum(r.outcome != OK for r in recorder.records) + len(errs),
        "user_errors": errs[:5],
        **latency_ms(recorder.records),
        "rss": rss.peak(t0, t1),
        "cores": cpu.cores(),
        "records": recorder.records,
    }


def run_overload(
    server: LocalServer, plan: Plan, capacity: float, slots: int, steady: dict, rss: RssSampler
) -> dict[str, Any]:
    offered = OVERLOAD_FACTOR * capacity
    # each user's period: twice what an admitted request takes at saturation (Little's law with
    # every slot busy), so users waiting on admitted requests do not thin the offered rate
    period = min(max(1.0, 2.0 * slots / capacity), MAX_PERIOD_S)
    users = math.ceil(offered * period)
    recorder = Recorder(limit=math.ceil(1.3 * offered * plan.overload_s) + users)
    cls = user_class("Overload", offered / users, True, recorder)
    t0, cpu = time.monotonic(), CpuMeter(server)
    with running(server.url, cls, users) as errs:
        hold(plan.overload_s, recorder)
    t1 = time.monotonic()
    records = recorder.records
    phased_in = t0 + period
    ok_rps = rate(records, phased_in, t1, OK, by_end=True)
    return {
        "target_rps": offered,
        "users": users,
        "rate_per_user": offered / users,
        "duration_s": t1 - t0,
        "ended_at": t1,
        "offered_rps": rate(records, phased_in, t1),
        "ok_rps": ok_rps,
        "shed_rps": rate(records, phased_in, t1, SHED),
        "requests": len(records),
        "outcomes": counts(records),
        "shed_fraction": sum(r.outcome == SHED for r in records) / max(1, len(records)),
        "other_errors": sum(r.outcome not in (OK, SHED) for r in records) + len(errs),
        "user_errors": errs[:5],
        "retry_after": sorted({r.retry_after for r in records if r.outcome == SHED}),
        "admitted": latency_ms(records),
        "shed_latency": latency_ms(records, SHED),
        # Little's law: mean latency = requests in the service / throughput; admission keeps
        # at most `slots` in, queueing lets them pile up
        "admitted_mean_bound_ms": 1000.0 * LITTLE_MARGIN * slots / max(ok_rps, 1e-9),
        # an admitted request shares the machine with at most slots − 1 others
        "admitted_p95_bound_ms": slots * steady["p50_ms"],
        "admitted_p95_over_steady_p50": latency_ms(records).get("p95_ms", math.nan)
        / steady["p50_ms"],
        "rss": rss.peak(t0, t1),
        "rss_growth_mb": rss.growth(phased_in, t1),
        "cores": cpu.cores(),
        "records": records,
    }


def run_recovery_and_sigterm(
    server: LocalServer,
    plan: Plan,
    steady: dict,
    overload_end: float,
    rss: RssSampler,
    time_scale: float = 1.0,
) -> tuple[dict, dict]:
    """The steady load right after the overload (recovery), then SIGTERM under that load;
    time_scale multiplies the recovery target (see `main`'s --time-scale)."""
    users = steady["users"]
    recorder = Recorder(limit=math.ceil(1.2 * steady["target_rps"] * (plan.recovery_s + 5)) + 20)
    cls = user_class("AfterOverload", steady["rate_per_user"], False, recorder, seed=1)
    cpu = CpuMeter(server)
    with running(server.url, cls, users) as errs:
        hold(plan.recovery_s, recorder)
        cores = cpu.cores()
        deadline = time.monotonic() + 2.0
        while recorder.in_flight == 0 and time.monotonic() < deadline:
            gevent.sleep(0.005)  # SIGTERM must find requests in flight
        rss.stop()
        signalled = recorder.closed_at = time.monotonic()
        server.proc.send_signal(signal.SIGTERM)
        while server.proc.poll() is None and time.monotonic() < signalled + GRACE_S + 5.0:
            gevent.sleep(0.01)
        exited = time.monotonic()
        rc = server.proc.poll()
        # the clients keep trying (connections are refused now) until every request sent has
        # an outcome: on a contended host a reset or refusal can take a while to be seen;
        # whatever is still unanswered after the connect timeout is lost
        settled = time.monotonic() + max(1.0, CONNECT_TIMEOUT_S)
        gevent.sleep(1.0)
        while recorder.sent > len(recorder.records) and time.monotonic() < settled:
            gevent.sleep(0.05)
        pending = recorder.sent - len(recorder.records)
    before = [r for r in recorder.records if r.start < signalled]
    recovered = recovery_time(before, overload_end, steady["p50_ms"])
    recovery = {
        "recovery_s": recovered,
        "target_s": RECOVERY_TARGET_S * time_scale,
        "threshold_ms": (1 + RECOVERY_TOLERANCE) * steady["p50_ms"],
        "first_latency_ms": 1000.0 * min(before, key=lambda r: r.start).latency_s
        if before
        else None,
        "outcomes": counts(before),  # sheds while the overload's admitted requests drain
        **latency_ms(before),
        "cores": cores,
    }
    in_flight = [r for r in recorder.records if r.start < signalled <= r.end]
    after = [r for r in recorder.records if r.start >= signalled]
    judged = in_flight + after
    sigterm = {
        "signalled_at": signalled,
        "rc": rc,
        "exit_s": exited - signalled if rc is not None else None,
        "grace_s": GRACE_S,
        "in_flight_at_sigterm": len(in_flight),
        "in_flight_outcomes": counts(in_flight),
        "in_flight_latency_ms": [1000.0 * r.latency_s for r in in_flight],
        "after_sigterm_outcomes": counts(after),
        "outcomes": counts(judged),
        # requests in flight at the signal must complete; one sent in the instant the listener
        # closes can still meet a reset (the kernel's accept backlog): counted, not judged
        "lost": sum(r.outcome != OK for r in in_flight) + len(errs),
        "after_sigterm_resets": sum(r.outcome == RESET for r in after),
        "unanswered_at_end": pending,
        "user_errors": errs[:5],
        "records": recorder.records,
    }
    return recovery, sigterm


def checks(r: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each pass/fail criterion with the numbers it judged."""
    st, ov, rc, sg = r["steady"], r["overload"], r["recovery"], r["sigterm"]
    recovered = "never" if rc["recovery_s"] is None else f"{rc['recovery_s']:.2f} s"
    exited = "never" if sg["exit_s"] is None else f"{sg['exit_s']:.2f} s"
    out = {
        "steady_zero_errors": (st["errors"] == 0, f"outcomes {st['outcomes']}"),
        "steady_rate_held": (
            st["achieved_rps"] >= STEADY_MIN_ACHIEVED * st["target_rps"],
            f"{st['achieved_rps']:.2f} of {st['target_rps']:.2f} req/s",
        ),
        "overload_sheds_with_retry_after": (
            ov["outcomes"].get(SHED, 0) > 0,
            f"{ov['outcomes'].get(SHED, 0)} shed",
        ),
        "overload_no_other_errors": (ov["other_errors"] == 0, f"outcomes {ov['outcomes']}"),
        "overload_admitted_p95_bounded": (
            ov["admitted"].get("p95_ms", math.inf) <= ov["admitted_p95_bound_ms"],
            f"p95 {ov['admitted'].get('p95_ms', math.nan):.0f} ms ≤ slots × steady p50 "
            f"{ov['admitted_p95_bound_ms']:.0f} ms",
        ),
        "overload_admitted_queue_bounded": (
            ov["admitted"].get("mean_ms", math.inf) <= ov["admitted_mean_bound_ms"],
            f"mean {ov['admitted'].get('mean_ms', math.nan):.0f} ms ≤ {LITTLE_MARGIN} × slots "
            f"/ served rate {ov['admitted_mean_bound_ms']:.0f} ms",
        ),
        "overload_memory_bounded": (
            ov["rss"]["per_worker_mb"] <= RSS_LIMIT_MB,
            f"peak of one worker {ov['rss']['per_worker_mb']:.0f} MB ≤ {RSS_LIMIT_MB:.0f} MB; "
            f"growth over the overload {ov['rss_growth_mb']:+.0f} MB",
        ),
        "recovery_within_target": (
            rc["recovery_s"] is not None and rc["recovery_s"] <= rc["target_s"],
            f"{recovered} ≤ {rc['target_s']:.1f} s",
        ),
        "sigterm_in_flight_complete": (
            sg["in_flight_at_sigterm"] > 0
            and sg["in_flight_outcomes"].get(OK, 0) == sg["in_flight_at_sigterm"],
            f"{sg['in_flight_outcomes']} of {sg['in_flight_at_sigterm']} in flight",
        ),
        "sigterm_no_reset_or_loss": (
            sg["lost"] == 0
            and sg["unanswered_at_end"] == 0
            and set(sg["after_sigterm_outcomes"]) <= {OK, REFUSED_AFTER_CLOSE, RESET},
            f"outcomes {sg['outcomes']}; sent after the signal {sg['after_sigterm_outcomes']}",
        ),
        "sigterm_clean_exit": (
            sg["rc"] == 0 and sg["exit_s"] is not None and sg["exit_s"] <= GRACE_S,
            f"rc {sg['rc']} after {exited}",
        ),
    }
    return {k: {"passed": bool(ok), "detail": detail} for k, (ok, detail) in out.items()}


def run(
    out: Path, plan: Plan, max_concurrency: int, note: str, time_scale: float = 1.0
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    load_start = os.getloadavg()
    _, request = benchmark_request()
    env = {**BENCH_SERVER_ENV, "GDN_MAX_CONCURRENCY": str(max_concurrency)}
    server = LocalServer(
        MODEL_DIR, workers=WORKERS, env=env, cwd=REPO, serve_cli=True, log=out / "server.log"
    )
    try:
        server.wait_ready(120.0, streak=20)  # 20 in a row: both workers are up
        rss = RssSampler(server)
        gevent.sleep(0.5)
        idle = rss.peak(0.0, time.monotonic())
        slots = WORKERS * max_concurrency
        capacity = measure_capacity(server, plan, min(max_concurrency, STEADY_USERS))
        c = capacity["requests_per_s"]
        steady = run_steady(server, plan, c, min(max_concurrency, STEADY_USERS), rss)
        overload = run_overload(server, plan, c, slots, steady, rss)
        recovery, sigterm = run_recovery_and_sigterm(
            server, plan, steady, overload["ended_at"], rss, time_scale
        )
    finally:
        server.stop()
    result = {
        "date": dt.date.today().isoformat(),
        "machine": machine(),
        "cpus": os.cpu_count(),
        "note": note,
        "time_scale": time_scale,
        "mode": "short" if plan == SHORT else "full",
        "plan": asdict(plan),
        "loadavg_start": load_start,
        "loadavg_end": os.getloadavg(),
        "server": {
            "command": "gdn serve",
            "workers": WORKERS,
            "env": env,
            "slots": slots,
            "start_to_ready_s": server.ready_s,
            "idle_rss": idle,
        },
        "request": request,
        "capacity": capacity,
        "steady": steady,
        "overload": overload,
        "recovery": recovery,
        "sigterm": sigterm,
    }
    phases = {f"capacity_{s['users']}": s for s in capacity["steps"]}
    phases.update(steady=steady, overload=overload, after_overload=sigterm)
    timeline = {
        name: [[r.start - t_start, r.latency_s, r.outcome] for r in phase.pop("records")]
        for name, phase in phases.items()
    }
    (out / "records.json").write_text(json.dumps({"since": "run start", "records": timeline}))
    result["markers"] = {
        "overload_end": overload.pop("ended_at") - t_start,
        "sigterm": sigterm.pop("signalled_at") - t_start,
    }
    result["checks"] = checks(result)
    result["wall_s"] = time.monotonic() - t_start
    return result


def table_rows(r: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(figure, measured, target) rows of the report."""
    st, ov, rc, sg = r["steady"], r["overload"], r["recovery"], r["sigterm"]
    adm, cap = ov["admitted"], r["capacity"]
    ramp = ", ".join(f"{s['users']}: {s['requests_per_s']:.2f}" for s in cap["steps"])
    rec = "never" if rc["recovery_s"] is None else f"{rc['recovery_s']:.2f} s"
    cores = (
        ("capacity", cap["steps"][-1]["cores"]),
        ("steady", st["cores"]),
        ("overload", ov["cores"]),
        ("recovery", rc["cores"]),
    )
    return [
        ("capacity (closed loop, users: req/s)", f"{cap['requests_per_s']:.2f} req/s ({ramp})", ""),
        (
            "steady: offered / achieved",
            f"{st['target_rps']:.2f} / {st['achieved_rps']:.2f} "
            f"req/s, {st['users']} users, {st['duration_s']:.0f} s",
            "80 % of capacity",
        ),
        ("steady: requests, errors", f"{st['requests']}, {st['errors']}", "0 errors"),
        (
            "steady: p50 / p95 / p99",
            f"{st['p50_ms']:.0f} / {st['p95_ms']:.0f} / {st['p99_ms']:.0f} ms",
            "",
        ),
        (
            "overload: offered",
            f"{ov['offered_rps']:.2f} req/s ({ov['users']} users, {ov['duration_s']:.0f} s)",
            "3 × capacity",
        ),
        (
            "overload: served / shed (503)",
            f"{ov['ok_rps']:.2f} ({100 * ov['ok_rps'] / cap['requests_per_s']:.0f} % of capacity)"
            f" / {ov['shed_rps']:.2f} req/s, "
            f"{100 * ov['shed_fraction']:.0f} % shed, Retry-After {ov['retry_after']}",
            "",
        ),
        ("overload: other errors", f"{ov['other_errors']}", "0"),
        (
            "overload: admitted p50 / p95 / p99",
            f"{adm['p50_ms']:.0f} / {adm['p95_ms']:.0f} / {adm['p99_ms']:.0f} ms",
            f"p95 ≤ {ov['admitted_p95_bound_ms']:.0f} ms",
        ),
        (
            "overload: 503 latency p50 / p99",
            f"{ov['shed_latency'].get('p50_ms', math.nan):.1f}"
            f" / {ov['shed_latency'].get('p99_ms', math.nan):.1f} ms",
            "",
        ),
        (
            "workers' RSS peak: idle / steady / overload",
            f"{r['server']['idle_rss']['total_mb']:.0f} / {st['rss']['total_mb']:.0f} / "
            f"{ov['rss']['total_mb']:.0f} MB (max one worker {ov['rss']['per_worker_mb']:.0f})",
            f"≤ {RSS_LIMIT_MB:.0f} MB per worker",
        ),
        ("recovery to ≤ 1.2 × steady p50", rec, f"≤ {rc['target_s']:.1f} s"),
        (
            "CPU cores stolen by the host",
            ", ".join(f"{name} {c.get('stolen', math.nan):.2f}" for name, c in cores),
            "",
        ),
        (
            "CPU cores busy: server / other processes",
            ", ".join(
                f"{name} {c['server']:.2f} / {c['machine'] - c['server'] - c['load_generator']:.2f}"
                for name, c in cores
            ),
            f"of {r['cpus']}",
        ),
        (
            "SIGTERM: in flight → outcome",
            f"{sg['in_flight_at_sigterm']} → {sg['in_flight_outcomes']}",
            "all 200",
        ),
        (
            "SIGTERM: exit",
            f"rc {sg['rc']} after "
            + ("no exit" if sg["exit_s"] is None else f"{sg['exit_s']:.2f} s"),
            f"rc 0 within {GRACE_S:.0f} s",
        ),
        ("SIGTERM: client outcomes (in flight or later)", f"{sg['outcomes']}", "no reset"),
    ]


def print_table(r: dict[str, Any]) -> None:
    rows = table_rows(r)
    width = max(len(a) for a, _, _ in rows)
    for a, b, c in rows:
        print(f"{a:<{width}}  {b}" + (f"   [target: {c}]" if c else ""))
    for name, check in r["checks"].items():
        print(f"{'PASS' if check['passed'] else 'FAIL'}  {name}: {check['detail']}")
    print(f"wall {r['wall_s']:.1f} s")


def figures_markdown(r: dict[str, Any]) -> str:
    """LOADTEST.md's figures section from a run's JSON."""
    env = r["server"]["env"]
    req = r["request"]
    lines = [
        f"Measured {r['date']} ({r['mode']} run, {r['wall_s']:.0f} s), {r['machine']}; "
        f"load average {r['loadavg_start'][0]:.1f} at the start."
        + (f" {r['note']}" if r["note"] else ""),
        "",
        f"`gdn serve`, {r['server']['workers']} workers × GDN_THREADS={env['GDN_THREADS']}, "
        f"GDN_MAX_CONCURRENCY={env['GDN_MAX_CONCURRENCY']} per worker "
        f"({r['server']['slots']} slots); ready {r['server']['start_to_ready_s']:.1f} s after "
        f"start. Request: {req['object']} ({req['raw_points']} raw points → 1024), "
        f"{req['num_grasps']} grasps, the service's default sampler + guidance K=3 M=2 + table "
        "filter "
        f"({req['body_bytes'] / 1024:.0f} KiB of JSON).",
        "",
        "| figure | measured | target |",
        "|---|---|---|",
        *(f"| {a} | {b} | {c} |" for a, b, c in table_rows(r)),
        "",
        "| check | result | detail |",
        "|---|---|---|",
        *(
            f"| {k} | {'pass' if v['passed'] else '**FAIL**'} | {v['detail']} |"
            for k, v in r["checks"].items()
        ),
    ]
    return "\n".join(lines)


def write_markdown(path: Path, r: dict[str, Any]) -> None:
    """Replace the figures section (between the markers) of `path`, or create the file."""
    section = f"{MD_START}\n{figures_markdown(r)}\n{MD_END}"
    if path.exists() and MD_START in (text := path.read_text()) and MD_END in text:
        head, rest = text.split(MD_START, 1)
        path.write_text(head + section + rest.split(MD_END, 1)[1])
    else:
        path.write_text(f"# Load tests\n\n{section}\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "artifacts" / "loadtest")
    parser.add_argument("--short", action="store_true", help="Every scenario within 60 s.")
    parser.add_argument(
        "--max-concurrency",
        type=int,
        default=int(BENCH_SERVER_ENV["GDN_MAX_CONCURRENCY"]),
        help="GDN_MAX_CONCURRENCY per worker (default: gdn bench's).",
    )
    parser.add_argument("--note", default="", help="Said with the figures (e.g. other load).")
    parser.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        help="Multiplies the absolute time target (recovery ≤ 5 s): the tests pass how much "
        "slower the shared machine runs now than idle. The other checks compare figures of "
        "the same run (capacity, steady p50) and are not scaled; the reported figures never are.",
    )
    parser.add_argument("--write-md", type=Path, help="Refresh this file's figures section.")
    parser.add_argument("--from-json", type=Path, help="Only report a run's JSON, run nothing.")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.from_json:
        result = json.loads(args.from_json.read_text())
        result["checks"] = checks(result)  # judged again: the criteria are this file's
    else:
        plan = SHORT if args.short else FULL
        result = run(args.out, plan, args.max_concurrency, args.note, args.time_scale)
        (args.out / "loadtest.json").write_text(json.dumps(result, indent=1))
    print_table(result)
    if args.write_md:
        write_markdown(args.write_md, result)
    return 0 if all(c["passed"] for c in result["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
