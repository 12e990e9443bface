"""Jobs in forked copies (cosim.analysis.forked, how plot draws a log's figures): results in job
order, a job's exception raised in the caller, a copy that dies named, and a copy that is
interrupted never carries on as the caller.

Each case runs in a Python of its own: run_forked forks only when no other thread runs, and a
pytest-xdist worker has threads of its own."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _run(body: str) -> list[str]:
    script = "import os\nfrom cosim.analysis.forked import run_forked\n" + textwrap.dedent(body)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout.splitlines()


def test_results_come_back_in_job_order_from_every_copy():
    lines = _run("""
        results = run_forked([lambda k=k: (k, os.getpid()) for k in range(5)], workers=2)
        print([k for k, _ in results], len({pid for _, pid in results}), os.getpid() in {p for _, p in results})
    """)
    assert lines == ["[0, 1, 2, 3, 4] 5 False"]       # a copy of its own per job, none in this process


def test_the_first_failing_job_in_order_is_raised_here():
    lines = _run("""
        def fail(k):
            raise ValueError(f"job {k}")
        try:
            run_forked([lambda: 0, lambda: fail(1), lambda: 2, lambda: fail(3)], workers=2)
        except ValueError as exc:
            print(exc)
    """)
    assert lines == ["job 1"]


def test_a_copy_that_dies_is_named():
    lines = _run("""
        try:
            run_forked([lambda: 0, lambda: os._exit(3)], workers=2)
        except RuntimeError as exc:
            print(exc)
    """)
    assert lines == ["the process drawing job 1 died"]


def test_an_interrupted_copy_does_not_return_into_the_callers_code():
    # a copy that carried on would run its caller's handlers (the CLI's "interrupted" line, exit
    # 130) as if it were the caller
    lines = _run("""
        def interrupted():
            raise KeyboardInterrupt
        try:
            run_forked([lambda: 0, interrupted], workers=2)
        except RuntimeError as exc:
            print("caller", exc, flush=True)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
    """)
    assert lines == ["caller the process drawing job 1 died"]


def test_the_next_job_starts_when_any_copy_ends_not_the_first_started(tmp_path):
    # job 0 runs until job 3 has run: with two copies, job 3 can start only if the ends of jobs 1
    # and 2 each free a copy while job 0 still runs
    flag = tmp_path / "job3-ran"
    lines = _run(f"""
        import time
        from pathlib import Path
        flag = Path({str(flag)!r})
        def first():
            end = time.monotonic() + 20
            while not flag.exists() and time.monotonic() < end:
                time.sleep(0.01)
            return flag.exists()
        print(run_forked([first, lambda: 1, lambda: 2, lambda: flag.touch() or 3], workers=2))
    """)
    assert lines == ["[True, 1, 2, 3]"]
