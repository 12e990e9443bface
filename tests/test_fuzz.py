"""The FMU fuzzer (tests/fuzz, docs/fuzzing.md) finds nothing: every component, FMI 2.0 and 3.0,
built with AddressSanitizer and UndefinedBehaviorSanitizer, survives a fixed-seed set of random
call sequences and forged states with no sanitizer report, crash, refused valid state or hang.
Slow (about two minutes on two cores): CI runs it in its slow pass."""

import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "fuzz"))
import fuzzing  # noqa: E402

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
