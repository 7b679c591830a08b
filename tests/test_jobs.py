"""Jobs: a TOML batch job and the equivalent command line run one recipe with one set of
defaults, so their result files are equal (timings, paths and the job record aside)."""
import json

import pytest

from slipgen import jobs
from slipgen.batch import EXTRA, load_jobs
from slipgen.cli import main

VOLATILE = {"time_s", "points_per_second", "command", "job", "status", "timings_s"}


def _strip(d):
    if isinstance(d, dict):
        return {k: _strip(v) for k, v in d.items() if k not in VOLATILE}
    if isinstance(d, list):
        return [_strip(v) for v in d]
    return d


def _batch_result(tmp_path, body):
    f = tmp_path / "jobs.toml"
    f.write_text(body)
    out = tmp_path / "batch"
    assert main(["batch", str(f), "--out", str(out), "--workers", "1", "--json"]) == 0
    (res,) = (out / "jobs").glob("*.json")
    return json.loads(res.read_text())


@pytest.mark.parametrize("toml,argv", [
    ('command = "solve"\nmodel = "nc_hopper"\ngait = "HP"\nfix = { y = 1.5 }\n',
     ["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5"]),
    ('command = "continue"\nmodel = "nc_hopper"\ngait = "HP"\nfrom = { y = 1.3 }\n'
     'to = { y = 1.45 }\nmax_points = 12\n',
     ["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.3", "--to", "y=1.45",
      "--max-points", "12", "--quiet"]),
])
def test_batch_job_and_command_line_write_equal_results(tmp_path, capsys, toml, argv):
    batch = _batch_result(tmp_path, "[[jobs]]\n" + toml)
    out = tmp_path / "cli.json"
    assert main(argv + ["--out", str(out), "--json"]) == 0
    capsys.readouterr()
    cli = json.loads(out.read_text())
    assert batch["status"] == "done"
    assert _strip(batch) == _strip(cli)
    assert cli["schema"] in ("slipgen.orbit/1", "slipgen.branch/1")


def test_job_fields_are_the_recipe_defaults():
    for cmd, d in jobs.DEFAULTS.items():
        assert set(jobs.option_fields(cmd)) <= EXTRA[cmd]
        assert jobs.options(cmd, {}) == d
    assert jobs.ATLAS.max_points == 400                  # one default for cli, batch, library
    from slipgen.atlas import build_atlas
    import inspect
    assert inspect.signature(build_atlas).parameters["max_points"].default == 400


def test_job_option_types_are_checked(tmp_path):
    f = tmp_path / "j.toml"
    f.write_text('[[jobs]]\ncommand = "solve"\nmodel = "nc_hopper"\ngait = "HP"\n'
                 'floquet = "yes"\n')
    with pytest.raises(Exception, match="field floquet: must be true or false"):
        load_jobs(f)
