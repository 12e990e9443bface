"""Cross-runs: the exported SSP in libcosim and ecos against our master in Jacobi mode.

Same FMUs, same algorithm (all three are Jacobi with consistent initial values),
so the trajectories must agree to round-off. ecos agrees to the last bit on
positioning and to ~1e-14 (round-off) on tracking. libcosim converts its integer-ns times to
seconds by multiplying by 1e-9 where we divide by 1e9; the communication points
then differ by an ulp at some steps, which the target trajectory and the
adaptive laws carry on: measured below 1e-11 over these runs. The tolerances
(engines.ROUND_OFF: 1e-9 rad or m, 1e-6 px, 1e-12 1/px) are orders above that and
far below any modelling effect (one step of delay changes q by ~1e-2 rad).

Multi-rate (the 200 fps scenario): libcosim transfers a connection between
instances of different rates only on ticks where both are due, which is our
master's rule, so it must agree too; ecos transfers every base tick, so its fast
instances see a slow instance's end-of-step value early: that difference is
measured and printed, and asserted to be a real one (not round-off), so the
README's note stays true.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.system.scenario import load_scenario
from cosim.export.ssp import PARAMETER_SET, write_ssp

from engines import REQUIRE_ENV, ROUND_OFF, ecos_run, libcosim_run, ours, require

# (instance, array variable): q is plant state, p_hat controller state, e = s - s_d from the controller's inputs
SIGNALS = [("plant", "q"), ("visual_controller", "e"), ("visual_controller", "p_hat")]
FROM_INPUTS = {("visual_controller", "e")}
TOLERANCE = ROUND_OFF

# The paper's tracking gain lambda_y = 610/s does not survive Jacobi's extra step of delay:
# our master, libcosim and ecos all stop at t = 11 ms on the same NaN in q. 300/s does.
CASES = {
    "positioning-kinematic": ("positioning-kinematic", ["stop_time=1"]),
    "tracking-compensated": ("tracking-compensated", ["stop_time=0.5", "visual_controller.lambda=[60,300,20]"]),
}


def _aligned(mine: np.ndarray, theirs: np.ndarray, decimation: int, lag: int):
    """Pair our rows (one per instance tick, tick r at base tick r * decimation) with an
    engine's rows (one after each base step j): row r goes with sample j = r * decimation - lag."""
    pairs = [(r, r * decimation - lag) for r in range(len(mine)) if 0 <= r * decimation - lag < len(theirs)]
    rows, samples = zip(*pairs)
    return mine[list(rows)], theirs[list(samples)]


def _differences(scenario, mine: dict, theirs: dict, engine: str) -> dict:
    """Max |ours - engine| per signal, each engine's rows aligned by its sampling rule (engines.py)."""
    base = scenario.system.base_step_ns
    out = {}
    for signal in SIGNALS:
        decimation = scenario.system.instance(signal[0]).step_ns // base
        lag = 1
        if engine == "libcosim" and signal in FROM_INPUTS:
            # cached at the end of the instance's step, before the transfer: the inputs of its start
            lag = 1 - decimation
        a, b = _aligned(mine[signal], theirs[signal], decimation, lag)
        assert len(a) >= 50, f"too few samples compared for {signal}"
        out[signal] = float(np.max(np.abs(a - b)))
    return out


def _line(engine: str, case: str, diffs: dict) -> str:
    return f"{engine:8s} {case:26s} " + "  ".join(f"{i}.{v} {d:.3g}" for (i, v), d in diffs.items())


_RUNS: dict = {}


def _run_all(name, overrides, fmu_dir, tmp_path_factory):
    """Scenario, its SSP, its number of base steps and our master's rows: once per case and session."""
    key = (name, tuple(overrides))
    if key not in _RUNS:
        folder = tmp_path_factory.mktemp("crossrun")
        scenario = load_scenario(name, overrides + ["algorithm=jacobi"], fmu_dir=fmu_dir)
        ssp = write_ssp(scenario, folder / f"{scenario.name}.ssp")
        n_steps = (scenario.system.stop_ns - scenario.system.start_ns) // scenario.system.base_step_ns
        _RUNS[key] = scenario, ssp, n_steps, ours(scenario, folder / "ours.mcap", SIGNALS)
    return _RUNS[key]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_libcosim_agrees_with_our_jacobi_master(case, fmu_dir, tmp_path_factory, agreement):
    scenario, ssp, n_steps, mine = _run_all(*CASES[case], fmu_dir, tmp_path_factory)
    theirs = libcosim_run(ssp, SIGNALS, n_steps)
    diffs = _differences(scenario, mine, theirs, "libcosim")
    agreement(_line("libcosim", case, diffs))
    for signal, d in diffs.items():
        assert d <= TOLERANCE[signal], (signal, d)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_ecos_agrees_with_our_jacobi_master(case, fmu_dir, tmp_path_factory, agreement):
    scenario, ssp, n_steps, mine = _run_all(*CASES[case], fmu_dir, tmp_path_factory)
    theirs = ecos_run(ssp, SIGNALS, n_steps, scenario.system.base_step_ns / 1e9, PARAMETER_SET)
    diffs = _differences(scenario, mine, theirs, "ecos")
    agreement(_line("ecos", case, diffs))
    for signal, d in diffs.items():
        assert d <= TOLERANCE[signal], (signal, d)


MULTI_RATE = ("realistic-200fps", ["stop_time=0.5"])


@pytest.mark.slow
def test_multi_rate_libcosim_holds_like_our_master(fmu_dir, tmp_path_factory, agreement):
    scenario, ssp, n_steps, mine = _run_all(*MULTI_RATE, fmu_dir, tmp_path_factory)
    assert scenario.system.instance("visual_controller").step_ns == 5 * scenario.system.base_step_ns
    theirs = libcosim_run(ssp, SIGNALS, n_steps)
    diffs = _differences(scenario, mine, theirs, "libcosim")
    agreement(_line("libcosim", "realistic-200fps (1/5 ms)", diffs))
    for signal, d in diffs.items():
        assert d <= TOLERANCE[signal], (signal, d)


@pytest.mark.slow
def test_multi_rate_ecos_transfers_every_base_tick(fmu_dir, tmp_path_factory, agreement):
    scenario, ssp, n_steps, mine = _run_all(*MULTI_RATE, fmu_dir, tmp_path_factory)
    theirs = ecos_run(ssp, SIGNALS, n_steps, scenario.system.base_step_ns / 1e9, PARAMETER_SET)
    diffs = _differences(scenario, mine, theirs, "ecos")
    agreement(_line("ecos", "realistic-200fps (1/5 ms)", diffs) + "  (different rule: see README)")
    # a semantic difference, not round-off: the plant sees the controller's command earlier
    assert diffs[("plant", "q")] > 1e3 * TOLERANCE[("plant", "q")], diffs


def test_a_missing_engine_fails_when_ci_requires_it(monkeypatch):
    monkeypatch.setenv(REQUIRE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="no_such_engine is required here"):
        require("no_such_engine")
    monkeypatch.delenv(REQUIRE_ENV)
    with pytest.raises(pytest.skip.Exception):
        require("no_such_engine")
