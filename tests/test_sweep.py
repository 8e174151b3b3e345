"""Sweeps on real Dask (LocalClusters of 2 worker processes): the same values in and out of a
cluster, cases.jsonl streamed and resumable, a killed worker, an interrupted run, a torn line."""
import json
import math
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / "experiments"))
import compare

from apexdp_opt import ApexError
from apexdp_opt.cluster import THREAD_VARIABLES, core_share, worker_env
from apexdp_opt.runstore import CASES_FILE, CLUSTER_FILE, read_cases
from apexdp_opt.sweep import Case, run_sweep

SMALL = ["--car", "Porsche", "--methods", "dp,clarabel-direct", "--problems", "max,time-accel", "--quiet"]
TIMING = {"build_time_s", "solve_time_s", "iterations", "primal_residual", "dual_residual"}
COMPARE = [sys.executable, str(REPO / "experiments" / "compare.py")]


def values(summary: dict) -> list:
    """Every case's results without timings, in case order: what must not depend on how it ran."""
    return [(c["case_key"], c["error"], {k: {f: v for f, v in row.items() if f not in TIMING}
                                         for k, row in c["results"].items()}) for c in summary["cases"]]


def assert_same_values(a: dict, b: dict) -> None:
    """Equal statuses, messages and keys; numbers equal to 1e-9. Not bitwise: numpy's reductions
    depend on memory alignment, which differs between processes (seen: DP lap times 1 ulp apart,
    Clarabel answers 5e-13 apart on Monza at 1e4 points)."""
    va, vb = values(a), values(b)
    assert [(k, e, sorted(r)) for k, e, r in va] == [(k, e, sorted(r)) for k, e, r in vb]
    for (key, _, ra), (_, _, rb) in zip(va, vb, strict=True):
        for name, row in ra.items():
            for field, x in row.items():
                y = rb[name][field]
                if isinstance(x, float) and isinstance(y, float):
                    assert math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-9), (key, name, field, x, y)
                else:
                    assert x == y, (key, name, field, x, y)


def lines_of(path) -> int:
    return path.read_text().count("\n") if path.exists() else 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The small sweep, uninterrupted, in this process."""
    out = tmp_path_factory.mktemp("ref") / "R"
    assert compare.main([*SMALL, "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


def test_jobs_and_an_external_scheduler_give_the_same_values(reference, tmp_path):
    from distributed import LocalCluster

    _, ref = reference
    assert ref["n_cases"] == 8 and ref["complete"]
    assert compare.main([*SMALL, "--jobs", "2", "--out", str(tmp_path / "j2")]) == 0
    cluster_file = json.loads((tmp_path / "j2" / CLUSTER_FILE).read_text())
    assert len(cluster_file["worker_pids"]) == 2
    # each worker's thread pools get its share of the cores
    share = worker_env(2)
    for threads in cluster_file["worker_threads"].values():
        assert threads["numba"] == core_share(2)
        assert {var: threads[var] for var in THREAD_VARIABLES} == share
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        assert compare.main([*SMALL, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "ext")]) == 0
    for run in ("j2", "ext"):
        got = json.loads((tmp_path / run / "summary.json").read_text())
        assert_same_values(got, ref)
        assert len(read_cases(tmp_path / run / CASES_FILE)[0]) == 8


def test_killed_worker_is_retried_and_the_run_completes(shared, tmp_path):
    out = tmp_path / "R"
    proc = subprocess.Popen([*COMPARE, "--racetracks", str(shared / "racetracks"), "--track", "Monza", "--jobs", "2",
                             "--table-cars", "none",
                             "--quiet", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while lines_of(out / CASES_FILE) < 1 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    victim = json.loads((out / CLUSTER_FILE).read_text())["worker_pids"]
    os.kill(next(iter(victim.values())), signal.SIGKILL)  # one worker dies mid-case
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_cases"] == summary["planned_cases"] == 24 and summary["complete"]
    assert summary["sweep"]["retried"], "the case on the killed worker should be reported as retried"
    assert "retried after a worker died" in stdout


def test_interrupted_run_resumes_to_the_same_values(reference, tmp_path):
    _, ref = reference
    out = tmp_path / "R"
    proc = subprocess.Popen([*COMPARE, *SMALL, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    while lines_of(out / CASES_FILE) < 3 and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)  # Ctrl-C after 3 cases
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    partial = json.loads((out / "summary.json").read_text())
    assert 3 <= partial["n_cases"] < 8 and not partial["complete"] and partial["sweep"]["interrupted"]
    assert "INCOMPLETE" in stdout and "Traceback" not in stderr
    run = subprocess.run([*COMPARE, "--resume", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    done = json.loads((out / "summary.json").read_text())
    assert done["complete"] and done["sweep"]["resumed"] == partial["n_cases"]
    assert_same_values(done, ref)


def test_torn_last_line_is_reported_and_rerun(reference, tmp_path):
    src, ref = reference
    out = tmp_path / "R"
    out.mkdir()
    (out / "run.json").write_text((src / "run.json").read_text())
    text = (src / CASES_FILE).read_text()
    cut = text.rstrip("\n").rfind("\n") + 1  # the start of the last record
    (out / CASES_FILE).write_text(text[:cut + 40])  # half of the last record, as a killed writer leaves it
    assert read_cases(out / CASES_FILE)[1] == 8
    run = subprocess.run([*COMPARE, "--resume", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"{CASES_FILE}:8: torn last line" in run.stderr
    done = json.loads((out / "summary.json").read_text())
    assert done["sweep"]["resumed"] == 7 and done["sweep"]["torn_line"] == 8
    assert_same_values(done, ref)
    assert read_cases(out / CASES_FILE) == (read_cases(src / CASES_FILE)[0][:7] + read_cases(out / CASES_FILE)[0][7:],
                                            None)


def test_a_corrupt_line_before_the_last_is_an_error(tmp_path):
    path = tmp_path / CASES_FILE
    path.write_text('{"case_key": "a"}\n{"case_key": \n{"case_key": "c"}\n')
    with pytest.raises(ApexError, match=r"cases.jsonl:2: not a case record"):
        read_cases(path)


def test_fresh_run_refuses_a_folder_with_cases(reference, tmp_path, capsys):
    src, _ = reference
    assert compare.main([*SMALL, "--out", str(src)]) == 2
    assert "exists: resume it" in capsys.readouterr().err


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_case_that_raises_is_a_failed_record_and_the_sweep_goes_on(tmp_path, jobs):
    cases = [Case("ok-1", ([("x", 1)],)), Case("bad", (5,)), Case("ok-2", ([("x", 2)],))]
    outcome = run_sweep(dict, cases, tmp_path, jobs=jobs, progress=False)
    assert [r["case_key"] for r in outcome.records] == ["ok-1", "bad", "ok-2"]
    assert [r["error"] is None for r in outcome.records] == [True, False, True]
    assert outcome.records[1]["error"].startswith("TypeError") and outcome.records[2]["x"] == 2
    assert len(read_cases(tmp_path / CASES_FILE)[0]) == 3


def test_compare_exits_1_and_names_a_failed_case(tmp_path, capsys, monkeypatch):
    def broken(*args):
        raise RuntimeError("solver exploded")
    monkeypatch.setattr(compare, "run_compare_case", broken)
    assert compare.main([*SMALL, "--track", "Cherry", "--out", str(tmp_path)]) == 1
    printed = capsys.readouterr().out
    assert "case failed: RuntimeError: solver exploded" in printed
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["n_cases"] == 4 and len(summary["failures"]) == 4


def test_worker_env_shares_the_cores_and_keeps_what_the_user_set(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert (core_share(3), core_share(16)) == (2, 1)
    assert worker_env(3, {}) == dict.fromkeys(THREAD_VARIABLES, "2")
    assert worker_env(16, {}) == dict.fromkeys(THREAD_VARIABLES, "1")
    assert worker_env(2, {"OMP_NUM_THREADS": "3"}) == {"OMP_NUM_THREADS": "3", "OPENBLAS_NUM_THREADS": "4"}


def test_a_script_on_workers_compiles_with_a_cold_numba_cache(tmp_path):
    """`python experiments/compare.py --jobs 2` on a fresh clone: the spawned workers re-import the
    script (numba with it) before their environment is set, then compile the kernels. With the
    share passed as NUMBA_NUM_THREADS every case failed there ("Cannot set NUMBA_NUM_THREADS to a
    different value once the threads have been launched"); a warm cache hid it."""
    out = tmp_path / "R"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    proc = subprocess.run([*COMPARE, "--car", "BMW", "--track", "Cherry", "--methods", "dp", "--problems", "max",
                           "--jobs", "2", "--quiet", "--out", str(out)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    records = read_cases(out / CASES_FILE)[0]
    assert len(records) == 4 and {r["status"] for r in records} == {"ok"}
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "the kernels should have been compiled into the cache"
    for threads in json.loads((out / CLUSTER_FILE).read_text())["worker_threads"].values():
        assert threads["numba"] == core_share(2)


def sleepy(seconds: float) -> dict:
    """A case that stalls in Python (time.sleep), as a stuck case would."""
    time.sleep(seconds)
    return {"slept": seconds}


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_case_past_its_timeout_is_recorded_as_timeout_and_the_sweep_goes_on(tmp_path, jobs):
    """--case-timeout 2: the 60 s case ends as `timeout` within budget + grace + polling (in-process
    by SIGALRM, on Dask by restarting its worker); the other cases finish."""
    cases = [Case("quick-1", (0.1,)), Case("stuck", (60.0,)), Case("quick-2", (0.1,))]
    t0 = time.monotonic()
    outcome = run_sweep(sleepy, cases, tmp_path, jobs=jobs, progress=False, case_timeout_s=2.0)
    elapsed = time.monotonic() - t0
    by_key = {r["case_key"]: r for r in outcome.records}
    assert by_key["stuck"]["status"] == "timeout" and "timeout" in by_key["stuck"]["error"]
    assert by_key["quick-1"]["slept"] == 0.1 and by_key["quick-2"]["status"] == "ok"
    assert elapsed < 30, elapsed  # far below the stuck case's 60 s (Dask start-up included)
    assert len(read_cases(tmp_path / CASES_FILE)[0]) == 3


def test_solvers_take_their_limits_from_the_case_budget(assets):
    """Within a budget Clarabel and IPOPT get the remainder as their own time limits: a budget
    far too small for Monza at 2·10^4 points ends each solve with its solver's time-limit status."""
    from apexdp_opt import resampled, solve
    from apexdp_opt.budget import deadline
    from apexdp_opt.model import build_problem
    from conftest import SHARED

    if not SHARED.is_dir():
        pytest.skip("needs ../shared")
    from apexdp_opt import load_tumftm
    config = assets.car("Porsche").configure("Slick", "RS")
    p = build_problem(config, resampled(load_tumftm(SHARED / "racetracks", "Monza"), 20_000),
                      config.lap_options(combined_grip=True, drag_coeff_kg_per_m=0.4, power_w=300e3))
    with deadline(0.3):
        direct, nlp = solve(p, "clarabel-direct", "time"), solve(p, "ipopt", "time")
    assert direct.solver_status == "MaxTime" and not direct.success
    assert nlp.solver_status == "Maximum_WallTime_Exceeded" and not nlp.success


def test_a_process_group_ctrl_c_on_dask_is_quiet_and_resumable(reference, tmp_path):
    """A terminal's Ctrl-C reaches every process of the group, workers included: they leave it to
    the client, so stderr holds at most two lines and no traceback; exit 130; --resume completes."""
    _, ref = reference
    out = tmp_path / "R"
    proc = subprocess.Popen([*COMPARE, *SMALL, "--jobs", "2", "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    while lines_of(out / CASES_FILE) < 2 and proc.poll() is None:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert len(stderr.splitlines()) <= 2 and "Traceback" not in stderr, stderr
    assert "--resume completes the run" in stdout
    run = subprocess.run([*COMPARE, "--resume", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert_same_values(json.loads((out / "summary.json").read_text()), ref)


def test_jobs_auto_starts_a_cluster_only_when_the_work_pays_for_it(monkeypatch):
    from apexdp_opt.sweep import AUTO_MIN_WORK, resolve_jobs

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert resolve_jobs("auto", AUTO_MIN_WORK) == 2 and resolve_jobs("auto", AUTO_MIN_WORK - 1) == 1
    assert resolve_jobs("auto", 1e12, scheduler="tcp://x:8786") == 1  # the scheduler's workers run them
    assert resolve_jobs(3, 0) == 3
    # make compare's 48 seed cases (601 points, 3 solvers x 3 problems) are above the threshold, a
    # single configuration's 2 cases below it
    assert 48 * 601 * 9 >= AUTO_MIN_WORK > 2 * 601 * 9


def test_a_case_function_the_workers_cannot_import_is_refused_not_hung(tmp_path):
    """A task function from a module only this process can import: the spawned workers lost their
    link to the scheduler while being sent it and the sweep waited forever (no worker executing
    the case, so no timeout). It is now an error naming the function, before any case is sent."""
    import importlib

    (tmp_path / "only_here.py").write_text("def task(x):\n    return {'x': x}\n")
    sys.path.insert(0, str(tmp_path))
    try:
        task = importlib.import_module("only_here").task
    finally:
        sys.path.remove(str(tmp_path))
    import threading

    raised: list[BaseException] = []

    def sweep() -> None:
        try:
            run_sweep(task, [Case("a", (1,)), Case("b", (2,))], tmp_path / "R", jobs=2, progress=False)
        except BaseException as exc:  # what the sweep raised is the result
            raised.append(exc)

    runner = threading.Thread(target=sweep, daemon=True)  # a hang fails the test instead of stalling the suite
    runner.start()
    runner.join(timeout=120)
    assert not runner.is_alive(), "the sweep hung"
    assert len(raised) == 1 and isinstance(raised[0], ApexError), raised
    assert re.search(r"cannot load the case function only_here\.task .*No module named 'only_here'", str(raised[0]))
