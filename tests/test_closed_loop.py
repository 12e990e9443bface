"""The closed loop as one FMU (cosim/closed_loop.py, `scara-cosim export --fmu`).

The FMU runs in fmpy and, as a single slave, in libcosim and ecos. Inside, fmpy's
container steps every component, then copies the connections one after the
other; the component FMUs compute outputs from their current inputs when read,
so with the connections copied in data-flow order a value passes a chain of
feedthrough components within the same pass. Measured: that is exactly our
master's Gauss-Seidel exchange (difference 0.0 on positioning, round-off on
tracking), not Jacobi's: no step is added, and the Jacobi master differs by the
extra step's effect (0.03 rad in q). Tests pin both.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from cosim import cli
from cosim.export.closed_loop import write_closed_loop_fmu
from cosim.system.scenario import load_scenario

from engines import ROUND_OFF, fmu_in_ecos, fmu_in_libcosim, ours

pytestmark = pytest.mark.slow   # every test exports (and compiles) a closed-loop FMU

SIGNALS = [("plant", "q"), ("visual_controller", "e"), ("visual_controller", "p_hat")]
CASE = ("positioning-kinematic", ["stop_time=1"])


def _names(signal):
    return [f"{signal[0]}.{signal[1]}[{i}]" for i in (1, 2, 3)]


@pytest.fixture(scope="module")
def exported(fmu_dir, tmp_path_factory):
    """The closed-loop FMU of CASE and our master's rows under both algorithms."""
    folder = tmp_path_factory.mktemp("closed_loop")
    scenario = load_scenario(CASE[0], CASE[1], fmu_dir=fmu_dir)
    fmu = write_closed_loop_fmu(scenario, folder / "loop.fmu")
    gs = ours(scenario, folder / "gs.mcap", SIGNALS)
    jacobi = ours(load_scenario(CASE[0], CASE[1] + ["algorithm=jacobi"], fmu_dir=fmu_dir),
                  folder / "jacobi.mcap", SIGNALS)
    return scenario, fmu, gs, jacobi


def _fmpy_rows(fmu, stop, step):
    result = simulate_fmu(str(fmu), stop_time=stop, output_interval=step,
                          output=[n for s in SIGNALS for n in _names(s)])
    return {s: np.column_stack([result[n] for n in _names(s)]) for s in SIGNALS}


def _max_diff(a: dict, b: dict) -> dict:
    return {s: float(np.max(np.abs(a[s] - b[s]))) for s in SIGNALS}


def test_closed_loop_fmu_is_valid_and_exposes_the_loop(exported):
    _, fmu, _, _ = exported
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    for s in SIGNALS:
        assert set(_names(s)) <= outputs
    assert {u.variable.name for u in md.outputs} == outputs   # ModelStructure lists every output
    assert not [v for v in md.modelVariables if v.causality == "input"]   # a closed loop
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
    assert "binaries/linux64/container_fmu.so" in names and "Container.zip" not in names
    assert not [n for n in names if n.startswith("binaries/") and not n.startswith("binaries/linux64/")]
    assert {f"resources/{m}/modelDescription.xml" for m in ("Plant", "Camera", "Target", "VisualController")} <= names


def test_parameters_are_the_scenarios_baked_in(exported, tmp_path):
    scenario, fmu, _, _ = exported
    md = read_model_description(str(fmu))
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    inner = {}
    with zipfile.ZipFile(fmu) as z:
        for name in ("Plant", "Camera", "Target", "VisualController"):
            (tmp_path / name).mkdir()
            (tmp_path / name / "modelDescription.xml").write_bytes(z.read(f"resources/{name}/modelDescription.xml"))
            inner[name] = read_model_description(str(tmp_path / name / "modelDescription.xml"))
    count = 0
    for inst in scenario.system.instances:
        for v in inner[inst.fmu].modelVariables:
            if v.causality != "parameter":
                continue
            expected = scenario.parameters[inst.name].get(v.name, v.start)
            got = params.pop(f"{inst.name}.{v.name}").start
            if v.type == "Real":
                assert float(got) == float(expected), (inst.name, v.name)
            elif v.type == "Boolean":
                assert str(got).lower() == str(expected).lower(), (inst.name, v.name)
            else:
                assert int(got) == int(expected), (inst.name, v.name)
            count += 1
    # every parameter of the five instances, none extra: 71, and since the camera became a sensor 14 more
    # on each of the two cameras (field of view, unmeasured, drops, 2 x 4 occlusion times, outliers) and the
    # controller's `missing`
    assert not params and count == 71 + 2 * 14 + 1
    # the scenario's own values, not the FMU defaults: the target's centre and the plant's mode
    start = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    assert float(start["target.centre[2]"]) == -0.61 and int(start["plant.mode"]) == 0


def test_fmpy_runs_it_exactly_like_our_gauss_seidel_master(exported, agreement):
    scenario, fmu, gs, jacobi = exported
    rows = _fmpy_rows(fmu, 1.0, 0.001)
    vs_gs, vs_jacobi = _max_diff(rows, gs), _max_diff(rows, jacobi)
    agreement("fmpy     closed-loop FMU vs Gauss-Seidel  " + "  ".join(f"{s[0]}.{s[1]} {d:.3g}" for s, d in vs_gs.items()))
    agreement("fmpy     closed-loop FMU vs Jacobi        " + "  ".join(f"{s[0]}.{s[1]} {d:.3g}" for s, d in vs_jacobi.items()))
    assert all(d == 0.0 for d in vs_gs.values()), vs_gs
    assert vs_jacobi[("plant", "q")] > 1e-6, vs_jacobi   # Jacobi's extra step is visible: not what runs inside


def test_libcosim_and_ecos_run_the_closed_loop_fmu(exported, agreement):
    _, fmu, gs, _ = exported
    after_each_step = {s: gs[s][1:] for s in SIGNALS}
    for engine, rows in (("libcosim", fmu_in_libcosim(fmu, SIGNALS, 1000, 1_000_000)),
                         ("ecos", fmu_in_ecos(fmu, SIGNALS, 1000, 0.001))):
        diffs = _max_diff(rows, after_each_step)
        agreement(f"{engine:8s} closed-loop FMU vs Gauss-Seidel  "
                  + "  ".join(f"{s[0]}.{s[1]} {d:.3g}" for s, d in diffs.items()))
        assert all(d == 0.0 for d in diffs.values()), (engine, diffs)


def test_compensated_loop_listed_backwards_matches(fmu_dir, tmp_path):
    # the full cascade with the paper's gains (stable under Gauss-Seidel), 0.3 s, with its
    # connections listed backwards: the export sorts them into the exchange order itself
    base = load_scenario("tracking-compensated", fmu_dir=fmu_dir)
    backwards = ",\n".join(f'"{c.strip()}"' for c in reversed(base.data["connections"]))
    path = tmp_path / "backwards.toml"
    path.write_text(f'extends = "tracking-compensated"\nstop_time = 0.3\nconnections = [\n{backwards}\n]\n')
    scenario = load_scenario(str(path), fmu_dir=fmu_dir)
    assert str(scenario.system.connections[-1]) == "target.x_d[3] -> target_camera.p[3]"
    fmu = write_closed_loop_fmu(scenario, tmp_path / "backwards.fmu")
    rows = _fmpy_rows(fmu, 0.3, 0.001)
    gs = ours(scenario, tmp_path / "gs.mcap", SIGNALS)
    diffs = _max_diff(rows, gs)
    # not bit-equal here (measured 4e-14 in q): the spiral target makes round-off in the times matter
    assert all(d <= ROUND_OFF[s] for s, d in diffs.items()), diffs


def test_export_fmu_is_deterministic_and_always_gauss_seidel(exported, fmu_dir, tmp_path, capsys):
    # the same scenario asked for with Jacobi: byte for byte the same FMU, and the export says so
    _, first, _, _ = exported
    again = tmp_path / "again.fmu"
    assert cli.main(["export", CASE[0], "--fmu", str(again), "--fmu-dir", str(fmu_dir),
                     *[a for o in CASE[1] for a in ("--set", o)], "--set", "algorithm=jacobi"]) == 0
    assert again.read_bytes() == first.read_bytes()
    out, err = capsys.readouterr()
    assert str(again) in out and "exchanges in Gauss-Seidel order" in err


def test_multi_rate_loop_nests_containers_and_matches_gauss_seidel(fmu_dir, tmp_path, agreement):
    # 200 fps: target, cameras and controller at 5 ms in the outer container, plant and
    # compensator at 1 ms in a nested one
    scenario = load_scenario("realistic-200fps", ["stop_time=0.5"], fmu_dir=fmu_dir)
    fmu = write_closed_loop_fmu(scenario, tmp_path / "r.fmu")
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as z:
        inner = [n for n in z.namelist() if n.endswith("/container.json") and n.count("/") > 1]
    assert inner == ["resources/realistic-200fps_1000us/resources/container.json"]
    gs = ours(scenario, tmp_path / "gs.mcap", SIGNALS)
    gs_5ms = {("plant", "q"): gs[("plant", "q")][::5], **{s: gs[s] for s in SIGNALS[1:]}}
    diffs = _max_diff(_fmpy_rows(fmu, 0.5, 0.005), gs_5ms)
    agreement("fmpy     nested closed-loop FMU (1/5 ms) vs Gauss-Seidel  "
              + "  ".join(f"{s[0]}.{s[1]} {d:.3g}" for s, d in diffs.items()))
    assert all(d <= ROUND_OFF[s] for s, d in diffs.items()), diffs
    # and in libcosim, as a single slave stepped at the outer container's 5 ms
    rows = fmu_in_libcosim(fmu, SIGNALS, 100, 5_000_000)
    diffs = _max_diff(rows, {s: r[1:] for s, r in gs_5ms.items()})
    assert all(d <= ROUND_OFF[s] for s, d in diffs.items()), diffs


def test_steps_that_do_not_nest_are_refused_with_the_reason(fmu_dir, tmp_path, capsys):
    code = cli.main(["export", "positioning-kinematic", "--fmu", str(tmp_path / "x.fmu"), "--fmu-dir", str(fmu_dir),
                     "--set", "target.step=0.002", "--set", "camera.step=0.003"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "step of camera (0.003 s) is not a multiple of the step of target (0.002 s)" in err
    assert not (tmp_path / "x.fmu").exists()
