"""Jobs in forked copies (cosim.analysis.forked, how plot draws a log's figures): results in job
order, a job's exception raised in the caller, a copy that dies named, and a copy that is
interrupted never carries on as the caller."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cosim.analysis.forked import run_forked

REPO = Path(__file__).resolve().parent.parent


def test_results_come_back_in_job_order_from_every_copy():
    jobs = [lambda k=k: (k, os.getpid()) for k in range(5)]
    results = run_forked(jobs, workers=2)
    assert [k for k, _ in results] == list(range(5))
    assert len({pid for _, pid in results}) == 2          # this process and one copy


def test_the_first_failing_job_in_order_is_raised_here():
    def fail(k):
        raise ValueError(f"job {k}")
    jobs = [lambda: 0, lambda: fail(1), lambda: 2, lambda: fail(3)]
    with pytest.raises(ValueError, match="job 1"):
        run_forked(jobs, workers=2)


def test_a_copy_that_dies_is_named():
    jobs = [lambda: 0, lambda: os._exit(3)]
    with pytest.raises(RuntimeError, match="job 1 died"):
        run_forked(jobs, workers=2)


def test_an_interrupted_copy_does_not_return_into_the_callers_code():
    # in a process of its own: a copy that carried on would run its caller's handlers (the CLI's
    # "interrupted" line, exit 130) as if it were the caller
    script = textwrap.dedent("""
        import os
        from cosim.analysis.forked import run_forked
        def interrupted():
            raise KeyboardInterrupt
        try:
            run_forked([lambda: 0, interrupted], workers=2)
        except RuntimeError as exc:
            print("caller", os.getpid(), exc, flush=True)
        except KeyboardInterrupt:
            print("interrupted", os.getpid(), flush=True)
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    lines = r.stdout.splitlines()
    assert r.returncode == 0 and len(lines) == 1 and "job 1 died" in lines[0], r.stdout + r.stderr
