"""Faults and hostile input around output files (issue "Faults and hostile input", items 1-3).

Concurrent runs never share a log: a ``.partial`` is created exclusively, the final name is given
by a link that fails if the name exists, so a run whose output is taken fails before simulating
with one line (exit 2). A scenario's output stays in the logs folder. A SIGKILLed run loses less
than 0.1 s of simulated time, and ``recover`` turns what is left into a finished log.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.errors import ScenarioError
from cosim.record.files import OutputTaken, create_exclusive, publish, write_new
from cosim.run import default_log_path
from cosim.system.scenario import load_scenario
from logread import counted_messages, outcome_record, read_log

# many concurrent runs, a SIGKILLed run and its recovery: subprocesses each; CI runs them (slow)
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SHORT = ["--set", "stop_time=0.2", "--no-foxglove"]
PLANT_POINTS = 201   # /plant points of a complete 0.2 s run (1 ms steps, both ends), 20 a message


def _env(fmu_dir, **extra):
    return {**os.environ, "SCARA_COSIM_FMU_DIR": str(fmu_dir), **extra}


def _cli(fmu_dir, *args, cwd=REPO, **kw):
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True, text=True,
                          env=_env(fmu_dir), **kw)


def _start(fmu_dir, args, cwd, env=None):
    return subprocess.Popen([sys.executable, "-m", "cosim", "run", *args], cwd=cwd, env=env or _env(fmu_dir),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _own_complete_log(path: Path) -> None:
    """A complete log of one short run: its outcome counts what the file holds, one run's worth."""
    outcome = outcome_record(path)
    assert outcome["outcome"] == "complete"
    claimed = {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
    assert counted_messages(path) == claimed and claimed["/plant"] == -(-PLANT_POINTS // 20), (path, claimed)
    assert read_log(path)["points"]["/plant"] == PLANT_POINTS


def _refused_before_simulating(stdout: str, stderr: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "exists already" in lines[0], stderr
    assert "simulated time" not in stdout and "Traceback" not in stderr


def test_eight_runs_with_one_out_give_one_log(fmu_dir, tmp_path):
    out = tmp_path / "same.mcap"
    procs = [_start(fmu_dir, ["positioning-kinematic", *SHORT, "--out", str(out)], tmp_path) for _ in range(8)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    ok = [r for r in results if r[0] == 0]
    assert len(ok) == 1, results
    for code, stdout, stderr in results:
        if code != 0:
            assert code == 2
            _refused_before_simulating(stdout, stderr)
    _own_complete_log(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["same.mcap"]


def test_eight_runs_with_default_names_give_eight_logs(fmu_dir, tmp_path):
    procs = [_start(fmu_dir, ["positioning-kinematic", *SHORT], tmp_path) for _ in range(8)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    assert all(code == 0 for code, _, _ in results), results
    logs = sorted((tmp_path / "logs").iterdir())
    assert len(logs) == 8 and all(p.suffix == ".mcap" for p in logs), logs
    for p in logs:
        _own_complete_log(p)


def test_a_taken_output_fails_before_simulating_unless_force(fmu_dir, tmp_path):
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"precious")
    r = _cli(fmu_dir, "run", "positioning-kinematic", *SHORT, "--out", str(out))
    assert r.returncode == 2
    _refused_before_simulating(r.stdout, r.stderr)
    assert out.read_bytes() == b"precious" and not (tmp_path / "taken.mcap.partial").exists()
    r = _cli(fmu_dir, "run", "positioning-kinematic", *SHORT, "--out", str(out), "--force")
    assert r.returncode == 0, r.stderr
    _own_complete_log(out)


def test_a_symlink_at_the_partial_is_not_followed(fmu_dir, tmp_path):
    victim = tmp_path / "victim"
    victim.write_bytes(b"precious")
    out = tmp_path / "log.mcap"
    (tmp_path / "log.mcap.partial").symlink_to(victim)
    r = _cli(fmu_dir, "run", "positioning-kinematic", *SHORT, "--out", str(out), "--force")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert victim.read_bytes() == b"precious" and not out.exists()


def test_exclusive_files_unit(tmp_path):
    a = tmp_path / "a"
    with create_exclusive(a) as f:
        f.write(b"1")
    with pytest.raises(OutputTaken):
        create_exclusive(a)
    b = tmp_path / "b"
    b.write_bytes(b"old")
    with pytest.raises(OutputTaken):
        publish(a, b)
    assert b.read_bytes() == b"old" and a.exists()
    publish(a, b, force=True)
    assert b.read_bytes() == b"1" and not a.exists()
    write_new(tmp_path / "c", b"x")
    with pytest.raises(OutputTaken):
        write_new(tmp_path / "c", b"y")
    write_new(tmp_path / "c", b"y", force=True)
    assert (tmp_path / "c").read_bytes() == b"y" and not (tmp_path / "c.partial").exists()


def test_validate_json_and_export_refuse_to_overwrite(fmu_dir, tmp_path):
    out = tmp_path / "v.mcap"
    assert _cli(fmu_dir, "run", "positioning-kinematic", *SHORT, "--out", str(out)).returncode == 0
    report = tmp_path / "report.json"
    report.write_text("mine")
    r = _cli(fmu_dir, "validate", str(out), "--json", str(report))
    assert r.returncode == 2 and report.read_text() == "mine" and "exists already" in r.stderr
    r = _cli(fmu_dir, "validate", str(out), "--json", str(report), "--force")
    assert r.returncode in (0, 1) and json.loads(report.read_text())
    ssp = tmp_path / "x.ssp"
    ssp.write_text("mine")
    r = _cli(fmu_dir, "export", "positioning-kinematic", "--ssp", str(ssp))
    assert r.returncode == 2 and ssp.read_text() == "mine" and "exists already" in r.stderr
    r = _cli(fmu_dir, "export", "positioning-kinematic", "--ssp", str(ssp), "--force")
    assert r.returncode == 0 and ssp.read_bytes()[:2] == b"PK" and not (tmp_path / "x.ssp.partial").exists()


# --- confinement --------------------------------------------------------------------------------

@pytest.mark.parametrize("override, key", [
    ("output=/tmp/x.mcap", "absolute"), ("output=../x.mcap", "leaves"), ("output=a/../../x.mcap", "leaves"),
    ("output={name.__class__}.mcap", "{name.__class__}"), ("output={nope}.mcap", "{nope}"),
    ("output={0}.mcap", "{0}"), ("output={", "malformed"), ('output=""', "empty"),
    ("output={name!r}.mcap", "{name!r}"), ("output={utc:>99}.mcap", "{utc:>99}"),
    ("name=../../x", "path separators"), ("name=a/b", "path separators"),
])
def test_hostile_output_templates_and_names_are_one_line(override, key, fmu_dir):
    # the file's other problems are looked for too (parameters against the FMUs): the FMUs are built
    with pytest.raises(ScenarioError) as err:
        load_scenario("positioning-kinematic", [override], fmu_dir=fmu_dir)
    assert key in str(err.value) and "\n" not in str(err.value)


def test_the_cli_reports_a_bad_template_in_one_line(fmu_dir, tmp_path):
    r = _cli(fmu_dir, "run", "positioning-kinematic", "--set", "output={name.__class__}")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "output" in r.stderr


def test_a_symlinked_folder_in_the_logs_folder_is_refused(fmu_dir, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "sub").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    scenario = load_scenario("positioning-kinematic", ["output=sub/{name}.mcap"], fmu_dir=fmu_dir)
    with pytest.raises(ScenarioError, match="out of the logs folder"):
        default_log_path(scenario, logs)
    fine = load_scenario("positioning-kinematic", ["output=runs/{name}-{utc}-{pid}.mcap"], fmu_dir=fmu_dir)
    path = default_log_path(fine, logs)
    assert path.parent == logs / "runs" and str(os.getpid()) in path.name


def _progress_then(proc, n_lines: int) -> float:
    """Wait for the run's `n_lines`-th progress line; the simulated time it reports."""
    seen = []
    while len(seen) < n_lines:
        line = proc.stderr.readline()
        assert line, f"the run ended before it reported progress: {seen}"
        if line.startswith("progress "):
            seen.append(float(line.split()[3]))
    return seen[-1]


def test_sigterm_leaves_no_temporary_folder(fmu_dir, tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    defaults = lambda: signal.signal(signal.SIGTERM, signal.SIG_DFL)
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", "positioning-kinematic", "--progress-lines",
                             "--no-foxglove", "--out", str(tmp_path / "t.mcap")], cwd=tmp_path, preexec_fn=defaults,
                            env=_env(fmu_dir, TMPDIR=str(tmp)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        _progress_then(proc, 1)
        assert list(tmp.glob("scara-cosim-*")), "the run extracts its FMUs under TMPDIR"
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM
    assert not list(tmp.glob("scara-cosim-*"))


def test_sigkill_loses_less_than_0_1_s_and_recover_makes_a_log(fmu_dir, tmp_path):
    out = tmp_path / "k.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", "positioning-dynamic", "--progress-lines",
                             "--out", str(out)], cwd=tmp_path, env=_env(fmu_dir),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        reported = _progress_then(proc, 3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        proc.kill()
    partial = tmp_path / "k.mcap.partial"
    r = _cli(fmu_dir, "recover", str(partial))
    assert r.returncode == 0, r.stderr
    recovered = tmp_path / "k.recovered.mcap"
    outcome = outcome_record(recovered)
    assert outcome["outcome"] == "killed"
    end_s = int(outcome["end_ns"]) / 1e9
    # the run had logged t = `reported` before the kill: at most 0.1 s (+ one 1 ms step) of it is lost
    assert end_s >= reported - 0.1 - 0.001, (end_s, reported)
    counts = counted_messages(recovered)
    assert counts == {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
    assert read_log(recovered)["points"]["/plant"] >= round(end_s * 1000)
    # recover never replaces its output
    again = _cli(fmu_dir, "recover", str(partial))
    assert again.returncode == 2 and "exists already" in again.stderr
    v = _cli(fmu_dir, "validate", str(recovered))
    assert v.returncode == 1 and "killed at t = " in v.stdout, v.stdout + v.stderr
    # the recovered file is whole: written with both section CRCs, every one valid
    readable = next(line for line in v.stdout.splitlines() if line.startswith("readable "))
    assert readable.endswith("PASS"), v.stdout
