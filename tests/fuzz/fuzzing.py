"""Build and run the FMU fuzzer (tests/fuzz/fmu_fuzz.c) against sanitizer builds of the components.

Each (component, FMI version) gets its own executable: the harness compiled together with the
component's model.c, its generated variables.c and the shared FMI layer, all with
``-fsanitize=address,undefined -fno-sanitize-recover=all``, so any out-of-bounds access,
use-after-free, leak or undefined behaviour aborts the case that caused it. docs/fuzzing.md
says how to run and replay it.

    python tests/fuzz/fuzzing.py [--cases N] [--seed S] [--fmi 2 3] [--components DIR] [component ...]
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from cosim.fmu import build, codegen
from cosim.fmu.spec import COMPONENT_FOLDERS, COMPONENTS_DIR, load_component

__all__ = ["FuzzResult", "build_harness", "dump_state", "run_fuzz", "SANITIZE", "DEFAULT_SEED"]

HARNESS = Path(__file__).with_name("fmu_fuzz.c")
SANITIZE = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")
CFLAGS = ("-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Wpedantic", "-Werror")
DEFAULT_SEED = 20261215
# sanitizer reports abort the case; leaks are reported at the child's exit
SANITIZER_ENV = {"ASAN_OPTIONS": "abort_on_error=1:detect_leaks=1:allocator_may_return_null=1",
                 "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}


@dataclass(frozen=True)
class FuzzResult:
    """One harness run: `cases` cases of `model` (FMI `fmi_version`) in `seconds`, `findings` of them failed."""

    model: str
    fmi_version: int
    seed: int
    cases: int
    findings: int
    seconds: float
    output: str       # the harness's stdout and stderr (the findings' sanitizer reports)


def build_harness(folder: str, fmi_version: int, out_dir: Path, components: Path = COMPONENTS_DIR) -> Path:
    """Compile the fuzzer for component `folder` (a COMPONENT_FOLDERS entry) into out_dir, from the
    sources in `components` (the checkout's by default; another revision's to fuzz old code)."""
    components = Path(components)
    spec = load_component(components / folder)
    gen = out_dir / f"gen-{folder}"
    gen.mkdir(parents=True, exist_ok=True)
    (gen / "variables.h").write_text(codegen.variables_header(spec))
    (gen / "variables.c").write_text(codegen.variables_source(spec))
    fmi = components / "fmi"
    sources = [HARNESS, gen / "variables.c", components / folder / "model.c", fmi / "fmi_instance.c",
               fmi / "solver.c", fmi / f"fmi{fmi_version}_wrapper.c"]
    exe = out_dir / f"fuzz-{spec.name}-fmi{fmi_version}"
    cc = shlex.split(os.environ.get("CC", "cc"))
    command = [*cc, *CFLAGS, *SANITIZE, f"-DFUZZ_FMI={fmi_version}", f"-I{gen}", f"-I{components / folder}",
               f"-I{fmi}", f"-I{build.FMI_HEADER_DIRS[fmi_version]}", *map(str, sources), "-o", str(exe), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"building the fuzzer for {spec.name} failed:\n{result.stderr}")
    return exe


def dump_state(exe: Path, path: Path) -> Path:
    """A valid serialized state of the harness's component, for the other components' cross cases."""
    subprocess.run([str(exe), "--dump-state", str(path)], check=True, env={**os.environ, **SANITIZER_ENV})
    return path


def run_fuzz(exe: Path, cases: int, seed: int = DEFAULT_SEED, foreign: list[Path] = (), timeout: int = 10) -> FuzzResult:
    """Run `cases` cases; the harness forks one child per case and counts the children that fail."""
    args = [str(exe), "--cases", str(cases), "--seed", str(seed), "--timeout", str(timeout)]
    for f in foreign:
        args += ["--foreign", str(f)]
    start = time.monotonic()
    proc = subprocess.run(args, capture_output=True, text=True, env={**os.environ, **SANITIZER_ENV})
    seconds = time.monotonic() - start
    output = proc.stdout + proc.stderr
    m = re.search(r"fuzz (\w+) FMI (\d): seed (\d+), (\d+) cases, (\d+) findings", proc.stdout)
    if not m:
        raise RuntimeError(f"{exe.name} gave no summary (exit {proc.returncode}):\n{output[-4000:]}")
    return FuzzResult(m[1], int(m[2]), int(m[3]), int(m[4]), int(m[5]), seconds, output)


def fuzz_all(out_dir: Path, cases: int, seed: int = DEFAULT_SEED, folders=COMPONENT_FOLDERS,
             fmi_versions=(2, 3), jobs: int | None = None, components: Path = COMPONENTS_DIR) -> list[FuzzResult]:
    """Build every harness, dump one state per component, then fuzz each against the others' states
    (`jobs` harnesses at a time, one per core by default)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = [(f, v) for v in fmi_versions for f in folders]
    with ThreadPoolExecutor(jobs or os.cpu_count() or 1) as pool:
        exes = dict(zip(keys, pool.map(lambda k: build_harness(k[0], k[1], out_dir, components), keys)))
        states = {f: dump_state(exes[(f, fmi_versions[0])], out_dir / f"{f}.state") for f in folders}
        return list(pool.map(lambda k: run_fuzz(exes[k], cases, seed, [p for g, p in states.items() if g != k[0]]),
                             keys))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(COMPONENT_FOLDERS), metavar="component")
    parser.add_argument("--cases", type=int, default=400)
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    parser.add_argument("--fmi", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--verbose", action="store_true", help="print the last part of each finding's output")
    parser.add_argument("--out", type=Path, default=Path("build/fuzz"))
    parser.add_argument("--components", type=Path, default=COMPONENTS_DIR,
                        help="component sources to fuzz (default: this checkout's), e.g. an older revision's")
    args = parser.parse_args(argv)
    results = fuzz_all(args.out, args.cases, args.seed, args.names, tuple(args.fmi), components=args.components)
    for r in results:
        print(f"{r.model:<17} FMI {r.fmi_version}: {r.cases} cases, {r.findings} findings, {r.seconds:.1f} s")
        if r.findings:
            print(r.output[-6000:] if args.verbose else "\n".join(
                line for line in r.output.splitlines() if "FINDING" in line or "runtime error" in line
                or "ERROR: AddressSanitizer" in line or "SUMMARY" in line))
    return 1 if any(r.findings for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
