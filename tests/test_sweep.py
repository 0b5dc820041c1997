"""`squirmsim sweep` on Dask, and the analysis options long runs need (issue 11).

Sweeps: the plan (product, names), a local cluster (runs, a failing run reported while
the others finish, threads per run, idempotent rerun), SIGKILL of the whole sweep and a
restart that resumes every started run from its checkpoint and ends bit-identical to
uninterrupted runs, a scheduler and a worker started here on 127.0.0.1, the Slurm job
script. Scenes are tiny (24^3 grid, 8-10 particles); every process is bounded in time
and stopped at the end. Analysis: --skip equals reading only the frames after the
burn-in; --errors seeds gives the spread across seeds; `analyze sweep DIR`.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim import run as R
from squirmsim import sweep as S
from squirmsim.analysis.cli import analyze
from squirmsim.analysis.diffusion import fit_msd
from squirmsim.analysis.msd import scene_msd
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.read import AnalysisError, TrajectoryFile
from squirmsim.cli import main
from squirmsim.io import checkpoint as ckpt
from squirmsim.sweep import driver

from .conftest import assert_same_file, env, scene_text
from .test_analysis_synth import brownian, swimmers, write_trajectory

REPO = Path(__file__).resolve().parents[1]

# Two squirmers swimming head-on (contact near step 40) and six random tracers: with the
# default barrier they stop each other; with steric.strength = 1e-9 they overlap at step 45
# (r < 0.7 (a_i + a_j)) and the run stops with RunError: a failure every rerun reproduces.
HEADON = scene_text(
    kT=None,
    count=2,
    squirmer_extra=(
        "positions = [[3.0, 6.0, 6.0], [9.0, 6.0, 6.0]]\norientations = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]\n"
    ),
    gait=None,
    integrator=None,
    fields_every=None,
    steps=60,
)


def cli(*args):
    return [sys.executable, "-m", "squirmsim.cli", *map(str, args)]


def record(folder) -> dict:
    return json.loads((Path(folder) / "sweep.json").read_text())


def runs_by_name(folder) -> dict:
    return {r["name"]: r for r in record(folder)["runs"]}


def reference(scene_path, sets, spec, threads, out):
    """The run of ``spec`` done directly (no sweep, no interruption), into ``out``."""
    import dataclasses

    sc = S.load_run_scene(scene_path, sets, spec)
    sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, threads=threads))
    res = R.run(sc, path=out)
    assert not res.interrupted
    return out


# ----------------------------------------------------------------------------- the plan


def test_values_split_at_top_level_commas():
    assert S.split_values('0.1, 2,"a,b",[1, 2],{ x = 1, y = 2 }') == ["0.1", "2", '"a,b"', "[1, 2]", "{ x = 1, y = 2 }"]
    assert S.parse_vary("species.squirmer.beta=0.5,-1") == ("species.squirmer.beta", ["0.5", "-1"])
    for bad, msg in [
        ("beta", "expected KEY=V1"),
        ("a.b=1,,2", "empty value"),
        ("a.b=1,1", "repeated"),
        ("time.seed=1,2", "use --seeds"),
        ("output.path=a,b", "names the files"),
    ]:
        with pytest.raises(S.SweepError, match=msg):
            S.parse_vary(bad)


def test_plan_is_the_product_times_seeds_with_unique_names(tmp_path):
    varies = [
        ("species.squirmer.radius", ["1.0", "2"]),
        ("species.tracer.radius", ["0.5"]),
        ("thermal.kT", ["0", "1e-3"]),
    ]
    specs = S.plan(varies, [7, 8, 9], tmp_path)
    assert len(specs) == 2 * 1 * 2 * 3
    names = [s.name for s in specs]
    assert len(set(names)) == len(names)
    assert names[0] == "squirmer.radius-1.0_tracer.radius-0.5_kT-0_seed-7"
    assert specs[-1].values == {"species.squirmer.radius": 2, "species.tracer.radius": 0.5, "thermal.kT": 1e-3}
    assert [s.seed for s in specs[:3]] == [7, 8, 9] and all(Path(s.path).parent == tmp_path for s in specs)
    # values that clean to the same text still get distinct files
    specs = S.plan([("output.every", ['"a b"', '"a_b"'])], [0], tmp_path)
    assert len({s.path for s in specs}) == 2


def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(HEADON)
    out = tmp_path / "sweep"
    for args, msg in [
        (["--vary", "species.squirmer.beta=0.5,x"], "run beta-x_seed-3: species.squirmer.beta"),
        (["--vary", "time.seed=1,2"], "use --seeds"),
        (["--seeds", "0"], "--seeds"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
        (["--vary", "species.nope.radius=1"], "species.nope"),
    ]:
        r = CliRunner().invoke(main, ["sweep", str(scene), *args, "-o", str(out)])
        assert r.exit_code == 2, (args, r.output)
        assert msg in r.stderr and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
        assert not out.exists()


# ----------------------------------------------------------------------------- local cluster


@pytest.mark.slow
def test_local_cluster_sweep_failures_threads_and_rerun(tmp_path):
    scene = tmp_path / "headon.toml"
    scene.write_text(HEADON)
    out = tmp_path / "sw"
    args = cli("sweep", scene, "--vary", 'steric.strength=1e-9,"auto"', "--seeds", 2, "--workers", 2, "-o", out)
    r = subprocess.run(args, check=False, env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 3, r.stderr  # some runs failed; each is listed with its error
    runs = runs_by_name(out)
    assert sorted(runs) == [
        "strength-1e-9_seed-3",
        "strength-1e-9_seed-4",
        "strength-auto_seed-3",
        "strength-auto_seed-4",
    ]
    for name, e in runs.items():
        assert set(e) >= {"values", "seed", "path", "status", "wall_s", "error", "attempts"}
        assert (out / e["path"]).is_file() and e["path"] == f"{name}.h5"
        assert e["seed"] == int(name[-1]) and len(e["attempts"]) == 1
        if "1e-9" in name:
            assert e["status"] == "failed" and "overlap" in e["error"] and "squirmer[0]" in e["error"]
            # the step of the overlap is the physics' (the head-on pair meets near step 45);
            # what is tested is that the screen says what sweep.json records
            m = re.search(rf"FAILED {name}: (step \d+): squirmer\[0\] and squirmer\[1\] overlap", r.stderr)
            assert m and e["error"].startswith(m.group(1)) and 42 < int(m.group(1).split()[1]) <= 50, r.stderr
        else:
            assert e["status"] == "done" and e["error"] is None and e["wall_s"] > 0
            assert e["values"] == {"steric.strength": "auto"}
    assert "2/4 runs done, 2 failed, 0 in progress" in r.stderr and "ETA" in r.stderr
    # each run had cores // workers threads (recorded in the file's resolved scene), and
    # the file is the one a direct run of the same scene writes
    threads = max(1, S.host_cores() // 2)
    with TrajectoryFile(out / "strength-auto_seed-4.h5") as t:
        assert f"threads = {threads}\n" in t.scene_text()
    spec = next(
        s for s in S.plan([("steric.strength", ["1e-9", '"auto"'])], [3, 4], out) if s.name == "strength-auto_seed-4"
    )
    assert_same_file(out / spec.file, reference(scene, [], spec, threads, tmp_path / "ref.h5"))

    # rerun: complete runs are skipped (not even a cluster is needed for them), the failed
    # ones are tried again (resumed from their checkpoints) and fail the same way
    mtimes = {n: (out / e["path"]).stat().st_mtime_ns for n, e in runs.items() if e["status"] == "done"}
    r2 = subprocess.run(args, check=False, env=env(), capture_output=True, text=True, timeout=300)
    assert r2.returncode == 3, r2.stderr
    assert "2 complete, 2 to run" in r2.stderr
    again = runs_by_name(out)
    for n, e in again.items():
        if n in mtimes:
            assert len(e["attempts"]) == 1 and (out / e["path"]).stat().st_mtime_ns == mtimes[n]
        else:
            assert len(e["attempts"]) == 2 and e["attempts"][1]["start_step"] == 42  # checkpoint_every = 7
            assert "overlap" in e["error"]

    # `analyze sweep DIR`: the complete runs of equal values are one scene, seeds pooled
    res = CliRunner().invoke(
        analyze,
        ["sweep", str(out), "-o", str(tmp_path / "an"), "--no-figures", "--blocks", "2"],
        catch_exceptions=False,
    )
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "an" / "summary.json").read_text())["sweep"]
    assert [s["values"] for s in summary["scenes"]] == [{"steric.strength": "auto"}]
    assert summary["scenes"][0]["seeds"] == [3, 4] and summary["dilute_fits"] == []
    assert sorted(summary["runs_not_complete"]) == ["strength-1e-9_seed-3", "strength-1e-9_seed-4"]


def test_progress_counts_and_eta(monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr(driver.time, "monotonic", lambda: clock[0])
    lines = []
    prog = S.Progress(total=10, done=2, failed=1, echo=lines.append)  # 3 settled before this invocation
    assert "ETA --:--" in prog.line(4)  # no run finished yet: no rate
    clock[0] += 50.0
    prog.run_finished("a", {"status": "done", "wall_s": 50.0, "start_step": 0}, 3)
    clock[0] += 50.0
    prog.run_finished("b", {"status": "failed", "error": "boom"}, 2)
    # 5 runs left, 2 finished in 100 s: 250 s to go
    assert lines[-1] == "sweep: b FAILED: boom | 3/10 runs done, 2 failed, 2 in progress, 01:40 elapsed, ETA 04:10"
    assert lines[0].startswith("sweep: a done in 50.0 s | 3/10")


def test_python_api_in_process_cluster_with_heartbeat(tmp_path):
    """run_sweep on a Client of threads in this process; nothing finishes for a while:
    the heartbeat says where the sweep is."""
    from distributed import Client, LocalCluster

    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=30, every=5, checkpoint_every=10, fields_every=0))
    prep = S.prepare(scene, [], 3, tmp_path / "sw")
    lines = []
    # threads in this process, in-process transport (no socket at all)
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        res = S.run_sweep(prep, client, threads=1, echo=lines.append, heartbeat_s=0.05)
    assert res.ok and [r["status"] for r in res.record["runs"]] == ["done"] * 3
    # one worker thread: one run in progress, the others queued (not "3 in progress")
    assert any(line.startswith("sweep: 0/3 runs done, 1 in progress, 2 queued") for line in lines), lines
    assert not any("3 in progress" in line or "2 in progress" in line for line in lines), lines
    assert runs_by_name(tmp_path / "sw")["seed-3"]["attempts"][0]["steps_done"] == 30


def test_record_times_without_datetime_utc(monkeypatch):
    """Python 3.10 has no datetime.UTC: the record's times do not need it."""
    import datetime

    monkeypatch.delattr(datetime, "UTC", raising=False)
    assert S.utc_now().endswith("+00:00")


# ----------------------------------------------------------------------------- SIGKILL and restart


def _wait_for(cond, timeout, what, proc=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"the sweep ended before {what}: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


@pytest.mark.slow
def test_sigkill_then_restart_resumes_every_run_bit_identically(tmp_path):
    """Two short runs finish, two long ones are mid-run with checkpoints: the whole sweep
    (driver, scheduler, workers) is killed with SIGKILL; the same command started again
    skips the short runs, resumes each long one from its checkpoint (none from step 0)
    and every file ends bit-identical to a direct, uninterrupted run."""
    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=40, every=5, checkpoint_every=5, fields_every=0))
    out = tmp_path / "sw"
    vary = ["--vary", "time.steps=20,200"]
    args = cli("sweep", scene, *vary, "--seeds", 2, "--workers", 2, "-o", out)
    proc = subprocess.Popen(
        args, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True
    )  # its own process group: workers included
    long_runs = ["steps-200_seed-3", "steps-200_seed-4"]
    try:

        def ready():
            try:
                runs = runs_by_name(out)
            except (OSError, ValueError):
                return False
            short_done = all(runs[n]["status"] == "done" for n in ("steps-20_seed-3", "steps-20_seed-4"))
            return short_done and all((out / f"{n}.h5.ckpt").exists() for n in long_runs)

        _wait_for(ready, 240, "two complete runs and two checkpoints", proc)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    at_kill = {n: ckpt.read(str(out / f"{n}.h5.ckpt"))["step"] for n in long_runs}
    assert all(0 < s < 200 for s in at_kill.values()), at_kill  # mid-run, nothing to redo from 0

    r = subprocess.run(args, check=False, env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "2 complete, 2 to run" in r.stderr and "4/4 runs done" in r.stderr
    runs = runs_by_name(out)
    for n in long_runs:
        assert runs[n]["status"] == "done"
        assert [a["start_step"] for a in runs[n]["attempts"]] == [at_kill[n]]  # resumed, not restarted
        assert f"{n} done in" in r.stderr and f"(resumed at step {at_kill[n]})" in r.stderr
    threads = max(1, S.host_cores() // 2)
    for spec in S.plan([("time.steps", ["20", "200"])], [3, 4], out):
        assert_same_file(out / spec.file, reference(scene, [], spec, threads, tmp_path / f"ref_{spec.file}"))
    left = sorted(p.name for p in out.iterdir())
    assert left == sorted([f"{s}.h5" for s in runs] + ["sweep.json"]), left


@pytest.mark.slow
def test_task_waits_for_a_live_writer_then_resumes_and_never_overwrites_another_scene(tmp_path):
    """A killed sweep's orphan (or a second sweep) still writing a file: the task waits for
    its lock to go, then resumes from the checkpoint. A complete file of another scene is
    reported, never replaced."""
    import dataclasses

    from squirmsim.scene import load_scene

    from .test_resume import Interrupt

    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=30, every=5, checkpoint_every=5, fields_every=0))
    sc = load_scene(scene)
    sc = dataclasses.replace(sc, solver=dataclasses.replace(sc.solver, threads=1))
    out = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):  # killed at step 12: the checkpoint of step 10 is left
        R.run(sc, path=out, progress=Interrupt(12, "KeyboardInterrupt"))
    hold = (
        "import sys, time; from squirmsim.run import WriterLock; lock = WriterLock(sys.argv[1]); "
        "assert lock.acquire(); print('held', flush=True); time.sleep(2.0)"
    )
    holder = subprocess.Popen([sys.executable, "-c", hold, str(out)], env=env(), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert R.WriterLock.held(out)
        t0 = time.monotonic()
        res = S.execute_run(sc, str(out), threads=1, lock_wait_s=60)
        waited = time.monotonic() - t0
    finally:
        holder.wait(timeout=30)
    assert res["status"] == "done" and res["start_step"] == 10 and res["steps_done"] == 20, res
    assert waited > 1.0  # it waited for the writer instead of failing or racing it
    assert_same_file(out, R.run(sc, path=tmp_path / "ref.h5").path)  # the uninterrupted run
    # the same path, another scene: reported, the file untouched
    before = out.read_bytes()
    other = load_scene(scene, ["species.squirmer.beta=2.0"])
    res = S.execute_run(other, str(out), threads=1)
    assert res["status"] == "failed" and "different scene" in res["error"]
    assert out.read_bytes() == before
    # and the same scene again: done, nothing run
    res = S.execute_run(sc, str(out), threads=1)
    assert res["status"] == "done" and res.get("skipped") and out.read_bytes() == before


# ----------------------------------------------------------------------------- an existing scheduler


@pytest.mark.slow
def test_existing_scheduler_and_worker_on_loopback(tmp_path):
    """A scheduler and one worker started here, 127.0.0.1 only, stopped at the end."""
    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=10, every=5, checkpoint_every=5, fields_every=0))
    sched_file = tmp_path / "scheduler.json"
    wenv = dict(env(), DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")
    procs = []
    try:
        procs.append(
            subprocess.Popen(
                [
                    "dask",
                    "scheduler",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    "0",
                    "--no-dashboard",
                    "--scheduler-file",
                    str(sched_file),
                    "--idle-timeout",
                    "300",
                ],
                env=wenv,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        _wait_for(sched_file.exists, 60, "the scheduler file", procs[0])
        time.sleep(0.2)  # written: wait for the address in it
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [
                    "dask",
                    "worker",
                    address,
                    "--host",
                    "127.0.0.1",
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--death-timeout",
                    "60",
                    "--lifetime",
                    "300s",
                ],
                env=wenv,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        out = tmp_path / "sw"
        r = subprocess.run(
            cli("sweep", scene, "--vary", "species.squirmer.beta=0.5,2", "--scheduler", address, "-o", out),
            check=False,
            env=env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr
        runs = runs_by_name(out)
        assert sorted(runs) == ["beta-0.5_seed-3", "beta-2_seed-3"]
        assert all(e["status"] == "done" and e["attempts"][0]["host"] == "127.0.0.1" for e in runs.values())
        # one worker thread on this host: the run had all its cores
        assert all(e["attempts"][0]["threads"] == S.host_cores() for e in runs.values())
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=30)


def test_slurm_job_script_from_dask_config():
    """dask-jobqueue's SLURMCluster from the documented config (no job is submitted)."""
    pytest.importorskip("dask_jobqueue")
    import dask

    conf = {
        "jobqueue.slurm.cores": 8,
        "jobqueue.slurm.processes": 2,
        "jobqueue.slurm.memory": "16GB",
        "jobqueue.slurm.walltime": "02:00:00",
        "jobqueue.slurm.queue": "compute",
        "jobqueue.slurm.job-script-prologue": ["module load python"],
        "jobqueue.slurm.scheduler-options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"},
    }
    with dask.config.set(conf):
        cluster = S.slurm_cluster(0)
        try:
            script = cluster.job_script()
            threads = S.slurm_threads_per_run(cluster)
        finally:
            cluster.close()
    for line in (
        "#SBATCH --cpus-per-task=8",
        "#SBATCH -p compute",
        "#SBATCH -t 02:00:00",
        "module load python",
        "export DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False",
        "--nworkers 2",
        "tcp://127.0.0.1:",
    ):
        assert line in script, (line, script)
    # two worker processes per job, one run each at a time (the last --nthreads is the one
    # dask worker takes), each run with half of the job's 8 cores
    assert script.rstrip().endswith("--nthreads 1") and threads == 4


# ----------------------------------------------------------------------------- analysis: --skip, seeds

DT = 0.01


def _tracers_file(path, rng, d, frames, n=60, L=20.0, burn_in=0, d_burn=None, n_swimmers=0):
    x = brownian(rng, n, frames, d, DT, L)
    if burn_in:  # a different diffusivity in the first frames (the transient)
        inc = rng.normal(0.0, math.sqrt(2 * d_burn * DT), (frames - 1, n, 3))
        inc[burn_in:] = np.diff(x, axis=0)[burn_in:]
        x = np.concatenate([x[:1], x[:1] + np.cumsum(inc, axis=0)])
    species = {}
    if n_swimmers:
        xs, p = swimmers(rng, n_swimmers, frames, 1.0, DT, L)
        species["squirmer"] = {"unwrapped": xs, "radius": 1.0, "swim_speed": 1.0, "beta": 0.5, "orientation": p}
    species["tracer"] = {"unwrapped": x, "radius": 0.2}
    write_trajectory(path, species, L, DT)
    return x


def test_skip_is_reading_only_the_frames_after_the_burn_in(tmp_path):
    # Deterministic: --skip 0.5 on a file is the file that holds only frames 50 onwards.
    rng = np.random.default_rng(11)
    x = _tracers_file(tmp_path / "full.h5", rng, 0.5, 200, burn_in=50, d_burn=5.0)
    write_trajectory(tmp_path / "tail.h5", {"tracer": {"unwrapped": x[50:], "radius": 0.2}}, 20.0, DT)
    with (
        SeedPool([tmp_path / "full.h5"], "tracer", 4, skip=0.5) as a,
        SeedPool([tmp_path / "tail.h5"], "tracer", 4) as b,
    ):
        assert a.n_frames == [150] and a.frame_dt == pytest.approx(DT)
        ma, mb = scene_msd(a), scene_msd(b)
        np.testing.assert_allclose(ma.block_sums, mb.block_sums, rtol=1e-12, atol=1e-12)
        with TrajectoryFile(tmp_path / "full.h5", skip=0.5) as t:
            assert t.times("tracer")[0] == pytest.approx(0.5)
            np.testing.assert_array_equal(t.unwrapped("tracer", [0, -1]), t.unwrapped("tracer")[[0, 149]])
    # and it matters: the transient (D = 5, 10x the steady 0.5) biases the unskipped fit
    with SeedPool([tmp_path / "full.h5"], "tracer", 4) as c:
        assert fit_msd(scene_msd(c)).d_eff > 1.5 * fit_msd(ma).d_eff
    with pytest.raises(AnalysisError, match="leaves no frames"):
        SeedPool([tmp_path / "full.h5"], "tracer", skip=5.0)


def test_seed_errors_are_the_spread_across_seeds(tmp_path):
    # Six seeds whose diffusivities differ by 20 % (what different swimmer configurations
    # do): tracer blocks within files see only sampling noise (~1.5 % per file), seeds see
    # the 20 % / sqrt(6) spread of the mean. Jackknife over seeds vs the plain standard
    # error of per-seed fits: equal within 5 % (a linear estimator makes them identical;
    # the fit is nearly linear: 0.2 % apart for rng seeds 5-8); the block error is < 1/2
    # of it (0.35 here): errors from tracer blocks alone would claim 3x the precision.
    rng = np.random.default_rng(5)
    ds = 0.5 * (1 + 0.2 * np.array([-1.3, -0.6, -0.1, 0.2, 0.7, 1.1]))
    files = []
    for i, d in enumerate(ds):
        files.append(str(tmp_path / f"seed{i}.h5"))
        _tracers_file(files[-1], rng, d, 150)
    per_seed = []
    for f in files:
        with SeedPool([f], "tracer", 4) as s:
            per_seed.append(fit_msd(scene_msd(s)).d_eff)
    se_direct = np.std(per_seed, ddof=1) / math.sqrt(len(files))
    with SeedPool(files, "tracer", 8, seed_errors=True) as s:
        assert s.n_blocks == len(files)
        seeds = fit_msd(scene_msd(s))
    with SeedPool(files, "tracer", 8) as s:
        blocks = fit_msd(scene_msd(s))
    assert seeds.d_eff == pytest.approx(blocks.d_eff, rel=1e-12)  # same data, same estimate
    assert seeds.d_eff_se == pytest.approx(se_direct, rel=0.05)
    assert blocks.d_eff_se < 0.5 * seeds.d_eff_se
    # the CLI: --errors seeds and --skip reach every command and the summary
    out = tmp_path / "an"
    r = CliRunner().invoke(
        analyze,
        ["msd", *files, "--errors", "seeds", "--skip", "0.2", "-o", str(out), "--no-figures"],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output
    inputs = json.loads((out / "summary.json").read_text())["inputs"]
    assert inputs["errors"] == "seeds" and inputs["skip"] == 0.2 and inputs["n_frames"] == [130] * 6
    r = CliRunner().invoke(analyze, ["msd", files[0], "--errors", "seeds", "-o", str(out)])
    assert r.exit_code == 2 and "at least 2 files" in r.output


def test_analyze_sweep_dir_pools_seeds_and_fits_each_family(tmp_path):
    # A sweep folder over swimmer count (phi_v) x beta, 2 seeds each; tracers diffuse with
    # D0 + alpha phi_v (alpha = 81.3) whatever beta is. The dilute law is fitted once per
    # beta (the key that does not change phi_v), each alpha within 3 se of the truth.
    rng = np.random.default_rng(8)
    d0, alpha, L = 0.34, 81.3, 20.0
    one = 4 / 3 * math.pi / L**3
    runs = []
    for n in (0, 10, 20, 40):
        for beta in ("0.5", "-1"):
            for seed in (0, 1):
                name = f"count-{n}_beta-{beta}_seed-{seed}"
                _tracers_file(tmp_path / f"{name}.h5", rng, d0 + alpha * n * one, 200, n=100, n_swimmers=n)
                runs.append(
                    {
                        "name": name,
                        "values": {"species.squirmer.count": n, "species.squirmer.beta": float(beta)},
                        "seed": seed,
                        "path": f"{name}.h5",
                        "status": "done",
                        "wall_s": 1.0,
                    }
                )
    runs[0]["status"] = "failed"  # a failed run is left out and reported
    (tmp_path / "sweep.json").write_text(
        json.dumps(
            {
                "vary": {"species.squirmer.count": ["0", "10", "20", "40"], "species.squirmer.beta": ["0.5", "-1"]},
                "runs": runs,
            }
        )
    )
    out = tmp_path / "an"
    r = CliRunner().invoke(
        analyze, ["sweep", str(tmp_path), "-o", str(out), "--phi-max", "0.03", "--no-figures"], catch_exceptions=False
    )
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())["sweep"]
    assert len(summary["scenes"]) == 8 and summary["runs_not_complete"] == ["count-0_beta-0.5_seed-0"]
    assert [len(s["seeds"]) for s in summary["scenes"]] == [1] + [2] * 7
    fits = summary["dilute_fits"]
    assert sorted(f["shared_values"]["species.squirmer.beta"] for f in fits) == [-1.0, 0.5]
    for f in fits:
        assert f["fit"]["n_scenes"] == 4 and abs(f["fit"]["alpha"] - alpha) < 3 * f["fit"]["alpha_se"]
    header = (out / "sweep.csv").read_text().splitlines()
    assert "species.squirmer.count" in header[1] and "n_seeds" in header[1]
    r = CliRunner().invoke(analyze, ["sweep", str(tmp_path / "an"), "-o", str(out)])
    assert r.exit_code == 2 and "sweep.json" in r.output


# ----------------------------------------------------------------------------- issue 20

SETTLE = """\
[domain]
box = 10.0
grid = 16

[fluid]
viscosity = 1.0

[[species]]
name = "bead"
radius = 1.0
count = 4
force = [0.0, 0.0, {force}]
rigid = false

[steric]
enabled = false

[time]
dt = 0.05
steps = 60
seed = 1

[output]
path = "settle.h5"
every = 2

[solver]
tolerance = 1e-2
"""


def test_analyze_sweep_carries_the_trust_verdict_of_analyze_msd(tmp_path):
    """Deterministic (kT = 0) settling spheres: `analyze msd` says NOT TRUSTED (ballistic,
    drift); `analyze sweep` on the same files, as a sweep folder and as files, says the
    same: a trusted column and the warnings in sweep.csv and summary.json, on screen, and
    no dilute fit made of such points."""
    from squirmsim.scene import load_scene

    folder = tmp_path / "sw"
    folder.mkdir()
    runs = []
    for force in ("-1.0", "-2.0"):
        scene = tmp_path / f"settle{force}.toml"
        scene.write_text(SETTLE.format(force=force))
        for seed in (1, 2):
            name = f"force-{force}_seed-{seed}"
            R.run(load_scene(scene, [f"time.seed={seed}"]), path=folder / f"{name}.h5")
            runs.append({"name": name, "values": {"force": float(force)}, "seed": seed, "path": f"{name}.h5"})
            runs[-1]["status"] = "done"
    (folder / "sweep.json").write_text(json.dumps({"vary": {"force": ["-1.0", "-2.0"]}, "runs": runs}))
    files = [str(folder / r["path"]) for r in runs[:2]]
    msd = CliRunner().invoke(analyze, ["msd", *files, "-o", str(tmp_path / "m"), "--no-figures"])
    assert msd.exit_code == 0 and "NOT TRUSTED" in msd.output, msd.output
    want = json.loads((tmp_path / "m" / "summary.json").read_text())["msd"]["warnings"]
    assert len(want) >= 2 and not json.loads((tmp_path / "m" / "summary.json").read_text())["msd"]["trusted"]

    for args in ([str(folder)], files):
        out = tmp_path / f"an{len(args)}"
        r = CliRunner().invoke(analyze, ["sweep", *args, "-o", str(out)], catch_exceptions=False)
        assert r.exit_code == 0, r.output
        assert "NOT TRUSTED" in r.output and all(f"warning: {w}" in r.output for w in want), r.output
        scenes = json.loads((out / "summary.json").read_text())["sweep"]["scenes"]
        assert scenes and all(s["trusted"] is False and s["warnings"] for s in scenes)
        assert scenes[0]["warnings"] == want  # the same files, the same verdict
        lines = [ln for ln in (out / "sweep.csv").read_text().splitlines() if not ln.startswith("#")]
        header = lines[0].split(",")
        assert "trusted" in header and "warnings" in header
        assert all(",False," in ln for ln in lines[1:]) and "ballistic" in lines[1]
        assert (out / "deff_vs_phi.png").is_file() or len(args) == 1  # the folder: no phi family, no figure
    # the files: one phi_v (no swimmers), untrusted: no dilute fit, and the reason says why
    assert "not trusted, left out: phi_v = 0" in r.output


def test_dilute_fit_leaves_out_untrusted_scenes_and_says_so(tmp_path):
    """Synthetic tracers at four phi_v on the law, and one scene whose tracers drift (D_eff
    meaningless): the fit is the one of the four trusted scenes, and names the one left out."""
    from squirmsim.analysis.concentration import fit_dilute_law, sweep

    rng = np.random.default_rng(3)
    one = 4 / 3 * math.pi / 20.0**3
    files = []
    for n in (0, 10, 20, 40, 30):
        files.append(tmp_path / f"n{n}.h5")
        x = brownian(rng, 60, 200, 0.34 + 81.3 * n * one, DT, 20.0)
        if n == 30:  # a settling drift: the MSD is drift, not diffusion
            x = x + 40.0 * DT * np.arange(200)[:, None, None] * np.array([0.0, 0.0, 1.0])
        xs, p = swimmers(rng, n, 200, 1.0, DT, 20.0) if n else (None, None)
        species = {"squirmer": {"unwrapped": xs, "radius": 1.0, "swim_speed": 1.0, "beta": 0.5, "orientation": p}}
        write_trajectory(files[-1], {**(species if n else {}), "tracer": {"unwrapped": x, "radius": 0.2}}, 20.0, DT)
    points, law = sweep(files, "tracer", phi_max=0.022)
    bad = [p for p in points if not p.trusted]
    assert [round(p.phi_v / one) for p in bad] == [30] and any("drift" in w for w in bad[0].problems)
    assert law.n_scenes == 4 and law.phi_untrusted_left_out == [bad[0].phi_v]
    assert abs(law.alpha - 81.3) < 3 * law.alpha_se
    assert bad[0].fit.d_eff > 10 * (0.34 + 81.3 * bad[0].phi_v)  # what it would have put in the fit
    every = fit_dilute_law([p.phi_v for p in points], [p.fit.d_eff for p in points], [p.fit.d_eff_se for p in points])
    assert every.n_scenes == 5 and not every.phi_untrusted_left_out  # without the verdict: all five
    r = CliRunner().invoke(analyze, ["sweep", *map(str, files), "-o", str(tmp_path / "an")], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    assert f"dilute fit: warning: left out the scenes not trusted: phi_v = {bad[0].phi_v:.6g}" in r.output


def test_phi_max_allows_for_integer_swimmer_counts(tmp_path):
    """volume_fraction = 0.022 in a box of 19.5 gives 39 swimmers, phi_v = 0.02203 (as the
    shipped 2.2 % scene's 64 give 0.02203): --phi-max 0.022 includes it; a scene beyond it
    is left out by name."""
    from squirmsim.analysis.concentration import dilute_selection, fit_dilute_law, sweep

    L = 19.5
    one = 4 / 3 * math.pi / L**3
    assert round(0.022 / one) == 39 and 39 * one > 0.022
    rng = np.random.default_rng(6)
    files = []
    for n in (0, 10, 20, 39, 60):
        files.append(tmp_path / f"n{n}.h5")
        x = brownian(rng, 60, 200, 0.34 + 81.3 * n * one, DT, L)
        xs, p = swimmers(rng, max(n, 1), 200, 1.0, DT, L)
        sw = {
            "squirmer": {"unwrapped": xs[:, :n], "radius": 1.0, "swim_speed": 1.0, "beta": 0.5, "orientation": p[:, :n]}
        }
        write_trajectory(files[-1], {**(sw if n else {}), "tracer": {"unwrapped": x, "radius": 0.2}}, L, DT)
    points, law = sweep(files, "tracer", phi_max=0.022)
    assert [p.n_swimmers for p in points] == [0, 10, 20, 39, 60]
    assert law.n_scenes == 4 and law.phi_above_max == [pytest.approx(60 * one)]
    assert dilute_selection([0.02203], 0.022, [64]) and not dilute_selection([0.02203], 0.022)  # counts decide
    assert not dilute_selection([0.0224], 0.022, [64])  # more than half a swimmer over
    with pytest.raises(AnalysisError, match=r"above it, left out: phi_v = 0\.0338"):
        fit_dilute_law([0.01, 60 * one], [1.0, 2.0], [0.1, 0.1], 0.022, n_swimmers=[20, 60])
    r = CliRunner().invoke(analyze, ["sweep", *map(str, files), "-o", str(tmp_path / "an")], catch_exceptions=False)
    assert r.exit_code == 0 and f"left out: phi_v = {60 * one:.6g}" in r.output, r.output


def test_rerun_with_an_output_setting_dropped_continues_and_another_scene_is_refused_first(tmp_path):
    """A sweep of 2 values x 2 seeds made with --set output.checkpoint_every=5, one run of
    it interrupted: the command without that --set resumes the interrupted run as it was
    written (bit-identical to an uninterrupted run) and runs the others; with the --set
    back, everything is skipped (no cluster). A physics key changed: one line, exit 2,
    naming the key and the file, before anything is written (sweep.json as it was)."""
    from distributed import Client, LocalCluster

    from squirmsim.scene import load_scene

    from .test_resume import Interrupt

    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=20, every=5, checkpoint_every=7, fields_every=0))
    out = tmp_path / "sw"
    varies, sets = [("time.steps", ["20", "30"])], ["output.checkpoint_every=5"]
    prep = S.prepare(scene, varies, 2, out, sets)
    out.mkdir()
    first = prep.specs[-1]  # steps-30_seed-4, interrupted at step 12 (checkpoint of step 10 or 12)
    sc = load_scene(scene, [*sets, *first.overrides, f"time.seed={first.seed}", "solver.threads=1"])
    R.run(sc, path=first.path, progress=Interrupt(12))
    assert os.path.exists(first.path + ".ckpt")

    lines = []
    prep = S.prepare(scene, varies, 2, out, [])  # the same command without the --set
    with (
        LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        res = S.run_sweep(prep, client, threads=1, echo=lines.append)
    assert res.ok, lines
    runs = runs_by_name(out)
    assert runs[first.name]["attempts"][0]["start_step"] in (10, 12)  # resumed, not redone
    ref = tmp_path / "ref.h5"
    assert_same_file(first.path, R.run(sc, path=ref).path)  # the run as it was started: checkpoint_every = 5
    with TrajectoryFile(out / prep.specs[0].file) as t:
        assert "checkpoint_every = 7" in t.scene_text()  # new runs: the command's settings

    def no_cluster():
        raise AssertionError("a complete sweep needs no cluster")

    before = (out / "sweep.json").read_bytes()
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")}
    for again in (sets, []):
        res = S.run_sweep(S.prepare(scene, varies, 2, out, again), no_cluster, echo=lines.append)
        assert res.ok and res.record["done"] == 4, lines
        assert "4 complete, 0 to run" in lines[-2]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")} == mtimes

    before = (out / "sweep.json").read_bytes()
    r = CliRunner().invoke(
        main,
        ["sweep", str(scene), "--vary", "time.steps=20,30", "--seeds", "2", "-o", str(out)]
        + ["--set", "species.squirmer.beta=2.0"],
    )
    assert r.exit_code == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert "species.squirmer.beta = 1.0 there, 2.0 in this sweep" in r.stderr
    assert str(out / prep.specs[0].file) in r.stderr
    assert (out / "sweep.json").read_bytes() == before
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.h5")} == mtimes


@pytest.mark.parametrize("how", ["SIGTERM to the driver", "SIGINT to the process group"])
@pytest.mark.slow
def test_signal_stops_the_sweep_with_checkpoints_and_the_same_command_finishes_it(tmp_path, how):
    """SIGTERM to the driver alone (a cancelled Slurm job's driver) or SIGINT to the whole
    process group (Ctrl-C; the workers ignore it, the driver stops them): the running run
    writes a checkpoint and stops, the one line says so and how to continue, exit status
    75, no traceback, no leaked semaphores; the same command then finishes the sweep, the
    stopped run resumed from that checkpoint, every file bit-identical to a direct run."""
    scene = tmp_path / "scene.toml"
    scene.write_text(scene_text(steps=40, every=5, checkpoint_every=5, fields_every=0))
    out = tmp_path / "sw"
    args = cli("sweep", scene, "--vary", "time.steps=20,400", "--seeds", 1, "--workers", 1, "-o", out)
    proc = subprocess.Popen(
        args, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    long_run = out / "steps-400_seed-3.h5"
    try:
        _wait_for(lambda: (out / f"{long_run.name}.ckpt").exists(), 240, "a checkpoint of the long run", proc)
        if how.startswith("SIGTERM"):
            os.kill(proc.pid, signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    sig = how.split()[0]
    assert proc.returncode == 75, err
    assert "Traceback" not in err and "leaked" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"sweep: stopped by {sig}: 1/2 runs done, 1 stopped with a checkpoint, 0 not started")
    assert "run the same command again to continue" in last
    entry = runs_by_name(out)["steps-400_seed-3"]
    assert entry["status"] == "interrupted"
    stopped_at = ckpt.read(str(long_run) + ".ckpt")["step"]
    assert 0 < stopped_at < 400 and entry["attempts"][-1]["step"] == stopped_at  # stopped with its checkpoint

    r = subprocess.run(args, check=False, env=env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "1 complete, 1 to run" in r.stderr and f"(resumed at step {stopped_at})" in r.stderr
    threads = max(1, S.host_cores())
    spec = next(s for s in S.plan([("time.steps", ["20", "400"])], [3], out) if s.file == long_run.name)
    assert_same_file(long_run, reference(scene, [], spec, threads, tmp_path / "ref.h5"))
    assert sorted(p.name for p in out.iterdir()) == ["steps-20_seed-3.h5", "steps-400_seed-3.h5", "sweep.json"]


def test_a_key_added_since_a_run_at_its_default_is_no_difference():
    """A file written before steric.scaling existed (its stored scene lacks the key) resumes
    under a sweep of the same scene: the stored scene is read as this version writes it, so a
    key at its default is no difference; a real change (steric.range) still is."""
    from squirmsim.scene import parse_scene, scene_to_toml
    from squirmsim.sweep.task import scene_differences

    sc = parse_scene(scene_text())
    stored = scene_to_toml(sc)
    old = "\n".join(line for line in stored.splitlines() if not line.strip().startswith("scaling"))
    assert "scaling" not in old and "scaling" in stored
    assert scene_differences(old, sc) == []
    from squirmsim.scene import as_written_now

    assert as_written_now(old) == stored  # the key restored at its default, nothing drawn again
    other = parse_scene(scene_text(), overrides=["steric.range=1.2"])
    assert [d[0] for d in scene_differences(old, other)] == ["steric.range"]
    # and `resume` of such a file (run compares the same way)
    assert R._same_scene(old, stored) and not R._same_scene(old, scene_to_toml(other))


def test_a_key_the_method_does_not_read_is_no_difference():
    """solver.fast_width is read by the fast method alone: a full-model file written before
    the scene gained it (phi_0.toml's) resumes and is continued by a sweep of the scene
    that gives it; under method = "fast" the same change is a difference."""
    from squirmsim.scene import parse_scene, scene_to_toml
    from squirmsim.sweep.task import scene_differences

    def text(solver):
        return (
            "[domain]\nbox = 12.0\n[fluid]\nviscosity = 1.0\n[thermal]\nkT = 0.001\n"
            '[[species]]\nname = "tracer"\nradius = 0.5\ncount = 6\nrigid = false\n'
            '[time]\ndt = 0.01\nsteps = 4\nseed = 3\n[output]\npath = "run.h5"\n[solver]\n' + solver
        )

    sc = parse_scene(text("fast_width = 2.0\n"))
    assert sc.solver.method == "fcm" and sc.solver.fast_width == 2.0
    old = scene_to_toml(parse_scene(text("")))
    assert scene_differences(old, sc) == []
    assert R._same_scene(old, scene_to_toml(sc))
    fast = parse_scene(text('method = "fast"\nfast_width = 2.0\n'))
    old_fast = scene_to_toml(parse_scene(text('method = "fast"\nfast_width = 1.0\n')))
    assert [d[0] for d in scene_differences(old_fast, fast)] == ["solver.fast_width"]
    assert not R._same_scene(old_fast, scene_to_toml(fast))
