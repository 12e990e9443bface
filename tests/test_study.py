"""Studies: a study file runs one row per run, the same on Dask as in-process, resumably, and bad input
stops it before anything runs."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.cli import main
from cosim.record.reader import read_log
from cosim.study import StudyOptions, read_study, run_study
from cosim.study import execute
from cosim.study.spec import design_rows
from cosim.runtime.protocols import Chunk

REPO = Path(__file__).resolve().parents[1]

SMALL = """
scenario = "positioning-kinematic"
set = ["stop_time=0.3", "log.foxglove=false"]
[factors]
"camera.delay_frames" = [0, 2]
lambda = {keys = ["visual_controller.lambda[1]", "visual_controller.lambda[2]", "visual_controller.lambda[3]"], levels = [10.0, 100.0, 1500.0]}
[metrics]
window_s = 0.1
"""

VARYING = ["wall_time_s", "worker_pid"]


def write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def in_process_table(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    result = run_study(write(tmp, SMALL), StudyOptions(out=tmp / "out", in_process=True))
    return result


def test_a_grid_study_has_one_row_per_combination_with_its_factors_and_metrics(in_process_table):
    t = in_process_table.table
    assert len(t) == 6 and list(t["index"]) == list(range(6))
    assert sorted(set(zip(t["factor:camera.delay_frames"], t["factor:lambda"]))) == \
        sorted((d, lam) for d in (0, 2) for lam in (10.0, 100.0, 1500.0))
    assert (in_process_table.out / "table.parquet").is_file()
    assert len(list((in_process_table.out / "parts").glob("*.parquet"))) == 6
    stable = t[t["factor:lambda"] == 100.0]
    assert (stable["outcome"] == "complete").all() and not stable["diverged"].any()
    assert (stable["time_to_px_s"] < 0.1).all()
    # lambda T = 1.5 with a 2-frame delay (or beyond the camera's view): a row with its error, not a lost task
    wild = t[(t["factor:lambda"] == 1500.0)]
    assert wild["diverged"].all() and wild["error"].notna().all()


@pytest.mark.slow
@pytest.mark.parametrize("batch", [None, 4])
def test_a_dask_cluster_of_two_workers_gives_the_in_process_table(in_process_table, tmp_path, batch):
    result = run_study(write(tmp_path, SMALL), StudyOptions(out=tmp_path / "out", workers=2, batch=batch))
    a, b = in_process_table.table.drop(columns=VARYING), result.table.drop(columns=VARYING)
    pd.testing.assert_frame_equal(a, b)
    assert result.table["worker_pid"].nunique() >= 1 and os.getpid() not in set(result.table["worker_pid"])


def test_rerunning_a_study_runs_nothing_already_in_its_table(in_process_table, monkeypatch):
    calls = []
    original = execute.run_row
    monkeypatch.setattr(execute, "run_row", lambda *a: calls.append(a) or original(*a))
    again = run_study(in_process_table.out.parent / "study.toml",
                      StudyOptions(out=in_process_table.out, in_process=True))
    assert calls == [] and again.skipped == 6 and again.computed == 0
    pd.testing.assert_frame_equal(again.table, in_process_table.table)


def test_a_partly_done_study_runs_only_the_missing_rows(tmp_path, monkeypatch):
    study = write(tmp_path, SMALL)
    first = run_study(study, StudyOptions(out=tmp_path / "out", in_process=True))
    for key in first.table["key"][:2]:
        (tmp_path / "out" / "parts" / f"{key}.parquet").unlink()
    calls = []
    original = execute.run_row
    monkeypatch.setattr(execute, "run_row", lambda *a: calls.append(a[1].key) or original(*a))
    again = run_study(study, StudyOptions(out=tmp_path / "out", in_process=True))
    assert sorted(calls) == sorted(first.table["key"][:2]) and len(again.table) == 6


def test_the_metrics_agree_with_the_runs_log(tmp_path):
    text = SMALL.replace('"camera.delay_frames" = [0, 2]', '"camera.delay_frames" = [1]').replace(
        "levels = [10.0, 100.0, 1500.0]", "levels = [10.0]")
    result = run_study(write(tmp_path, text), StudyOptions(out=tmp_path / "out", in_process=True, logs=True))
    row = result.table.iloc[0]
    log = read_log(row["log"])
    ch = log.channels["/visual_controller"]
    t = ch.times_ns / 1e9
    norm = np.linalg.norm(ch.array("e"), axis=1)
    window = t >= t[-1] - 0.1
    assert row["rms_e_px"] == pytest.approx(np.sqrt(np.mean(norm[window] ** 2)), rel=1e-12)
    assert row["final_e_px"] == pytest.approx(norm[-1], rel=1e-12)
    assert row["max_e_px"] == pytest.approx(norm.max(), rel=1e-12)
    assert row["alpha_hat_rel_err"] == pytest.approx(ch.array("alpha_hat")[-1] / 820.0 - 1, rel=1e-12)
    assert Path(row["log"]).parent == tmp_path / "out" / "logs"


def test_the_recorder_keeps_the_same_series_however_the_ticks_come_in_chunks(fmu_dir):
    # the compiled executor gives blocks, the Python master rows, and a chunk with an FMU message
    # comes row by row among blocks: each way must give the series the rows give
    from cosim.run import RunOptions, run_scenario
    from cosim.system.scenario import load_scenario
    scenario = load_scenario("tracking-compensated", ["stop_time=0.3"], fmu_dir=fmu_dir)
    series = {}
    for engine in ("python", "compiled"):
        recorder = {}

        def observe(components, system, engine=engine):
            recorder[engine] = execute.SignalRecorder(components, system)
            return recorder[engine]
        assert run_scenario(scenario, RunOptions(log=False, engine=engine, observers=(observe,))).outcome == "complete"
        series[engine] = recorder[engine].series()
    assert set(series["python"]) == {"e", "theta_hat", "alpha_hat", "q_dot", "X_hat"}
    from types import SimpleNamespace
    vc = SimpleNamespace(name="vc", logged_names=["alpha_hat", "e[1]", "e[2]", "e[3]", "theta_hat"])
    roles = SimpleNamespace(visual_controller="vc", plant=None, compensator=None)
    mixed = execute.SignalRecorder([vc], SimpleNamespace(roles=roles))
    values = np.arange(50.0).reshape(10, 5)
    expected = values[:, 1:4].copy()
    t = np.arange(10, dtype=np.int64) * 1_000_000
    for a, b in ((0, 1), (1, 4), (4, 5), (5, 6), (6, 10)):     # chunks of one tick and of several
        mixed.on_chunk(Chunk(int(t[a]), int(t[b - 1]), [t[a:b]], [values[a:b]]))
    values[:], t[:] = -1.0, 0   # the executor reuses its buffers: the recorder must have copied
    got_t, got_e = mixed.series()["e"]
    assert np.array_equal(got_t, np.arange(10) / 1000) and np.array_equal(got_e, expected)
    for name, (times, v) in series["python"].items():
        assert np.array_equal(series["compiled"][name][0], times) and np.array_equal(series["compiled"][name][1], v), name


def test_sampled_designs_and_replicates_give_distinct_seeds_in_range(tmp_path):
    text = """
scenario = "positioning-kinematic"
design = "lhs"
samples = 5
seed = 7
replicates = 2
[factors]
"camera.delay_frames" = {min = 0, max = 3}
"camera.theta_deg" = {min = 5.0, max = 15.0}
"""
    study = read_study(write(tmp_path, text))
    rows = design_rows(study)
    assert len(rows) == 10 and len({r.key for r in rows}) == 10
    assert {r.seed for r in rows} == {7, 8}
    assert all(isinstance(r.values["camera.delay_frames"], int) and 0 <= r.values["camera.delay_frames"] <= 3
               for r in rows)
    assert all(5.0 <= r.values["camera.theta_deg"] <= 15.0 for r in rows)
    assert [r.key for r in design_rows(read_study(write(tmp_path, text)))] == [r.key for r in rows]
    sobol = read_study(write(tmp_path, text.replace('"lhs"', '"sobol"').replace("samples = 5", "samples = 4")))
    assert len(design_rows(sobol)) == 8
    # only a discrete factor: a point drawn twice runs once
    discrete = read_study(write(tmp_path, 'scenario = "positioning-kinematic"\ndesign = "random"\nsamples = 20\n'
                                          '[factors]\n"camera.delay_frames" = [0, 1]\n'))
    assert len(design_rows(discrete)) == 2


BAD = {
    "unknown key": ('scenario = "positioning-kinematic"\nbogus = 1\n', "bogus"),
    "factor naming no parameter": ('scenario = "positioning-kinematic"\n[factors]\n"camera.nonsense" = [1, 2]\n',
                                   "factors.camera.nonsense"),
    "level out of range": ('scenario = "positioning-kinematic"\n[factors]\n"camera.delay_frames" = [0, 500]\n',
                           "factors.camera.delay_frames"),
    "range out of range": ('scenario = "positioning-kinematic"\ndesign = "random"\nsamples = 3\n[factors]\n'
                           '"camera.noise_std" = {min = -1.0, max = 1.0}\n', "factors.camera.noise_std"),
    "empty levels": ('scenario = "positioning-kinematic"\n[factors]\n"camera.delay_frames" = []\n',
                     "factors.camera.delay_frames"),
    "no samples": ('scenario = "positioning-kinematic"\ndesign = "lhs"\nsamples = 0\n[factors]\n'
                   '"camera.delay_frames" = {min = 0, max = 2}\n', "samples"),
    "unknown scenario": ('scenario = "no-such-scenario"\n', "scenario"),
    "repeated grid level": ('scenario = "positioning-kinematic"\n[factors]\n"camera.delay_frames" = [1, 1]\n',
                            "factors"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_study_file_is_one_line_naming_file_and_key_exit_2_and_nothing_run(case, tmp_path, capsys,
                                                                               monkeypatch):
    text, key = BAD[case]
    study = write(tmp_path, text)
    monkeypatch.setattr(execute, "run_row", lambda *a: pytest.fail("a run started"))
    assert main(["sweep", str(study), "--out", str(tmp_path / "out"), "--in-process"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(study) in err[0] and f": {key}" in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_an_unreachable_scheduler_is_exit_2_and_nothing_run(tmp_path, capsys):
    study = write(tmp_path, 'scenario = "positioning-kinematic"\n[factors]\n"camera.delay_frames" = [0]\n')
    assert main(["sweep", str(study), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(study) in err[0] and "--scheduler" in err[0]
    assert not (tmp_path / "out").exists()


SLOWER = """
scenario = "positioning-kinematic"
set = ["stop_time=1.5", "log.foxglove=false"]
[factors]
"camera.delay_frames" = [0, 1, 2, 3]
lambda = {keys = ["visual_controller.lambda[1]", "visual_controller.lambda[2]", "visual_controller.lambda[3]"], levels = [10.0, 20.0, 40.0, 80.0]}
"""


@pytest.mark.slow
@pytest.mark.parametrize("batch", [None, 4])
def test_killing_a_worker_mid_study_loses_no_row(tmp_path, batch):
    from dask.distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        seen_before_kill = []

        def progress(done, total):
            if done == 2 and not seen_before_kill:
                seen_before_kill.extend(p.stem for p in (tmp_path / "out" / "parts").glob("*.parquet"))
                os.kill(pids[0], signal.SIGKILL)

        result = run_study(write(tmp_path, SLOWER), StudyOptions(out=tmp_path / "out", scheduler=cluster.scheduler_address,
                                                                 progress=progress, batch=batch))
    t = result.table
    assert len(seen_before_kill) == 2 and set(seen_before_kill) <= set(t["key"])
    assert len(t) == 16 and (t["outcome"] == "complete").all() and t["error"].isna().all(), \
        t.loc[t["outcome"] != "complete", ["index", "error"]].to_string()


def _default_stop_signals():
    # a test session started in the background (no job control) passes SIGINT on ignored
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_DFL)


@pytest.mark.parametrize("sig, runner", [(signal.SIGTERM, ["--in-process"]),
                                         pytest.param(signal.SIGINT, ["--workers", "2"], marks=pytest.mark.slow)],
                         ids=["sigterm-in-process", "ctrl-c-on-dask"])
def test_a_signal_keeps_every_finished_row_and_says_how_to_resume(sig, runner, tmp_path):
    study = write(tmp_path, SLOWER)
    out = tmp_path / "out"
    # a new session: the signal goes to the whole group, workers too, as Ctrl-C in a terminal does
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "sweep", str(study), "--out", str(out), *runner],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO,
                            start_new_session=True, preexec_fn=_default_stop_signals)
    deadline = time.monotonic() + 60
    while len(list((out / "parts").glob("*.parquet"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    kept = pd.read_parquet(out / "table.parquet")
    assert 2 <= len(kept) < 16 and f"scara-cosim sweep {study} --out {out}" in err
    assert "Traceback" not in err
    again = run_study(study, StudyOptions(out=out, in_process=True))
    assert again.skipped == len(kept) and len(again.table) == 16


def test_sweep_plot_draws_a_stability_map_with_the_predicted_limit_and_a_histogram(in_process_table, tmp_path,
                                                                                    capsys):
    assert main(["sweep-plot", str(in_process_table.out), "--x", "camera.delay_frames", "--y", "lambda",
                 "--boundary", "--hist", "rms_e_px", "--out", str(tmp_path / "fig")]) == 0
    paths = [Path(p) for p in capsys.readouterr().out.split()]
    assert len(paths) == 2 and all(p.is_file() and p.stat().st_size > 1000 for p in paths)
    assert main(["sweep-plot", str(in_process_table.out), "--x", "nope", "--y", "lambda"]) == 2


def test_sweep_plot_finds_the_keys_of_each_factor_in_the_study_that_wrote_the_table(in_process_table, tmp_path):
    # the units of a factor's axis are those of the keys it drives (lambda: visual_controller.lambda[k])
    from cosim.study.cli import _factor_keys
    from cosim.study.labels import factor_label
    keys = _factor_keys(in_process_table.out / "table.parquet")
    assert keys["lambda"] == [f"visual_controller.lambda[{k}]" for k in (1, 2, 3)]
    assert factor_label("lambda", keys["lambda"]) == "lambda (1/s)"
    pd.DataFrame({"x": [1]}).to_parquet(tmp_path / "bare.parquet")      # no study recorded
    assert _factor_keys(tmp_path / "bare.parquet") == {}


def test_the_shipped_studies_read_and_are_modest():
    studies = sorted((REPO / "cosim" / "studies").glob("*.toml"))
    assert len(studies) >= 2
    for p in studies:
        rows = design_rows(read_study(p))
        assert 10 <= len(rows) <= 100, p


def test_a_signal_that_reaches_a_run_in_process_stops_the_study_without_a_half_row(tmp_path, monkeypatch):
    # the run takes the signal itself (cosim.run.StopSignals) and stops between ticks; the study must
    # see that and stop too, keeping the rows before it and not recording the interrupted one
    calls = {"rows": 0, "sent": False}
    real = execute.SignalRecorder

    class SignalMidRun(real):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            calls["rows"] += 1

        def _maybe_signal(self, t_ns):
            if calls["rows"] == 3 and t_ns > 50_000_000 and not calls["sent"]:
                calls["sent"] = True
                os.kill(os.getpid(), signal.SIGTERM)

        def on_chunk(self, chunk):
            super().on_chunk(chunk)
            self._maybe_signal(chunk.last_ns)

    monkeypatch.setattr(execute, "SignalRecorder", SignalMidRun)
    result = run_study(write(tmp_path, SLOWER), StudyOptions(out=tmp_path / "out", in_process=True))
    assert calls["sent"] and result.interrupted
    assert result.computed == 2 and len(result.table) == 2 and (result.table["outcome"] == "complete").all()


def test_resuming_with_logs_reruns_a_row_whose_earlier_attempt_left_a_partial_log(tmp_path):
    text = SMALL.replace('"camera.delay_frames" = [0, 2]', '"camera.delay_frames" = [1]').replace(
        "levels = [10.0, 100.0, 1500.0]", "levels = [10.0]")
    study = write(tmp_path, text)
    first = run_study(study, StudyOptions(out=tmp_path / "out", in_process=True, logs=True))
    log = Path(first.table.iloc[0]["log"])
    # as if the row had been interrupted: no finished row, its torn log left behind
    (tmp_path / "out" / "parts" / f"{first.table.iloc[0]['key']}.parquet").unlink()
    log.rename(log.with_name(log.name + ".partial"))
    again = run_study(study, StudyOptions(out=tmp_path / "out", in_process=True, logs=True))
    assert again.computed == 1 and again.table.iloc[0]["outcome"] == "complete" and log.is_file()
    assert not log.with_name(log.name + ".partial").exists()


def test_the_boundary_of_the_lifted_loop_is_the_closed_form_at_one_rate_and_lower_with_a_slow_camera():
    from cosim.analysis.loop import max_stable_gain
    from cosim.analysis.loop_lifted import LoopTiming
    from cosim.study.plot import predicted_boundary
    # every instance every 5 ms on a 1 ms base step: the single-rate loop with T = 5 ms
    uniform = LoopTiming(base_s=0.001, camera_every=5, delay_frames=0, controller_every=5, plant_every=5)
    d, lam = predicted_boundary([0, 3], timing=uniform)
    assert list(d) == [0, 1, 2, 3]
    assert lam == pytest.approx([max_stable_gain(0.005, int(k)) for k in d], rel=1e-6)
    # a 5 ms camera behind a 1 ms controller and plant: the controller acts on a held frame five
    # times, the same as one 5 ms step, so the frame period sets the limit; the single-rate loop at
    # the base step (what --boundary drew before it took the study's sampling) is far above it
    slow_camera = LoopTiming(base_s=0.001, camera_every=5, delay_frames=0, controller_every=1, plant_every=1)
    _, lam_slow = predicted_boundary([0, 3], timing=slow_camera)
    _, lam_fast = predicted_boundary([0, 3], period_s=0.001)
    assert lam_slow == pytest.approx(lam, rel=1e-6) and (lam_slow < 0.3 * lam_fast).all()


def test_sweep_plot_models_the_loop_of_the_study_that_wrote_the_table(in_process_table, tmp_path, capsys):
    from cosim.analysis.loop import loop_timing
    from cosim.study import cli as study_cli
    from cosim.system.scenario import load_scenario
    table = in_process_table.out / "table.parquet"
    parser_args = lambda *more: type("A", (), {"scenario": None, **dict(more)})()   # noqa: E731
    expected = loop_timing(load_scenario("positioning-kinematic", ["stop_time=0.3", "log.foxglove=false"]))   # SMALL
    assert study_cli._boundary_timing(parser_args(), table) == expected
    multi = study_cli._boundary_timing(parser_args(("scenario", "realistic-200fps")), table)
    assert (multi.camera_every, multi.controller_every) == (5, 5) and multi != expected
    assert main(["sweep-plot", str(table), "--x", "camera.delay_frames", "--y", "lambda", "--boundary",
                 "--scenario", "no-such-scenario", "--out", str(tmp_path / "f")]) == 2
    assert "no-such-scenario" in capsys.readouterr().err


@pytest.mark.parametrize("batch", [1, 3])
def test_a_row_whose_worker_was_lost_is_run_again_before_it_counts_as_an_error(tmp_path, monkeypatch, batch):
    """run_row never raises, so a task without a result lost its worker: `_each_on_dask` submits its
    rows again (new keys, one row a task), and records an error row only after `RESUBMITS` more
    losses. With a stand-in client and as_completed: row 1 loses its worker on its first try, row 2
    on every try; in one task of three, the first loss takes the three rows' work."""
    import dask.distributed

    study = read_study(write(tmp_path, SMALL))
    rows = design_rows(study)[:3]
    submitted = []     # (key, the rows' indices)

    class Future:
        def __init__(self, key, rows):
            self.key, self.rows = key, rows

        def result(self, timeout=None):
            for row, _ in self.rows:
                tries = sum(1 for _, indices in submitted if row.index in indices)
                if row.index == 2 or (row.index == 1 and tries == 1):
                    raise RuntimeError(f"KilledWorker stand-in for {self.key}")
            return [{"index": row.index, "key": row.key, "outcome": "complete"} for row, _ in self.rows]

        def cancel(self):
            pass

    class Client:
        def submit(self, fn, scenario_ref, rows, metrics, fmu_dir, key, pure, retries):
            assert fn is execute.run_rows and pure is False and key not in [k for k, _ in submitted]
            submitted.append((key, [row.index for row, _ in rows]))
            return Future(key, rows)

    class AsCompleted:
        def __init__(self, futures):
            self.queue = list(futures)

        def add(self, fut):
            self.queue.append(fut)

        def __iter__(self):
            while self.queue:
                yield self.queue.pop(0)

        def is_empty(self):
            return not self.queue

        def next_batch(self, block=True):     # as the study polls: one completed future at a time
            return [self.queue.pop(0)]
    monkeypatch.setattr(dask.distributed, "as_completed", AsCompleted)
    records = list(execute._each_on_dask(Client(), study, [(r, None) for r in rows], StudyOptions(batch=batch), None))
    by_index = {r["index"]: r for r in records}
    assert len(records) == 3 and by_index[0]["outcome"] == by_index[1]["outcome"] == "complete"
    assert by_index[2]["outcome"] == "error" and "KilledWorker stand-in" in by_index[2]["error"]
    tries = [index for _, indices in submitted for index in indices]
    assert tries.count(0) == (1 if batch == 1 else 2) and tries.count(1) == 2
    assert tries.count(2) == 1 + execute.RESUBMITS
    assert [len(indices) for _, indices in submitted][0] == batch     # the first task: a batch
    assert all(len(indices) == 1 for _, indices in submitted[len(rows) // batch:])   # reruns: one row each


def test_the_automatic_batch_gives_short_studies_one_row_a_task_and_long_ones_at_most_sixteen():
    assert execute.batch_size(16, 2) == 1 and execute.batch_size(200, 2) == 12
    assert execute.batch_size(100_000, 2) == execute.batch_size(100_000, 64) == execute.BATCH_MAX == 16
    assert execute.batch_size(5, 0) == 1


BOUNDED = """
scenario = "positioning-kinematic"
set = ["stop_time=0.5", "log.foxglove=false",
       "visual_controller.theta_hat0=0.17453292519943295", "visual_controller.alpha_hat0=820.0",
       "plant.tool_start=[0.33, -0.59, 0.44]"]
[factors]
"camera.delay_frames" = [3]
lambda = {keys = ["visual_controller.lambda[1]", "visual_controller.lambda[2]", "visual_controller.lambda[3]"], levels = [350.0, 450.0]}
[metrics]
window_s = 0.1
"""


def test_a_loop_grown_into_a_bounded_oscillation_is_not_converged_for_metrics_map_and_agreement(tmp_path):
    # stability-map's cell at delay 3, lambda 450: past the limit (445 1/s), the error grows to about
    # 270 px RMS and stays there, below the 1000 px divergence threshold
    from cosim.analysis.loop_agreement import boundaries, row_calls
    from cosim.study.plot import cell_convergence, simulated_boundary
    t = run_study(write(tmp_path, BOUNDED), StudyOptions(out=tmp_path / "out", in_process=True)).table
    inside, outside = t.iloc[0], t.iloc[1]
    assert inside["rms_e_px"] < 1e-6 and inside["convergence"] == "converged"
    assert 200 < outside["rms_e_px"] < 400 and outside["max_e_px"] < 1000 and outside["outcome"] == "complete"
    assert outside["convergence"] == "bounded"
    cells = cell_convergence(t, "factor:camera.delay_frames", "factor:lambda")
    assert list(cells["converged"]) == [True, False]
    x, y = simulated_boundary(cells, "factor:camera.delay_frames", "factor:lambda")
    assert list(x) == [3.0] and y[0] == pytest.approx(np.sqrt(350.0 * 450.0))
    calls = row_calls(t, "positioning-kinematic")
    assert [c.outcome for c in calls] == ["converged", "bounded"]
    (b,) = boundaries(calls)
    assert (b["converged_up_to"], b["diverged_from"], b["bounded"]) == (350.0, 450.0, 1)
    # the thresholds are the study's: with a 300 px bound the same run is converged
    assert [c.outcome for c in row_calls(t, "positioning-kinematic", {"settle_px": 300.0})] == \
        ["converged", "converged"]


def test_the_classes_follow_the_thresholds():
    from cosim.analysis.outcome import classify
    assert classify(True, 0.5, 20.0) == "converged"
    assert classify(True, 268.5, 307.8) == "bounded"
    assert classify(True, 268.5, 307.8, {"diverge_px": 300.0}) == "diverged"
    assert classify(True, float("nan"), float("inf")) == "diverged"
    assert classify(False, 0.5, 20.0) == "failed" and classify(False, 0.5, 2e3) == "diverged"
    assert classify(True, 0.5, 20.0, {"settle_px": 0.1}) == "bounded"


def test_the_map_colour_scale_has_a_floor():
    from cosim.study.plot import floored_colours
    values, norm = floored_colours(np.array([1e-14, 3e-9, 2.0, 300.0, np.nan]))
    assert values[:2].tolist() == [1e-6, 1e-6] and np.isnan(values[4])
    assert (norm.vmin, norm.vmax) == (1e-6, 300.0)


def test_a_step_that_lasts_says_what_it_is_and_a_quick_one_says_nothing():
    import io
    from cosim.study.cli import Notes
    stream = io.StringIO()
    notes = Notes(after_s=0.2, stream=stream)
    notes("checking 14 factor levels")
    notes("starting a Dask cluster of 2 workers")      # the first step ended at once: not said
    time.sleep(0.5)
    notes("")                                          # nothing to say: the pending line goes
    notes("checking the workers")
    notes.cancel()
    time.sleep(0.3)
    notes.now("4 rows stale: scenario changed (sha 1 -> 2); run again")
    assert stream.getvalue().splitlines() == ["sweep: starting a Dask cluster of 2 workers",
                                              "sweep: 4 rows stale: scenario changed (sha 1 -> 2); run again"]


def test_with_its_own_adaptation_the_loop_fails_below_the_frozen_prediction(tmp_path):
    # loop-boundary-5ms at delay 1 (predicted 200 1/s with adaptation frozen) and lambda 0.92 x 200:
    # frozen it converges; with positioning-kinematic's own gamma the estimates drift and it does not
    from cosim.study.plot import boundary_gap
    study = read_study("loop-boundary-5ms")
    frozen = [s for s in study.base if s.startswith("visual_controller.gamma")]
    assert frozen == ["visual_controller.gamma=[1e16, 1e16, 1e16]"]
    text = "\n".join(['scenario = "positioning-kinematic"',
                      "set = [" + ", ".join(f'"{s}"' for s in study.base if s not in frozen) + "]",
                      "[factors]", '"camera.delay_frames" = [1]',
                      'gamma = {keys = ["visual_controller.gamma"], levels = [[1e16, 1e16, 1e16], [8.0e7, 2.0e3, 8.0e3]]}',
                      'lambda = {keys = ["visual_controller.lambda[1]", "visual_controller.lambda[2]", '
                      '"visual_controller.lambda[3]"], levels = [184.0]}', "[metrics]", "window_s = 0.5"])
    t = run_study(write(tmp_path, text), StudyOptions(out=tmp_path / "out", in_process=True)).table
    assert t["convergence"].iloc[0] == "converged" and t["convergence"].iloc[1] != "converged", t["convergence"]
    gap = boundary_gap((np.array([0.0, 1.0]), np.array([350.0, 175.0])), np.array([0, 1]), np.array([400.0, 200.0]))
    assert list(gap) == pytest.approx([0.875, 0.875])
