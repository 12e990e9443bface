"""The runner end to end: shipped scenarios, their logs, determinism, delay, failures."""

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

import oracle
from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import DEFAULT_DISPLAY_STEP_NS, load_scenario, shipped_scenarios
from logread import counted_messages, outcome_record, read_log

REPO = Path(__file__).resolve().parent.parent


def run(name, tmp_path, overrides=(), fmu_dir=None, out="run.mcap"):
    scenario = load_scenario(name, list(overrides), fmu_dir=fmu_dir)
    return scenario, run_scenario(scenario, RunOptions(output=tmp_path / out))


@pytest.mark.parametrize("name", list(shipped_scenarios()))
def test_shipped_scenario_completes_with_a_full_log(paper_logs, name):
    scenario, summary, log = paper_logs[name]
    assert summary.outcome == "complete"
    assert summary.log_path.name == f"{name}.mcap" and summary.log_path.exists()
    system = scenario.system
    for inst in system.instances:
        topic = f"/{inst.name}"
        expected = (system.stop_ns - system.start_ns) // inst.step_ns + 1
        # a message per display step of points (20 ms: 20 of a 1 ms instance), the last one shorter
        rows = max(1, (scenario.log.display_step_ns or DEFAULT_DISPLAY_STEP_NS) // inst.step_ns)
        assert log.summary_counts[topic] == -(-expected // rows), topic
        channel = log.channels[topic]
        times = channel.times_ns
        assert len(times) == expected
        assert (np.diff(times) > 0).all(), f"{topic}: log times not increasing"
        assert times[0] == 0 and times[-1] == (expected - 1) * inst.step_ns
        # every output, input and local of the FMU appears in every message (a column is had only
        # if every message holds its field)
        md = scenario.model_descriptions[inst.name]
        for v in md.modelVariables:
            if v.causality in ("output", "input", "local"):
                key, _, idx = v.name.partition("[")
                assert key in channel.fields, f"{topic} lacks {v.name}"
                column = channel.array(key)
                assert len(column) == expected
                if idx:
                    assert column.ndim == 2 and column.shape[1] >= int(idx[:-1])
    assert log.metadata["outcome"]["outcome"] == "complete"
    for record in ("scenario", "parameters", "fmus", "run", "foxglove"):
        assert record in log.metadata
    # the Foxglove topics: as many messages as their metadata record promises, full length too
    for topic, info in log.metadata["foxglove"].items():
        if topic.startswith("/"):
            assert log.summary_counts[topic] == json.loads(info)["expected_count"], topic


def test_metadata_records_the_run(paper_logs):
    scenario, _, log = paper_logs["tracking-compensated"]
    meta = log.metadata
    assert meta["run"]["algorithm"] == "gauss-seidel"
    assert int(meta["run"]["base_step_ns"]) == 1_000_000
    params = json.loads(meta["parameters"]["visual_controller"])
    assert params["lambda[2]"] == 610.0 and params["alpha_hat0"] == 902.0   # set and default values
    assert json.loads(meta["scenario"]["as_run"])["name"] == "tracking-compensated"
    assert all("sha256:" in v for v in meta["fmus"].values())


def test_summary_error_matches_the_logged_error(paper_logs):
    _, summary, log = paper_logs["tracking-kinematic"]
    e = log.channels["/visual_controller"].array("e")
    norms = np.linalg.norm(e, axis=1)
    assert summary.final_error_px == pytest.approx(norms[-1], rel=1e-12)
    assert summary.rms_error_px == pytest.approx(math.sqrt(np.mean(norms ** 2)), rel=1e-9)


def test_paper_ordering_of_tracking_errors(paper_logs):
    """Compensation restores tracking that the kinematic controller alone loses (spec 5, claims 3-4)."""
    final = {n: paper_logs[n][1].final_error_px for n in ("tracking-kinematic", "tracking-dynamic",
                                                          "tracking-compensated")}
    assert final["tracking-kinematic"] < 2.0
    assert final["tracking-compensated"] < 2.0
    assert final["tracking-dynamic"] > 20 * final["tracking-compensated"]


def test_same_scenario_twice_gives_identical_payloads(fmu_dir, tmp_path):
    overrides = ["stop_time=0.5", "camera.noise_std=0.3"]
    scenario, a = run("tracking-kinematic", tmp_path, overrides, fmu_dir, "a.mcap")
    _, b = run("tracking-kinematic", tmp_path, overrides, fmu_dir, "b.mcap")
    assert a.outcome == b.outcome == "complete"
    log = read_log(a.log_path)
    ra, rb = log["raw"], read_log(b.log_path)["raw"]
    assert ra == rb    # every channel, the Foxglove topics too
    assert sum(log["points"].values()) == 5 * 501 and len(log["points"]) == 5
    assert len(log["messages"]["/cosim/status"]) == 2     # the status at the start and the end
    # and the seed matters
    _, c = run("tracking-kinematic", tmp_path, overrides + ["seed=7"], fmu_dir, "c.mcap")
    assert read_log(c.log_path)["raw"] != ra


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_camera_delay_is_exactly_n_frames_in_the_log(fmu_dir, tmp_path, delay):
    _, summary = run("tracking-kinematic", tmp_path, ["stop_time=0.3", f"camera.delay_frames={delay}"], fmu_dir)
    log = read_log(summary.log_path)
    x = np.array([m["x"] for _, m in log["messages"]["/plant"]])
    s = np.array([m["s"] for _, m in log["messages"]["/camera"]])
    projected = np.array([oracle.project(p) for p in x])
    for k in range(len(s)):
        np.testing.assert_allclose(s[k], projected[max(k - delay, 0)], rtol=0, atol=1e-9)
    if delay:   # and not one frame less
        assert np.abs(s[delay + 5] - projected[6]).max() > 1e-3


def test_fmu_failure_mid_run_leaves_a_readable_log_marked_failed(fmu_dir, tmp_path):
    # a camera just above the tool's path: the tool passes behind it about 0.25 s in
    _, summary = run("positioning-kinematic", tmp_path, ["camera.t_c=[0.5, -0.15, 0.42]"], fmu_dir)
    assert summary.outcome == "failed"
    assert summary.result.failed_instance == "camera"
    assert 0 < summary.result.end_ns < 1_000_000_000
    assert summary.log_path.name == "run.mcap.partial" and not (tmp_path / "run.mcap").exists()
    log = read_log(summary.log_path)
    outcome = log["metadata"]["outcome"]
    assert outcome["outcome"] == "failed" and outcome["failed_instance"] == "camera"
    assert any("depth" in m for m in json.loads(outcome["fmu_messages"]))
    status = log["messages"]["/cosim/status"]
    assert status[-1][1]["level"] == "error" and "camera" in status[-1][1]["message"]
    # the failing tick is not logged: points 0 .. end - 1 ms are
    assert log["points"]["/plant"] == summary.result.end_ns // 1_000_000


def _cli(*args, cwd=REPO, **kw):
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, "SCARA_COSIM_FMU_DIR": str(kw.pop("fmu_dir"))}, **kw)


def test_cli_run_prints_the_summary(fmu_dir, tmp_path):
    out = tmp_path / "cli.mcap"
    r = _cli("run", "positioning-kinematic", "--set", "stop_time=0.2", "--out", str(out), fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    for label in ("simulated time", "wall time", "real-time factor", "final |e|", "RMS |e|", str(out)):
        assert label in r.stdout
    assert out.exists() and r.stderr == ""


def test_cli_fmu_failure_exits_1_without_traceback(fmu_dir, tmp_path):
    r = _cli("run", "positioning-kinematic", "--set", "camera.t_c=[0.5,-0.15,0.42]", "--out",
             str(tmp_path / "f.mcap"), fmu_dir=fmu_dir)
    assert r.returncode == 1
    assert "Traceback" not in r.stderr and "depth" in r.stderr and "camera" in r.stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_ctrl_c_finishes_the_log_as_partial(fmu_dir, tmp_path, signum):
    """Ctrl-C (and SIGTERM, SIGHUP) once the run is under way: exit 128 + the signal, and a complete,
    indexed .partial log marked interrupted that holds every message its outcome record counts."""
    out = tmp_path / "int.mcap"
    env = {**os.environ, "SCARA_COSIM_FMU_DIR": str(fmu_dir)}
    # default dispositions in the child: a shell without job control starts background jobs (such as
    # this test session) with SIGINT ignored, and an ignored signal stays ignored, by design
    defaults = lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)]
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", "positioning-dynamic", "--progress-lines",
                             "--out", str(out)], preexec_fn=defaults,
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # wait for the run to be under way: its second progress line (t = 0.5 s)
        lines = []
        while len([x for x in lines if x.startswith("progress ")]) < 2:
            line = proc.stderr.readline()
            assert line, f"the run ended before it reported progress: {''.join(lines)}"
            lines.append(line)
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signum, stderr
    assert "Traceback" not in stderr and not out.exists()
    partial = tmp_path / "int.mcap.partial"
    outcome = outcome_record(partial)
    assert outcome["outcome"] == "interrupted" and signum.name in outcome["error"]
    assert f"interrupted (interrupted by {signum.name}" in stdout
    claimed = {t: n for t, n in json.loads(outcome["message_counts"]).items() if n}
    assert counted_messages(partial) == claimed
    assert 25 <= claimed["/plant"] < 3001          # blocks of 20 points: 0.5 s at least, not the whole run


def test_master_jacobi_runs_the_paper_system(fmu_dir, tmp_path):
    """Jacobi adds one step per connection (positioning: the tracking gains do not survive that)."""
    # no Foxglove topics: only the instances' channels are looked at
    _, summary = run("positioning-kinematic", tmp_path, ["algorithm=jacobi", "stop_time=3", "log.foxglove=false"],
                     fmu_dir)
    log = read_log(summary.log_path)
    assert log["metadata"]["run"]["algorithm"] == "jacobi"
    x = np.array([m["x"] for _, m in log["messages"]["/plant"]])
    cam_in = np.array([m["p"] for _, m in log["messages"]["/camera"]])
    vc_s = np.array([m["s"] for _, m in log["messages"]["/visual_controller"]])
    cam_s = np.array([m["s"] for _, m in log["messages"]["/camera"]])
    # the plant has no feedthrough: the camera is set to x(t); the controller sees the camera's s(t - h)
    np.testing.assert_array_equal(cam_in[1:], x[1:])
    np.testing.assert_allclose(vc_s[2:], cam_s[1:-1], atol=1e-9)
    assert summary.outcome == "complete" and summary.final_error_px < 1e-3


def test_parameter_the_fmu_rejects_fails_cleanly_at_initialization(fmu_dir, tmp_path):
    # alpha's lower bound is exclusive: the model description's min admits 0, the FMU does not
    _, summary = run("positioning-kinematic", tmp_path, ["camera.alpha=0"], fmu_dir)
    assert summary.outcome == "failed" and summary.result.failed_instance == "camera"
    assert "setting parameter alpha" in summary.result.error
    assert any("alpha" in m and "must be >" in m for m in summary.result.messages)
    assert summary.result.end_ns == 0


@pytest.mark.parametrize("step", ["-0.1", "nan", "inf"])
def test_a_live_image_step_that_is_not_a_duration_is_one_line_before_anything_runs(step, capsys, tmp_path):
    from cosim import cli
    out = tmp_path / "x.mcap"
    assert cli.main(["run", "positioning-kinematic", "--live-image-step", step, "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"scara-cosim: error: --live-image-step {float(step)}") and \
        "positive number of seconds" in err[0]
    assert not out.exists() and not out.with_name("x.mcap.partial").exists()


@pytest.mark.parametrize("given, expected", [([], {}), (["--live-image-step", "0.5"], {"image_step_ns": 500_000_000}),
                                             (["--live-image-step", "0"], {"image_step_ns": 0})])
def test_the_live_image_step_reaches_the_live_server(given, expected, monkeypatch, capsys, tmp_path):
    """The server is given what the option says (nothing: its own default); it refuses here, so nothing runs."""
    from cosim import cli
    from cosim.record import live
    seen = []

    class Refusing:
        def __init__(self, port, **kwargs):
            seen.append((port, kwargs))
            raise live.LiveError("stand-in: not serving")
    monkeypatch.setattr(live, "LiveServer", Refusing)
    assert cli.main(["run", "positioning-kinematic", "--live", "0", *given, "--out", str(tmp_path / "x.mcap")]) == 2
    assert seen == [(0, expected)] and "stand-in: not serving" in capsys.readouterr().err
