"""Batches: validation, atomic results, SIGKILL and resume, a real Dask cluster, timeouts."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from slipgen.batch import JobFileError, load_jobs, run_batch
from slipgen.cli import main

SOLVES = """
[defaults]
timeout = 300

[[jobs]]
command = "solve"
model = "nc_hopper"
gait = "HP"
[jobs.sweep]
"fix.y" = [{ys}]
"""


def write(tmp_path, text, name="jobs.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize("body,needle", [
    ('command = "fly"\nmodel = "nc_hopper"', "job 1 (fly nc_hopper): field command"),
    ('command = "solve"\nmodel = "nc_hoper"\ngait = "HP"', "field model: unknown model"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "G9"', "field gait: unknown gait 'G9'"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nset = { k_q = 1 }',
     "field set.k_q: unknown name"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nfix = { y = "high" }',
     "field fix.y: must be a number"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nset = { k_l = -2 }',
     "field set.k_l: parameter k_l=-2.0 is below"),
    ('command = "continue"\nmodel = "nc_hopper"\ngait = "HP"\nfrom = { y = 1 }',
     "field to: must name exactly one"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nmax_points = 3',
     "field max_points: unknown for command solve"),
    ('command = "optimize"\nmodel = "nc_hopper"\ngait = "G2"\nminimize = "cost_of_transport"'
     '\nfree = ["alpha_0", "alpha_0"]\nfix = { dx = 2 }', "field free.alpha_0: given more than once"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nfix = { m_b = 0.9 }',
     "field fix.m_b: a parameter, not fixable here"),
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nfix = { dy = 0 }',
     "field fix.dy: not on the apex section; allowed: "),
    ('command = "continue"\nmodel = "nc_hopper"\ngait = "HP"\nfrom = { y = 1.2 }\n'
     'to = { y = 2 }\nfix = { y = 1.3 }', "field fix.y: y is the quantity continued"),
    ('command = "continue"\nmodel = "nc_hopper"\ngait = "HP"\nfrom = { y = 1.2 }\n'
     'to = { y = 2 }\nds_near = -1', "field ds_near: must be a non-negative number"),
])
def test_bad_job_files_name_job_and_field(tmp_path, body, needle, capsys):
    f = write(tmp_path, "[[jobs]]\n" + body + "\n")
    with pytest.raises(JobFileError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        load_jobs(f)
    assert main(["batch", str(f), "--out", str(tmp_path / "out")]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "out").exists()            # nothing started


@pytest.mark.parametrize("body,needle", [
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\n[jobs.sweep]\n"fix.y" = [1.2, 1.5]'
     '\n"fix.l_thrust" = [0.2]', "job 1 (solve nc_hopper HP fix={'y': 1.2, 'l_thrust': 0.2}): "
     "field fix: gait HP needs exactly 1 --fix (got 2: y, l_thrust)"),
    ('command = "continue"\nmodel = "nc_hopper"\ngait = "HP"\nfrom = { y = 1.2 }\n'
     'to = { y = 2 }\nfix = { l_thrust = 0.2 }', "field fix: gait HP needs exactly 1 --fix "
     "(got 2: l_thrust, y); choose from y, alpha, l, dx, dalpha, dl, l_thrust, energy (the "
     "quantity continued counts as one)"),
    ('command = "continue"\nmodel = "extended_slip_hopper"\ngait = "HP"\nfrom = { k = 20 }\n'
     'to = { k = 40 }', "needs exactly 2 --fix (got 1: k)"),
])
def test_a_job_with_the_wrong_number_of_fixes_is_refused_before_any_job_runs(tmp_path, body,
                                                                            needle, capsys):
    """The count a gait takes (the shooting unknowns beyond its equations; a parameter
    continued is freed, so it takes one more) is checked for every job at load, on the
    compiled model: not as a failed job after the others have run."""
    f = write(tmp_path, "[[jobs]]\n" + body + "\n")
    with pytest.raises(JobFileError, match=re.escape(needle)):
        load_jobs(f)
    assert main(["batch", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_jobs_with_as_many_fixes_as_their_gait_takes_load(tmp_path):
    """Continuing in a parameter with one section fix, and in a section state with none and
    no cap on the step near +-1 (ds_near = 0, a non-negative option)."""
    body = """
[[jobs]]
command = "continue"
model = "extended_slip_hopper"
gait = "HP"
from = { k = 20 }
to = { k = 40 }
fix = { y = 1.2 }

[[jobs]]
command = "continue"
model = "nc_hopper"
gait = "HP"
from = { y = 1.2 }
to = { y = 2 }
ds_near = 0
"""
    jobs = load_jobs(write(tmp_path, body))
    assert len(jobs) == 2 and jobs[1].spec["ds_near"] == 0


def test_sweep_expands_cartesian_product(tmp_path):
    f = write(tmp_path, SOLVES.format(ys="1.2, 1.5") + '"set.b_l" = [0.5, 1.0, 2.0]\n')
    jobs = load_jobs(f)
    assert len(jobs) == 6 and len({j.key for j in jobs}) == 6
    assert {(j.spec["fix"]["y"], j.spec["set"]["b_l"]) for j in jobs} == \
        {(y, b) for y in (1.2, 1.5) for b in (0.5, 1.0, 2.0)}


def test_failures_recorded_rest_goes_on_and_timeout(tmp_path, capsys):
    f = write(tmp_path, SOLVES.format(ys="1.5, 30.0") + """
[[jobs]]
command = "continue"
model = "nc_hopper"
gait = "HP"
from = { y = 1.1 }
to = { y = 8 }
timeout = 0.05
""")
    code = main(["batch", str(f), "--out", str(tmp_path / "o"), "--workers", "2", "--json"])
    assert code == 1
    s = json.loads(capsys.readouterr().out)
    st = {r["index"]: r["status"] for r in s["jobs"]}
    assert st == {1: "done", 2: "failed", 3: "timeout"}
    assert "physically invalid" in s["jobs"][1]["error"]
    res_file = tmp_path / "o" / "jobs" / s["jobs"][0]["result"]
    orbit = json.loads(res_file.read_text())
    assert orbit["apex"]["y"] == 1.5 and orbit["resimulation_residual"] < 1e-8
    assert main(["floquet", str(res_file), "--json"]) == 0      # a plain orbit file
    assert json.loads(capsys.readouterr().out)["method"] == "exact"


def test_local_workers_write_results_without_fsync_and_the_batch_syncs_once(tmp_path,
                                                                           monkeypatch):
    """Workers (forked: they inherit this os.fsync) write each result without an fsync; the
    batch makes them durable with one sync of their file system at the end. Every result is
    a complete orbit file."""
    import slipgen.batch as batch

    def no_fsync(fd):
        raise OSError("fsync in a worker")

    flushed = []
    monkeypatch.setattr(os, "fsync", no_fsync)
    monkeypatch.setattr(batch, "_flush", lambda d: flushed.append(d))
    jobs = load_jobs(write(tmp_path, SOLVES.format(ys="1.3, 1.6, 1.9")))
    s = run_batch(jobs, tmp_path / "o", workers=2, progress=False)
    assert s["counts"]["done"] == 3 and flushed == [tmp_path / "o" / "jobs"]
    for r in s["jobs"]:
        orbit = json.loads((tmp_path / "o" / "jobs" / r["result"]).read_text())
        assert orbit["status"] == "done" and orbit["resimulation_residual"] < 1e-8


def test_sigkill_then_resume_runs_every_job_exactly_once(tmp_path):
    ys = [round(1.2 + 0.05 * k, 2) for k in range(30)]
    f = write(tmp_path, SOLVES.format(ys=", ".join(map(str, ys))))
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "slipgen.cli", "batch", str(f), "--out", str(out),
           "--workers", "1", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline:
        done = list((out / "jobs").glob("*.json")) if (out / "jobs").exists() else []
        if len(done) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").glob("*.json")}
    assert 3 <= len(first) < 30
    for p in (out / "jobs").glob("*.json"):
        json.loads(p.read_text())                    # every file written is whole
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["counts"]["done"] == 30 and s["counts"]["skipped"] == len(first)
    files = sorted(p.name for p in (out / "jobs").iterdir())
    assert len(files) == 30                          # one result per job, no second copies
    assert {p: (out / "jobs" / p).stat().st_mtime_ns for p in first} == first
    ys_done = sorted(json.loads((out / "jobs" / p).read_text())["apex"]["y"] for p in files)
    assert ys_done == ys
    assert not [p for p in out.rglob("*") if p.name.startswith(".") and p.suffix != ".lock"]


def test_dask_local_cluster_matches_local_run(tmp_path):
    distributed = pytest.importorskip("distributed")
    f = write(tmp_path, SOLVES.format(ys="1.3, 1.6, 1.9"))
    jobs = load_jobs(f)
    local = run_batch(jobs, tmp_path / "local", workers=1, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = run_batch(jobs, tmp_path / "dask", scheduler=cluster.scheduler_address,
                           progress=False)
    assert remote["counts"]["done"] == 3

    def thrusts(root, summary):
        return [json.loads((root / "jobs" / r["result"]).read_text())["controls"]["l_thrust"]
                for r in summary["jobs"]]

    a = thrusts(tmp_path / "local", local)
    b = thrusts(tmp_path / "dask", remote)
    # the same orbits to the solver's tolerance (residual < 1e-10): local workers start Newton
    # from the parent's warm Jacobian, Dask workers from a fresh one
    assert a == pytest.approx(b, abs=1e-9)


def test_unreachable_scheduler_is_a_clear_error(tmp_path, capsys):
    f = write(tmp_path, SOLVES.format(ys="1.3"))
    assert main(["batch", str(f), "--out", str(tmp_path / "o"), "--scheduler",
                 "tcp://127.0.0.1:9"]) == 2
    assert "cannot reach the dask scheduler" in capsys.readouterr().err


def test_an_atlas_job_starts_families_from_its_start_orbits(compiled, tmp_path):
    """An atlas job's start = [orbit files] (relative to the job file) does what `atlas
    --start` does: the walking orbit's family (W, no flight phase) is in the atlas beside the
    in-place family. Its key holds the file's contents (an edited orbit is another job); a
    missing file or another model's orbit is refused before anything runs, naming the field."""
    import numpy as np

    from slipgen.io import write_json
    from slipgen.orbit import apex_state, orbit_solver, solve_gait

    cm = compiled("extended_slip_biped")
    m = cm.model
    walk = orbit_solver(cm, "events:TD_L LO_R Apex swap")
    p = np.array(m.param_vector(), float)
    prob, w0 = walk.from_state(apex_state(m, {"y": 0.97, "dx": 0.3, "dalpha_L": 1.1}, p), p)
    write_json(tmp_path / "walk.json", walk.solve(w0, prob, p, {"dx": 0.3}).to_dict())
    job = ('[[jobs]]\ncommand = "atlas"\nmodel = "extended_slip_biped"\ngait = "HP"\n'
           'depth = 0\ny_min = 1.05\ny_max = 1.1\nmax_points = 3\nbranch_points = 4\n'
           'start = ["{f}"]\n')
    jobs = load_jobs(write(tmp_path, job.format(f="walk.json")))
    assert jobs[0].spec["start"] == [str(tmp_path / "walk.json")]
    s = run_batch(jobs, tmp_path / "out", workers=1, progress=False)
    assert s["counts"]["done"] == 1
    res = json.loads((tmp_path / "out" / "jobs" / jobs[0].filename).read_text())
    fams = {r["name"]: r for r in res["summary"]["branches"]}
    walking = [r for r in fams.values() if r["parent"] == "seed"]
    assert len(walking) == 1 and walking[0]["name"].startswith("W")
    assert any(r["pattern"] == "HP" for r in fams.values())
    key = jobs[0].key
    (tmp_path / "walk.json").write_text((tmp_path / "walk.json").read_text() + "\n")
    assert load_jobs(tmp_path / "jobs.toml")[0].key != key
    with pytest.raises(JobFileError, match=r"field start: no such file"):
        load_jobs(write(tmp_path, job.format(f="nowhere.json"), "bad.toml"))
    write_json(tmp_path / "hop.json", solve_gait(compiled("nc_hopper"), "HP", {"y": 1.5}).to_dict())
    with pytest.raises(JobFileError, match=r"field start: .*orbit of model nc_hopper"):
        load_jobs(write(tmp_path, job.format(f="hop.json"), "bad2.toml"))


def test_start_orbits_from_a_sweep_are_found_beside_the_job_file(compiled, tmp_path,
                                                                  monkeypatch):
    """A sweep over an atlas job's start lists resolves each file against the job file's
    directory (not the working directory), as the plain field does; a file that is not UTF-8
    text is refused by name, without a traceback."""
    from slipgen.io import write_json
    from slipgen.orbit import solve_gait

    (tmp_path / "jobs").mkdir()
    write_json(tmp_path / "jobs" / "rp.json",
               solve_gait(compiled("extended_slip_biped"), "RP").to_dict())
    (tmp_path / "jobs" / "bin.json").write_bytes(b"\xff\xfe{}")
    job = ('[[jobs]]\ncommand = "atlas"\nmodel = "extended_slip_biped"\ngait = "HP"\n'
           '[jobs.sweep]\nstart = [{lists}]\n')
    monkeypatch.chdir(tmp_path)                 # not the job file's directory
    jobs = load_jobs(write(tmp_path / "jobs", job.format(lists='["rp.json"], []')))
    assert [j.spec["start"] for j in jobs] == [[str(tmp_path / "jobs" / "rp.json")], []]
    with pytest.raises(JobFileError, match=r"field start: .*bin.json is not valid JSON "
                                           r"\(not UTF-8 text\)"):
        load_jobs(write(tmp_path / "jobs", job.format(lists='["bin.json"]'), "bad.toml"))
