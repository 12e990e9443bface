"""The command line as a newcomer meets it: quiet on a closed pipe, help with examples, progress and
build notes on stderr only where a person reads them, clear refusals of wrong input."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.run import RunOptions, run_scenario
from cosim.system.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


def _env(fmu_dir: Path) -> dict:
    return {**os.environ, "SCARA_COSIM_FMU_DIR": str(fmu_dir), "MPLBACKEND": "Agg"}


def _cli(*args, fmu_dir: Path, cwd=REPO, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True, text=True,
                          env=_env(fmu_dir), **kw)


@pytest.fixture(scope="module")
def short_log(fmu_dir, tmp_path_factory) -> Path:
    """A 0.3 s tracking-compensated log."""
    out = tmp_path_factory.mktemp("cli") / "tc.mcap"
    run_scenario(load_scenario("tracking-compensated", ["stop_time=0.3"], fmu_dir=fmu_dir), RunOptions(output=out))
    return out


def _with_closed_stdout(args, fmu_dir) -> tuple[int, str]:
    """Run the command with its stdout a pipe whose reading end is closed before it writes a byte
    (`| head` that has had enough): its exit status and stderr."""
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *args], cwd=REPO, env=_env(fmu_dir),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()            # before the interpreter has even imported cosim
    err = proc.stderr.read().decode()
    return proc.wait(timeout=60), err


@pytest.mark.parametrize("args", [["list"], ["info", "Camera"], ["--help"], ["validate", "--help"]],
                         ids=lambda a: " ".join(a))
def test_a_closed_pipe_ends_the_output_quietly(args, fmu_dir):
    rc, err = _with_closed_stdout(args, fmu_dir)
    assert (rc, err) == (0, "")


def test_validate_into_a_closed_pipe_keeps_its_verdict_and_says_nothing(short_log, fmu_dir):
    assert _with_closed_stdout(["validate", str(short_log)], fmu_dir) == (0, "")
    # the estimates start off their truths: no error is within 0 of it
    rc, err = _with_closed_stdout(["validate", str(short_log), "--set", "estimates_bounded.max_rel_error=0"], fmu_dir)
    assert (rc, err) == (1, "")


@pytest.mark.parametrize("given", ["camera.theta=10", "camera.theta=10deg", "camera.theta='10 deg'"])
def test_degrees_given_to_a_radian_parameter_are_refused_with_the_deg_form(given, fmu_dir):
    r = _cli("run", "tracking-compensated", "--no-log", "--set", given, fmu_dir=fmu_dir)
    assert r.returncode == 2 and r.stdout == "" and len(r.stderr.splitlines()) == 1, r.stderr
    assert "instances.camera.parameters.theta: theta is in rad" in r.stderr
    assert "give camera.theta_deg=10 (10 deg = 0.174533 rad)" in r.stderr


def test_the_deg_form_and_an_angle_within_a_turn_are_taken(fmu_dir):
    deg = load_scenario("tracking-compensated", ["camera.theta_deg=-350"], fmu_dir=fmu_dir)
    rad = load_scenario("tracking-compensated", ["camera.theta=6.2"], fmu_dir=fmu_dir)
    assert deg.parameters["camera"]["theta"] == pytest.approx(-350 * 3.141592653589793 / 180)
    assert rad.parameters["camera"]["theta"] == 6.2


def test_a_run_that_diverges_points_to_analyze_with_the_same_overrides(fmu_dir):
    # theta 3 rad: the camera turned 172 deg from what the controller assumes; the loop diverges at once
    sets = ["--set", "camera.theta=3", "--set", "visual_controller.lambda=[60, 610, 20]"]
    r = _cli("run", "tracking-compensated", "--no-log", *sets, fmu_dir=fmu_dir)
    assert r.returncode == 1 and "is not finite" in r.stderr, r.stderr
    hint = r.stderr.splitlines()[-1]
    assert hint == ("scara-cosim: hint: a value became non-finite; the vision loop's stability with these "
                    "values: scara-cosim analyze tracking-compensated --set camera.theta=3 "
                    "--set 'visual_controller.lambda=[60, 610, 20]'")
    shown = hint.split(": ", 3)[-1].split(" ", 1)[1]
    analyzed = _cli(*shlex.split(shown), fmu_dir=fmu_dir)     # the hint's command runs as printed
    assert analyzed.returncode == 0 and "UNSTABLE" in analyzed.stdout, analyzed.stderr


def test_the_validate_table_fits_100_columns(short_log, fmu_dir):
    r = _cli("validate", str(short_log), fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert max(len(line) for line in lines[1:]) <= 100, "\n".join(lines)   # the first names the log's path
    rows = [line for line in lines if line.rstrip().endswith(("PASS", "SKIP", "FAIL"))]
    assert len(rows) == 17 and lines[-1] == "13 passed, 0 failed, 4 skipped"


def test_estimates_bounded_reads_as_a_relative_error_equal_to_numpy(short_log):
    from cosim.analysis.validate import rules_for, validate_log
    from cosim.record.reader import read_log
    from cosim.roles import ROBOT_PARAMETERS

    log = read_log(short_log)
    (finding,) = [f for f in validate_log(log, rules_for(log)).findings if f.rule == "estimates_bounded"]
    vc, comp = log.channel("visual_controller"), log.channel("compensator")
    theta, alpha = log.parameter("camera", "theta"), log.parameter("camera", "alpha")
    vision = {"theta_hat": np.abs(vc.array("theta_hat") - theta).max() / abs(theta),
              "alpha_hat": np.abs(vc.array("alpha_hat") - alpha).max() / abs(alpha)}
    X = np.array([log.parameter("plant", k) for k in ROBOT_PARAMETERS])
    robot = dict(zip((f"X_hat[{k}]" for k in ROBOT_PARAMETERS), (np.abs(comp.array("X_hat") - X) / X).max(axis=0)))
    expected = [(f"|{k} - true| / |true|", v) for k, v in (max(g.items(), key=lambda kv: kv[1]) for g in (vision, robot))]
    assert [(m.name, m.unit) for m in finding.measurements] == [(n, "") for n, _ in expected]
    assert [m.value for m in finding.measurements] == pytest.approx([v for _, v in expected], rel=1e-12)
    assert "x |truth|" not in finding.measured and finding.limit == "<= 5"


def _subcommands() -> dict:
    from cosim import cli

    (action,) = [a for a in cli._parser()._actions if a.dest == "command"]
    return dict(action.choices)


def test_every_command_has_a_description_and_examples_that_parse():
    from cosim import cli

    commands = _subcommands()
    assert {"run", "validate", "plot", "analyze", "list", "build", "export", "recover", "info", "sweep",
            "sweep-plot", "docs"} <= set(commands)
    for name, parser in commands.items():
        assert parser.description and len(parser.description) > 40, name
        text = parser.format_help()
        examples = text.split("examples:\n", 1)[1].split("\n\n")[0].splitlines()
        assert examples, name
        for line in examples:
            words = shlex.split(line, comments=True)
            assert words[:2] == ["scara-cosim", name], line
            cli._parser().parse_args(words[1:])        # exits (fails the test) on a wrong option


def test_sweep_help_lists_every_shipped_study(fmu_dir):
    r = _cli("sweep", "--help", fmu_dir=fmu_dir)
    shipped = sorted(p.stem for p in (REPO / "cosim" / "studies").glob("*.toml"))
    assert len(shipped) >= 7
    listed = r.stdout.split("shipped studies (cosim/studies/):\n", 1)[1].splitlines()
    assert [line.split()[0] for line in listed if line.strip()] == shipped


def test_docs_check_says_so_when_the_pages_are_current(fmu_dir):
    r = _cli("docs", "--check", fmu_dir=fmu_dir)
    assert (r.returncode, r.stdout, r.stderr) == (0, "component pages (components/<name>/README.md) are up to date\n",
                                                   "")


def test_sweep_plot_writes_into_the_folder_sweep_plot_does(tmp_path, fmu_dir):
    import pandas as pd

    from cosim.study import cli as study_cli

    study = tmp_path / "study"
    study.mkdir()
    pd.DataFrame({"rms_e_px": [0.5, 1.0, 2.0], "diverged": [False, False, True]}).to_parquet(study / "table.parquet")
    r = _cli("sweep-plot", str(study), "--hist", "rms_e_px", fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == [str(study / study_cli.FIGURES / "hist-rms_e_px.png")]
    assert study_cli.FIGURES == "figures" and "OUT/figures/" in _subcommands()["sweep"].format_help()


@pytest.mark.parametrize("out,said", [("file", "a file, not a folder for the figures"),
                                      ("file/below", "cannot make the folder")])
def test_plot_into_a_folder_that_cannot_be_made_is_a_usage_error(out, said, short_log, tmp_path, fmu_dir):
    (tmp_path / "file").write_text("")
    r = _cli("plot", str(short_log), "--out", str(tmp_path / out), fmu_dir=fmu_dir)
    assert r.returncode == 2 and r.stdout == "" and said in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr


def test_validate_refuses_a_compare_log_no_rule_reads(short_log, fmu_dir, tmp_path):
    other = tmp_path / "pk.mcap"
    run_scenario(load_scenario("positioning-kinematic", ["stop_time=0.05"], fmu_dir=fmu_dir), RunOptions(output=other))
    r = _cli("validate", str(short_log), "--compare", str(other), fmu_dir=fmu_dir)
    assert r.returncode == 2 and r.stdout == "", r.stderr
    assert r.stderr == (f"scara-cosim: error: --compare {other}: a log of positioning-kinematic, but the rules of "
                        "tracking-compensated compare with tracking-dynamic, tracking-kinematic only\n")
    r = _cli("validate", str(other), "--compare", str(short_log), fmu_dir=fmu_dir)
    assert r.returncode == 2 and "no rule of positioning-kinematic compares with another log" in r.stderr


def _stderr_on_a_terminal(args, fmu_dir) -> tuple[int, str, str]:
    """Run the command with stderr a pseudo-terminal (as a person at a shell has it): exit status,
    stdout and everything written to the terminal."""
    import pty

    main_fd, child_fd = pty.openpty()
    env = {k: v for k, v in _env(fmu_dir).items() if k != "CI"}
    proc = subprocess.Popen([sys.executable, "-m", "cosim", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=child_fd)
    os.close(child_fd)
    out = proc.stdout.read().decode()
    chunks = []
    while True:
        try:
            data = os.read(main_fd, 65536)
        except OSError:          # EIO: the last writer has closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(main_fd)
    return proc.wait(timeout=60), out, b"".join(chunks).decode()


def test_validate_and_plot_show_progress_on_a_terminal_only(short_log, fmu_dir, tmp_path):
    rc, out, tty = _stderr_on_a_terminal(["validate", str(short_log)], fmu_dir)
    assert rc == 0 and out.endswith("13 passed, 0 failed, 4 skipped\n")
    shown = tty.split("\r")
    assert any(s.startswith(f"validate: reading {short_log} (") for s in shown), tty
    assert any(s.startswith("validate: rule 17 of 17: close_to_kinematic") for s in shown), tty
    assert any(re.match(r"validate: decoding the channels: chunk (\d+) of \1 ", s) for s in shown), tty
    assert tty.endswith("\r") and not tty.split("\r")[-2].strip()          # the line is cleared at the end
    rc, out, tty = _stderr_on_a_terminal(["plot", str(short_log), "--out", str(tmp_path / "f")], fmu_dir)
    assert rc == 0 and any(s.startswith("plot: decoding and drawing into") for s in tty.split("\r")), tty
    rc, out, tty = _stderr_on_a_terminal(["validate", str(short_log), "--quiet"], fmu_dir)
    assert rc == 0 and tty == ""
    r = _cli("plot", str(short_log), "--out", str(tmp_path / "g"), fmu_dir=fmu_dir)   # stderr a pipe
    assert r.returncode == 0 and r.stderr == ""


def test_a_compile_is_announced_once_and_an_up_to_date_build_not_at_all(tmp_path, capsys):
    from cosim import cli
    from cosim.fmu import build

    notice = cli.BuildNotice()
    with build.announce_builds(notice):
        first = build.build_component("target", tmp_path, fmi_version=2)
        build.build_component("target", tmp_path, fmi_version=2, force=True)     # a second compile: no second line
    with build.announce_builds(lambda *a: pytest.fail(f"announced an up-to-date build: {a}")):
        again = build.build_component("target", tmp_path, fmi_version=2)
    assert first.rebuilt and not again.rebuilt
    assert capsys.readouterr().err == (f"scara-cosim: building the FMUs into {first.path.parent} (first use or "
                                       "changed sources; 5-15 s)...\n")


@pytest.mark.slow
def test_the_first_run_says_it_builds_the_fmus_and_the_second_does_not(tmp_path):
    fresh = tmp_path / "fmus"
    args = ["run", "positioning-kinematic", "--set", "stop_time=0.05", "--no-log", "--fmu-dir", str(fresh)]
    first, second = (_cli(*args, fmu_dir=fresh) for _ in range(2))
    assert first.returncode == second.returncode == 0, first.stderr
    assert first.stderr == f"scara-cosim: building the FMUs into {fresh} (first use or changed sources; 5-15 s)...\n"
    assert second.stderr == ""


def test_the_program_freezes_the_collector_once_its_command_has_returned(fmu_dir):
    # so the interpreter's exit does not walk every object a command leaves (plot: matplotlib's)
    script = ("import gc, sys\nfrom cosim.cli import program\nsys.argv = ['scara-cosim', 'list']\n"
              "before = gc.get_freeze_count()\ncode = program()\nprint(before, gc.get_freeze_count() > 1000, code)")
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, env=_env(fmu_dir))
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "0 True 0"
