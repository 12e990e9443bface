"""The fuzzers (tests/fuzz, docs/fuzzing.md) find nothing. The FMU fuzzer: every component, FMI 2.0
and 3.0, built with AddressSanitizer and UndefinedBehaviorSanitizer, survives a fixed-seed set of
random call sequences and forged states with no sanitizer report, crash, refused valid state or
hang. The scenario fuzzer: damaged scenario files and --set lists through run, analyze and export
give no traceback, exit 0, 1 or 2 (one 'error:' line for 2), and write nothing outside logs/. The
log fuzzer: damaged and crafted logs through validate and plot give no traceback, stay within the
memory bound, and never pass validation without their run record. Each prints its counts.
Slow (one to two minutes each on two cores): CI runs them in its slow pass."""

import multiprocessing
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "fuzz"))
import clichild  # noqa: E402
import fuzzing  # noqa: E402
import log_fuzz  # noqa: E402
import scenario_fuzz  # noqa: E402

pytestmark = pytest.mark.slow

CASES = 800
"""Cases per component and FMI version (10 harnesses): the fixed seed makes the set the same in every run."""


def test_fuzzer_finds_nothing(tmp_path, capsys):
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    results = fuzzing.fuzz_all(tmp_path, CASES)
    with capsys.disabled():
        print()
        for r in results:
            print(f"fuzz {r.model:<17} FMI {r.fmi_version}: seed {r.seed}, {r.cases} cases, {r.findings} findings, "
                  f"{r.seconds:.1f} s")
        print(f"fuzz total: {sum(r.cases for r in results)} cases, {sum(r.findings for r in results)} findings")
    assert len(results) == 10 and all(r.cases == CASES for r in results)
    failed = [r for r in results if r.findings]
    assert not failed, "\n\n".join(f"{r.model} FMI {r.fmi_version}:\n{r.output[-6000:]}" for r in failed)


SCENARIO_CASES = 300
"""Scenario fuzzer cases (tests/fuzz/scenario_fuzz.py), fixed seed: about 45 s on two idle cores."""
LOG_CASES = 200
"""Log fuzzer cases (tests/fuzz/log_fuzz.py), fixed seed, one in ten a plot: about a minute on two idle cores."""


def test_scenario_fuzzer_finds_nothing(fmu_dir, capsys):
    result = scenario_fuzz.fuzz(SCENARIO_CASES, fmu_dir=fmu_dir, out=lambda line: None)
    with capsys.disabled():
        print("\n" + result.line())
    assert result.cases == SCENARIO_CASES and sum(result.outcomes.values()) == SCENARIO_CASES
    # the mix must reach runs that complete, not only refusals
    assert result.outcomes["exit 0"] >= SCENARIO_CASES // 10, result.line()
    assert not result.findings, "\n".join(result.findings)


def test_log_fuzzer_finds_nothing(fmu_dir, capsys):
    # In a fresh interpreter: a forked case's peak RSS counts the pages it shares with its parent until
    # it execs, so forked from this session (grown by the slow tests before it: 248 MiB seen in CI
    # against 156 standalone) it would measure the session as much as the case.
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        result = pool.submit(log_fuzz.fuzz, LOG_CASES, fmu_dir=fmu_dir, out=clichild.discard).result()
    with capsys.disabled():
        print("\n" + result.line())
    assert result.cases == LOG_CASES and sum(result.outcomes.values()) == LOG_CASES
    assert result.outcomes["validate exit 0"] and result.outcomes["validate exit 1"] and \
        result.outcomes["validate exit 2"], result.line()
    assert not result.findings, "\n".join(map(str, result.findings))
