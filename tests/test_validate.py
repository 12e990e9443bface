"""Validation from the log alone: every shipped log passes, and every rule fails on a log broken for it.

A broken log is an in-memory copy of a parsed log with the damage edited in (logedit.edited): what
the rules read, without re-encoding it. Only damage to the bytes (the readable rule) is written to a
file, and that from a short run.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.record import reader as log_reader
from cosim import cli as cosim_cli
from cosim.analysis.checks.base import _Required
from cosim.analysis.validate import CHECKS, RULES_FILE, check_rules, rules_for, settling_metrics, validate_log
from cosim.config import read_toml
from cosim.errors import RuleError, ScenarioError
from cosim.run import RunOptions, prepare_scenario, run_scenario
from cosim.system.scenario import load_scenario, shipped_scenarios
from logedit import chain, drop, edited, on, retime

REPO = Path(__file__).resolve().parent.parent
COMPARED = ("tracking-dynamic", "tracking-kinematic")


def path_of(paper_logs, name) -> Path:
    return paper_logs[name][1].log_path


SHORT_S = 0.5


@pytest.fixture(scope="module")
def short_logs(fmu_dir, tmp_path_factory) -> dict[str, Path]:
    """Two shipped scenarios run for SHORT_S seconds: files to damage byte by byte."""
    out = tmp_path_factory.mktemp("short")
    paths = {}
    for name in ("positioning-kinematic", "tracking-kinematic"):
        scenario = load_scenario(name, [f"stop_time={SHORT_S}"], fmu_dir=fmu_dir)
        paths[name] = run_scenario(scenario, RunOptions(output=out / f"{name}.mcap")).log_path
    return paths


def report_for(log, compare=(), overrides=None):
    """Validate `log` (a Log, or a path to read) with its own rules, changed by `overrides`."""
    log = log if isinstance(log, log_reader.Log) else log_reader.read_log(log)
    rules = dict(log.scenario["validation"])
    for name, changes in (overrides or {}).items():
        rules[name] = {**rules.get(name, {}), **changes}
    return validate_log(log, check_rules(rules), list(compare))


def statuses(report) -> dict[str, str]:
    return {f.rule: f.status for f in report.findings}


def failed(report) -> set[str]:
    return {f.rule for f in report.findings if f.status == "fail"}


@pytest.mark.parametrize("name", list(shipped_scenarios()))
def test_every_shipped_log_passes_all_its_rules(paper_logs, name):
    compare = [paper_logs[n].log for n in COMPARED]
    report = report_for(paper_logs[name].log, compare)
    assert report.passed, report.table()
    # with both comparison logs given, every declared rule applies; the only skip is law B's Lyapunov rule
    skipped = {f.rule for f in report.findings if f.status == "skip"}
    assert skipped <= {"lyapunov"} and ("lyapunov" not in skipped or name != "positioning-law-b"), report.table()
    assert len(report.findings) >= 12


def test_every_check_is_used_by_some_shipped_scenario(paper_logs):
    used = set()
    for name in shipped_scenarios():
        used |= {r["check"] for r in paper_logs[name][0].data["validation"].values()}
    assert used == set(CHECKS)


def test_paper_comparison_kinematic_dynamic_compensated(paper_logs):
    comp = report_for(paper_logs["tracking-compensated"].log, [paper_logs[n].log for n in COMPARED])
    st = statuses(comp)
    assert st["better_than_uncompensated"] == "pass" and st["close_to_kinematic"] == "pass"
    # swap the roles: the uncompensated log posing as the compensated one fails the comparison
    rules = {"x": {"check": "compare_rms", "against": "tracking-compensated", "factor": 10.0, "window_s": 4.0}}
    report = validate_log(paper_logs["tracking-dynamic"].log, check_rules(rules), [paper_logs["tracking-compensated"].log])
    assert failed(report) == {"x"}
    # without the other log the rule cannot apply, and says why
    alone = report_for(paper_logs["tracking-compensated"].log)
    finding = next(f for f in alone.findings if f.rule == "better_than_uncompensated")
    assert finding.status == "skip" and "--compare" in finding.detail


# -- each rule fails on a log broken for it ------------------------------------------------------------


def shift_one_frame(field):
    """The camera's `field` one frame late, as the camera and the controller see it: s[k] := s[k - 1]."""
    prev = {}

    def edit(topic, k, log_time, msg):
        if topic in ("/camera", "/visual_controller"):
            current = msg[field]
            if k:
                msg = {**msg, field: prev.get(topic, current)}
            prev[topic] = current
        return log_time, msg
    edit.topics = {"/camera", "/visual_controller"}
    return edit



def add(field, index, delta):
    def change(msg):
        msg[field][index] += delta
    return change


BROKEN = {
    # name: (source scenario, edit, metadata edit, rules that must fail)
    "dropped message": ("positioning-kinematic", drop("/camera", 500), None, {"message_counts", "step_rate", "held_inputs"}),
    "dropped display message": ("positioning-kinematic", drop("/tf", 5), None, {"message_counts"}),
    "wrong delay": ("tracking-kinematic", shift_one_frame("s"), None, {"camera_delay"}),
    "delay recorded wrong": ("tracking-kinematic", None,
                             lambda r: r["parameters"].update(camera=json.dumps(
                                 {**json.loads(r["parameters"]["camera"]), "delay_frames": 1})),
                             {"camera_delay", "image_jacobian"}),
    "perturbed feature": ("positioning-kinematic", chain(on("/camera", 700, add("s", 0, 1e-4)),
                                                         on("/visual_controller", 700, add("s", 0, 1e-4))),
                          None, {"camera_delay"}),
    "feature not passed on": ("positioning-kinematic", on("/camera", 700, add("s", 0, 1e-4)), None,
                              {"camera_delay", "held_inputs"}),
    "input not held": ("tracking-compensated", on("/plant", 3000, add("q_dot_ref", 1, 1e-12)), None,
                       {"held_inputs"}),
    "tool off its kinematics": ("positioning-kinematic", on("/plant", range(100, 110), add("x", 2, 1e-7)), None,
                                {"forward_kinematics", "camera_delay", "held_inputs"}),
    "rate off the Jacobian": ("tracking-dynamic", on("/camera", 4000, add("s_dot", 1, 1e-3)), None,
                              {"image_jacobian", "held_inputs"}),
    "time running backwards": ("positioning-kinematic", retime("/plant", 300, -2_000_000), None, {"monotonic_time", "step_rate",
                                      # the rules that sample by time are thrown off too
                                      "camera_delay", "held_inputs", "image_jacobian"}),
    "missing field": ("positioning-kinematic", on("/visual_controller", 10, lambda m: m.pop("rho")), None,
                      {"fields"}),
    "not a number": ("positioning-kinematic", on("/target", 10, lambda m: m.update(x_d=[0.31, "NaN", 0.45])),
                     None, {"fields"}),
    # the run record: what system ran (raw damage to it is the data section CRC's: test_reader)
    "connection to nowhere": ("positioning-kinematic", None,
                              lambda r: r["run"].update(connections=r["run"]["connections"].replace(
                                  "-> visual_controller.q[2]", "-> visual_controler.q[2]")), {"run_record"}),
    "connection to no field": ("positioning-kinematic", None,
                               lambda r: r["run"].update(connections=r["run"]["connections"].replace(
                                   "-> visual_controller.q[2]", "-> visual_controller.q[4]")),
                               {"run_record", "held_inputs"}),
    "run record lost a key": ("positioning-kinematic", None, lambda r: r["run"].pop("epoch_ns"), {"run_record"}),
    "model renamed": ("positioning-kinematic", None,
                      lambda r: r["run"].update(instances=r["run"]["instances"].replace('"Camera"', '"Cameva"')),
                      {"run_record"}),
    "run did not finish": ("positioning-kinematic", None,
                           lambda r: r["outcome"].update(outcome="failed", end_ns="5000000000"), {"complete"}),
    "error not converged": ("positioning-kinematic", on("/visual_controller", 9000, add("e", 0, 0.5)), None,
                            {"converged"}),
    "overshoot": ("positioning-kinematic", on("/visual_controller", range(200, 400), add("s", 0, 100.0)), None,
                  {"settling", "held_inputs"}),
    "estimates not settled": ("positioning-kinematic",
                              on("/visual_controller", 9_000, lambda m: m.update(alpha_hat=m["alpha_hat"] * 1.05)),
                              None, {"estimates_settled"}),
    "estimates not converging": ("tracking-kinematic",
                                 on("/visual_controller", 12_566, lambda m: m.update(theta_hat=math.radians(12.5))),
                                 None, {"estimates_converge"}),
    "estimate unbounded": ("tracking-compensated", on("/compensator", 5000, lambda m: m["X_hat"].__setitem__(4, 20.0)),
                           None, {"estimates_bounded"}),
    "robot estimate off": ("tracking-compensated-converging",
                           on("/compensator", 11_000, lambda m: m["X_hat"].__setitem__(1, 0.19 * 1.2)), None,
                           {"planar_estimates_converge"}),
    "velocity error large": ("tracking-compensated",
                             on("/compensator", range(10_000, 12_567), add("q_dot_err", 0, 1.0)), None,
                             {"velocity_error"}),
    "tracking poor": ("tracking-kinematic", on("/visual_controller", range(10_000, 12_567), add("e", 1, 2.0)), None,
                      {"tracking"}),
    "tracking too good": ("tracking-dynamic",
                          on("/visual_controller", lambda k: k >= 8_000, lambda m: m.update(e=[0.0, 0.0, 0.0])), None,
                          {"poor_tracking"}),
    "Lyapunov function rises": ("positioning-law-b", on("/visual_controller", 1500, add("e", 0, 5.0)), None,
                                {"lyapunov"}),
    # realistic-faults: 5 ms frames; its tracking window starts at 8.57 s
    "marks leave the image": ("realistic-faults", on("/camera", range(1200, 1210), lambda m: m.update(in_view=False)),
                              None, {"fov_exits"}),
    "no recovery after faults": ("realistic-faults", on("/visual_controller", range(1000, 1700), add("e", 0, 5.0)),
                                 None, {"recovery_drops", "recovery_occlusion", "recovery_outliers"}),
}


@pytest.mark.parametrize("case", [None, "wrong delay", "delay recorded wrong", "rate off the Jacobian"])
def test_checks_done_block_by_block_find_what_one_block_finds(paper_logs, case, monkeypatch):
    """camera_delay and image_jacobian derive their per-sample arrays `row_blocks` at a time (their
    memory is then that of the columns they read): a block of 1000 samples gives the measurements
    and the details (the worst frame's time) of the whole log taken as one block."""
    from cosim.analysis.checks import base
    scenario, edit, meta, _ = BROKEN[case] if case else ("tracking-dynamic", None, None, None)
    log = edited(paper_logs[scenario].log, edit, meta) if case else paper_logs[scenario].log
    rules = {k: r for k, r in log.scenario["validation"].items() if r["check"] in ("camera_delay", "image_jacobian")}
    found = {}
    for rows in (10 ** 9, 1000):
        monkeypatch.setattr(base, "BLOCK_ROWS", rows)
        found[rows] = validate_log(log, check_rules(rules)).findings
    assert len(log.channel("camera")) > 10_000 and len(found[1000]) == 2
    for whole, blocks in zip(found[10 ** 9], found[1000]):
        assert (whole.status, whole.detail) == (blocks.status, blocks.detail)
        assert [m.value for m in whole.measurements] == pytest.approx([m.value for m in blocks.measurements],
                                                                      rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("case", list(BROKEN))
def test_rule_fails_on_a_log_broken_for_it(paper_logs, case):
    source, edit, meta, expected = BROKEN[case]    # the unbroken logs pass: see the first test
    report = report_for(edited(paper_logs[source].log, edit, meta))
    # the rule made for the damage fails, and nothing unrelated does
    assert expected <= failed(report) and failed(report) <= expected | {"readable"}, report.table()


def test_every_check_has_a_log_broken_for_it(paper_logs):
    covered = set()
    for source, _, _, expected in BROKEN.values():
        rules = paper_logs[source][0].data["validation"]
        covered |= {rules[r]["check"] for r in expected}
    # readable: the flipped-bytes and truncated logs below; compare_rms: the role swap above
    assert covered | {"readable", "compare_rms"} == set(CHECKS)


def test_damaged_bytes_fail_the_readable_rule(short_logs, tmp_path):
    path = short_logs["positioning-kinematic"]
    data = bytearray(path.read_bytes())
    # inside a chunk's compressed records (zstd's checksum covers them, and the data section's CRC)
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    k = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[k:k + 16] = bytes(b ^ 0xFF for b in data[k:k + 16])
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    log = log_reader.read_log(bad)
    assert log.problems
    rules = check_rules({"readable": {"check": "readable"}, "counts": {"check": "message_counts"}})
    report = validate_log(log, rules)
    assert statuses(report)["readable"] == "fail"


def test_truncated_log_is_read_as_far_as_it_goes(short_logs, tmp_path):
    whole = short_logs["tracking-kinematic"]
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap.partial"
    cut.write_bytes(data[: len(data) // 2])
    log = log_reader.read_log(cut)
    assert log.problems and log.partial
    n_plant = len(log_reader.read_log(whole).channel("plant"))
    assert n_plant > 100 and 0 < len(log.channel("plant")) < n_plant
    rules = check_rules({k: {"check": k} for k in ("readable", "complete", "message_counts")})
    st = statuses(validate_log(log, rules))
    assert st == {"readable": "fail", "complete": "fail", "message_counts": "fail"}


def test_validate_imports_no_python_control_scipy_or_matplotlib(short_logs):
    """Settling is measured in NumPy (cosim.analysis.step_response): validate costs no ~2 s of imports."""
    code = ("import sys; from cosim import cli; code = cli.main(['validate', sys.argv[1]]); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'control', 'scipy', 'matplotlib'})); "
            "sys.exit(code)")
    r = subprocess.run([sys.executable, "-c", code, str(short_logs["positioning-kinematic"])], cwd=REPO,
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode in (0, 1) and "settling" in r.stdout, r.stdout + r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


def test_the_command_line_parser_imports_no_runner_fmpy_or_numpy():
    """Every command builds the whole parser (sweep's included) before it runs: that must not import
    the study runner, the run layer or fmpy (~0.4 s), which `validate`, `plot`, `list` never use."""
    code = ("import sys; from cosim import cli; cli._parser(); import cosim.study; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('fmpy', 'numpy', 'dask') "
            "or m in ('cosim.run', 'cosim.study.execute')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_failed_run_log_reports_how_far_it_got(fmu_dir, tmp_path):
    from cosim.run import RunOptions, run_scenario
    scenario = load_scenario("positioning-kinematic", ["camera.t_c=[0.5, -0.15, 0.42]"], fmu_dir=fmu_dir)
    summary = run_scenario(scenario, RunOptions(output=tmp_path / "run.mcap"))
    assert summary.outcome == "failed"
    report = report_for(summary.log_path)
    complete = next(f for f in report.findings if f.rule == "complete")
    end_s = summary.result.end_ns / 1e9
    assert complete.status == "fail" and ".partial" in complete.detail and f"{end_s:.6g} of 10 s" in complete.detail
    assert "message_counts" in failed(report)
    # the part that ran still obeys the semantic and physical rules
    for rule in ("readable", "step_rate", "camera_delay", "held_inputs", "forward_kinematics", "image_jacobian"):
        assert statuses(report)[rule] == "pass", rule


# -- independent checks of what the rules compute ----------------------------------------------------------


def test_settling_metrics_agree_with_a_direct_computation(paper_logs):
    log = paper_logs["positioning-dynamic"].log
    metrics = settling_metrics(log)
    ch = log.channel("visual_controller")
    t, s, s_d = ch.array("t"), ch.array("s"), ch.array("s_d")
    for k, axis in enumerate(("x1", "y1")):
        y = (s[:, k] - s[0, k]) / (s_d[-1, k] - s[0, k])
        outside = np.nonzero(np.abs(y - 1.0) > 0.02)[0]
        settling = t[outside[-1] + 1]
        overshoot = max(0.0, (y.max() - 1.0) * 100.0)
        rise = t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]
        m = metrics[axis]
        assert abs(m["SettlingTime"] - settling) <= 1.5e-3, axis
        assert m["Overshoot"] == pytest.approx(overshoot, rel=1e-6), axis
        assert abs(m["RiseTime"] - rise) <= 1.5e-3, axis
    assert "d_I" not in metrics   # d_I moves by under 5 px: no step to measure


def _step_responses(log):
    """Normalised feature steps of a log (what the settling rule measures) and synthetic responses: an
    overshooting rise, a step down with undershoot, one that never settles within 2 %."""
    ch = log.channel("visual_controller")
    t, s, s_d = ch.array("t"), ch.array("s"), ch.array("s_d")
    out = [((s[:, k] - s[0, k]) / (s_d[-1, k] - s[0, k]), t - t[0], 1.0) for k in (0, 1)]
    tt = np.linspace(0.0, 5.0, 5001)
    out.append((1.0 - np.exp(-tt) * np.cos(4 * tt), tt, 1.0))
    out.append((-2.0 * (1.0 - np.exp(-2 * tt) * (1 + 3 * np.sin(7 * tt))), tt, -2.0))
    out.append((1.0 + 0.1 * np.sin(3 * tt), tt, 1.0))
    return out


def test_step_info_is_python_controls(paper_logs):
    import control
    from cosim.analysis.step_response import step_info
    for y, t, final in _step_responses(paper_logs["positioning-dynamic"].log):
        for threshold in (0.02, 0.05):
            ours = step_info(y, t, final=final, settling_threshold=threshold)
            theirs = control.step_info(y, T=t, SettlingTimeThreshold=threshold, yfinal=final)
            assert ours.keys() == theirs.keys()
            for k in ours:       # the same definitions on the same arrays: equal to the last bit
                assert ours[k] == theirs[k] or (math.isnan(ours[k]) and math.isnan(theirs[k])), (k, ours, theirs)


def test_lyapunov_function_recomputed_from_the_spec(paper_logs):
    log = paper_logs["positioning-law-b"].log
    vc = log.channel("visual_controller")
    theta, alpha = log.parameter("camera", "theta"), log.parameter("camera", "alpha")
    gamma = np.array([log.parameters("visual_controller")[f"gamma[{k}]"] for k in (1, 2, 3)])
    p = np.array([math.cos(theta) / alpha, math.sin(theta) / alpha, 1.0 / alpha])
    e, p_hat = vc.array("e"), vc.array("p_hat")
    V = np.array([0.5 * (p[0] * (ek[0] ** 2 + ek[1] ** 2) + p[2] * ek[2] ** 2) + 0.5 * np.sum(gamma * (ph - p) ** 2)
                  for ek, ph in zip(e, p_hat)])
    assert V[-1] < 0.01 * V[0]
    assert np.diff(V).max() <= 1e-9 * V[0]
    finding = next(f for f in report_for(log).findings if f.rule == "lyapunov")
    assert finding.status == "pass" and f"{V[0]:.4g}" in finding.detail


def test_lyapunov_rule_skips_law_a(paper_logs):
    rules = check_rules({"v": {"check": "lyapunov", "tolerance_rel": 1e-9}})
    report = validate_log(paper_logs["positioning-kinematic"].log, rules)
    assert report.findings[0].status == "skip" and "law A" in report.findings[0].detail


# -- rules as data --------------------------------------------------------------------------------------


@pytest.mark.parametrize("rules, message", [
    ({"r": {"check": "no_such"}}, "unknown check"),
    ({"r": {"check": "error_below", "limit_px": 1.0}}, "needs after_s"),
    ({"r": {"check": "error_below", "limit_px": "one", "after_s": 1}}, "expected a finite number"),
    ({"r": {"check": "readable", "limit": 3}}, "unknown parameter"),
    ({"r": {"check": "compare_rms", "against": 3, "factor": 1, "window_s": 1}}, "expected a string"),
    ({"r": "error_below"}, "must be a table"),
])
def test_malformed_rules_are_rejected_with_the_reason(rules, message):
    with pytest.raises(RuleError, match=message):
        check_rules(rules)


def test_a_scenario_with_a_bad_rule_fails_before_it_runs(tmp_path, fmu_dir):
    f = tmp_path / "s.toml"
    f.write_text('extends = "positioning-kinematic"\n[validation.converged]\nlimit_pix = 2\n')
    with pytest.raises(ScenarioError, match=r"validation.converged.*limit_pix"):
        prepare_scenario(f, fmu_dir=fmu_dir)
    out = tmp_path / "never.mcap"
    run = cli("run", f, "--out", out, "--fmu-dir", fmu_dir)
    assert run.returncode == 2 and "validation.converged" in run.stderr and "Traceback" not in run.stderr
    assert not out.exists() and not out.with_name(out.name + ".partial").exists()


def cli(*args):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(REPO)})


@pytest.mark.slow
def test_cli_validate_table_json_and_exit_codes(paper_logs, short_logs, tmp_path):
    log = path_of(paper_logs, "tracking-compensated")
    ok = cli("validate", log, "--compare", path_of(paper_logs, "tracking-dynamic"),
             "--compare", path_of(paper_logs, "tracking-kinematic"), "--json", tmp_path / "r.json")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "better_than_uncompensated" in ok.stdout and "PASS" in ok.stdout and "FAIL" not in ok.stdout
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["passed"] and {f["status"] for f in report["findings"]} == {"pass"}
    # tightening a limit from the command line, without Python, makes it fail with exit 1
    tight = cli("validate", log, "--set", "tracking.max_px=0.5")
    assert tight.returncode == 1 and "FAIL" in tight.stdout and "Traceback" not in tight.stderr
    # a rules file adds a rule by name
    extra = tmp_path / "rules.toml"
    extra.write_text('[validation.strict]\ncheck = "error_below"\nlimit_px = 0.01\nafter_s = 1.0\n')
    added = cli("validate", log, "--rules", extra)
    assert added.returncode == 1 and "strict" in added.stdout
    short = short_logs["positioning-kinematic"]    # a bad rule is refused whatever the log's length
    for bad in (("validate", tmp_path / "none.mcap"), ("validate", extra), ("validate", short, "--set", "x=1"),
                ("validate", short, "--set", "no-equals-sign")):
        r = cli(*bad)
        assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_cli_run_then_validate(fmu_dir, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "SCARA_COSIM_FMU_DIR": str(fmu_dir)}
    args = [sys.executable, "-m", "cosim", "run", "positioning-kinematic", "--out", str(tmp_path / "pk.mcap"),
            "--validate"]
    ok = subprocess.run(args + ["--set", "stop_time=4"], cwd=REPO, capture_output=True, text=True, env=env)
    assert ok.returncode == 0 and "converged" in ok.stdout and "0 failed" in ok.stdout, ok.stdout + ok.stderr
    # a run that completes but breaks a claim: lambda 1/s has not converged by 3 s
    # --force: the same --out again (an existing log is never replaced without it)
    slow = subprocess.run(args + ["--force", "--set", "stop_time=4", "--set", "visual_controller.lambda=[1, 1, 1]"], cwd=REPO,
                          capture_output=True, text=True, env=env)
    assert slow.returncode == 1 and "FAIL" in slow.stdout and "failed validation" in slow.stderr


def test_a_log_that_recorded_no_rules_is_held_to_the_generic_ones(paper_logs):
    import copy
    log = copy.copy(paper_logs["positioning-kinematic"].log)
    log.__dict__["scenario"] = {}      # as a log written elsewhere: no scenario recorded
    generic = read_toml(Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "_rules.toml")["validation"]
    assert set(rules_for(log)) == set(generic) and len(generic) >= 5


# -- the JSON report holds numbers, and they are what the rules say they are --------------------------


def test_json_report_holds_numbers_equal_to_a_direct_computation(paper_logs, tmp_path):
    path = path_of(paper_logs, "positioning-kinematic")
    extra = tmp_path / "rules.toml"
    extra.write_text('[validation.rms_late]\ncheck = "rms_error"\nwindow_s = 2.0\nmax_px = 1.0\n')
    out = tmp_path / "r.json"
    assert cosim_cli.main(["validate", str(path), "--rules", str(extra), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    findings = {f["rule"]: f for f in report["findings"]}
    for f in report["findings"]:
        assert f["status"] in ("pass", "fail", "skip") and isinstance(f["detail"], str)
        assert f["measurements"] or f["status"] == "skip", f
        # every rule holds a number to a limit; a value it only reports (where an estimate ends) has none
        assert not f["measurements"] or any(type(m["limit"]) in (int, float) for m in f["measurements"]), f
        for m in f["measurements"]:
            assert type(m["value"]) in (int, float), m
            assert type(m["limit"]) in (int, float) or (m["limit"] is None and m["name"].startswith("final ")), m
            assert m["relation"] in ("<=", ">=", "==") and isinstance(m["unit"], str) and m["holds"] is True, m
    # recomputed from the log's controller channel with NumPy alone
    ch = paper_logs["positioning-kinematic"].log.channel("visual_controller")
    t, e = ch.array("t"), np.linalg.norm(ch.array("e"), axis=1)
    (converged,) = findings["converged"]["measurements"]
    rules = paper_logs["positioning-kinematic"].scenario.data["validation"]
    after = rules["converged"]["after_s"]
    assert converged == {**converged, "unit": "px", "relation": "<=", "limit": rules["converged"]["limit_px"]}
    assert converged["value"] == pytest.approx(np.abs(e[t >= after - 1e-9]).max(), rel=1e-12, abs=1e-300)
    (rms,) = findings["rms_late"]["measurements"]
    assert rms["unit"] == "px" and rms["limit"] == 1.0 and rms["relation"] == "<="
    assert rms["value"] == pytest.approx(np.sqrt(np.mean(e[t >= t[-1] - 2.0 - 1e-9] ** 2)), rel=1e-12)
    # a count is an integer: no channel has a wrong message count
    (counts,) = findings["message_counts"]["measurements"]
    assert counts["value"] == 0 and type(counts["value"]) is int
    # settling: two quantities of one rule, each with its own unit and limit
    by_name = {m["name"]: m for m in findings["settling"]["measurements"]}
    assert by_name["settling time"]["unit"] == "s" and by_name["overshoot"]["unit"] == "%"
    assert by_name["overshoot"]["limit"] == rules["settling"]["max_overshoot_pct"]


def test_a_failed_measurement_fails_its_rule_and_the_table_shows_it(paper_logs):
    log = paper_logs["positioning-kinematic"].log
    report = validate_log(log, check_rules({"fk": {"check": "forward_kinematics", "tolerance_m": 0.0,
                                                   "tolerance_m_s": 1.0}}))
    (finding,) = report.findings
    position, velocity = finding.measurements
    assert finding.status == ("fail" if position.value > 0 else "pass") and velocity.holds
    assert "m/s (velocity)" in finding.measured and "<= 0 m" in finding.limit and "<= 1 m/s" in finding.limit
    assert finding.status.upper() in report.table()


# -- a default is written once: in the check's declaration ------------------------------------------


def rules_files():
    """The generic rules file and every shipped scenario file (each may hold [validation] tables)."""
    return sorted(RULES_FILE.parent.glob("*.toml"))


@pytest.mark.parametrize("path", rules_files(), ids=lambda p: p.name)
def test_no_rules_file_repeats_a_default_of_its_check(path):
    tables = read_toml(path).get("validation", {})
    for name, rule in tables.items():
        kind = rule.get("check") or check_rules(rules_for_name(name))[name]["check"]
        defaults = {k: v for k, v in CHECKS[kind].params.items() if not isinstance(v, _Required) and v is not None}
        repeated = {k: v for k, v in rule.items() if k in defaults and v == defaults[k]}
        assert not repeated, f"{path.name}: validation.{name} repeats the default(s) {repeated} of {kind!r}"


def rules_for_name(name):
    """The rule `name` as the generic file declares it (a scenario may change a generic rule by name only)."""
    return {name: read_toml(RULES_FILE)["validation"][name]}


def test_every_parameter_is_a_default_or_required_or_optional():
    for check in CHECKS.values():
        for k, v in check.params.items():
            assert v is None or isinstance(v, (_Required, int, float, str)), (check.name, k, v)
