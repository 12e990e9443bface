"""scara-cosim: the command line. It parses arguments and delegates; nothing else.

Exit codes: 0 success, 1 the run failed (an FMU error, a build failure),
2 a usage or configuration error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def _error(message: str, code: int) -> int:
    print(f"scara-cosim: error: {message}", file=sys.stderr)
    return code


class _Progress:
    """A one-line progress bar on stderr; silent unless stderr is a terminal (and not CI)."""

    def __init__(self, stop_ns: int, enabled: bool):
        self.stop_ns = max(stop_ns, 1)
        self.enabled = enabled

    def __call__(self, t_ns: int) -> None:
        if self.enabled:
            frac = t_ns / self.stop_ns
            bar = "#" * int(30 * frac)
            sys.stderr.write(f"\r[{bar:<30}] {100 * frac:5.1f} %  t = {t_ns / 1e9:8.3f} s")
            sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\r" + " " * 60 + "\r")
            sys.stderr.flush()


def _cmd_run(args) -> int:
    from .run import RunOptions, run_scenario
    from .scenario import load_scenario

    overrides = list(args.set or [])
    if args.image is not None:
        overrides.append(f"log.image={'true' if args.image else 'false'}")
    if args.no_foxglove:
        overrides.append("log.foxglove=false")
    scenario = load_scenario(args.scenario, overrides, fmu_dir=args.fmu_dir)
    interactive = sys.stderr.isatty() and not os.environ.get("CI") and not args.quiet
    progress = _Progress(scenario.system.stop_ns, interactive)
    options = RunOptions(output=args.out, log=not args.no_log, debug_logging=args.debug_logging)
    summary = run_scenario(scenario, options, progress=progress)
    progress.done()
    print("\n".join(summary.lines()))
    if summary.outcome == "interrupted":
        return EXIT_INTERRUPTED
    if summary.outcome != "complete":
        for m in summary.result.messages:
            print(f"  {summary.result.failed_instance}: {m}", file=sys.stderr)
        return _error(summary.result.error or "run failed", EXIT_FAILED)
    return EXIT_OK


def _cmd_list(args) -> int:
    from .scenario import _read, shipped_scenarios

    for name, path in shipped_scenarios().items():
        data = _read(path)
        print(f"{name:24s} {data.get('stop_time', 0):8.4g} s  {data.get('description', '')}")
    return EXIT_OK


def _cmd_build(args) -> int:
    from . import build

    for b in build.build_all(args.fmu_dir, force=args.force):
        print(f"{'built  ' if b.rebuilt else 'current'} {b.path}")
    return EXIT_OK


def _cmd_info(args) -> int:
    from fmpy import read_model_description

    from . import build

    path = Path(args.fmu)
    if not path.is_file():
        built = {b.name: b.path for b in build.build_all(args.fmu_dir)}
        if args.fmu not in built:
            return _error(f"{args.fmu}: no such FMU file or component (components: {', '.join(built)})",
                          EXIT_CONFIG)
        path = built[args.fmu]
    md = read_model_description(str(path))
    print(f"{md.modelName} (FMI {md.fmiVersion}, co-simulation): {md.description or ''}")
    print(f"{'name':16s} {'causality':10s} {'type':8s} {'start':>22s} {'unit':8s} description")
    for v in md.modelVariables:
        start = "" if v.start is None else str(v.start)
        unit = v.unit or (v.declaredType.unit if v.declaredType else "") or ""
        print(f"{v.name:16s} {v.causality:10s} {v.type:8s} {start:>22s} {unit:8s} {v.description or ''}")
    return EXIT_OK


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="scara-cosim", description=(
        "Adaptive 3-D visual servoing of a SCARA robot as an FMI co-simulation "
        "(Sarapura, Roberti, Carelli 2021)."))
    p.add_argument("--version", action="version", version=f"scara-cosim {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run a scenario and write its MCAP log",
                       description="Run a shipped scenario (see 'list') or a scenario TOML file.")
    r.add_argument("scenario", help="shipped scenario name or path to a scenario .toml")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key: INSTANCE.PARAMETER=VALUE (e.g. camera.delay_frames=2), "
                        "INSTANCE.step=SECONDS, or a top-level key (stop_time=5, algorithm=jacobi); repeatable")
    r.add_argument("--out", type=Path, help="log file (default: logs/<scenario>-<UTC time>.mcap)")
    r.add_argument("--no-log", action="store_true", help="do not write a log (timing runs)")
    image = r.add_mutually_exclusive_group()
    image.add_argument("--image", dest="image", action="store_true", default=None,
                       help="add the rendered camera image and its annotations to the log (--set log.image=true; "
                            "costly at 1000 fps: see --set log.image_step=SECONDS)")
    image.add_argument("--no-image", dest="image", action="store_false",
                       help="leave the camera image out even if the scenario asks for it (--set log.image=false)")
    r.add_argument("--no-foxglove", action="store_true",
                   help="leave every Foxglove topic (/tf, /scene, camera) out of the log (--set log.foxglove=false)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--debug-logging", action="store_true", help="turn on the FMUs' debug logging")
    r.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/)")
    r.set_defaults(func=_cmd_run)

    s = sub.add_parser("list", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_list)

    b = sub.add_parser("build", help="build the component FMUs (only what changed)")
    b.add_argument("--force", action="store_true", help="rebuild everything")
    b.add_argument("--fmu-dir", type=Path, help="output folder (default: fmus/)")
    b.set_defaults(func=_cmd_build)

    i = sub.add_parser("info", help="list an FMU's variables, units and causality")
    i.add_argument("fmu", help="an .fmu file or a component name (Plant, Camera, Target, ...)")
    i.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/)")
    i.set_defaults(func=_cmd_info)
    return p


def main(argv: list[str] | None = None) -> int:
    from .build import BuildError
    from .system import ConfigError

    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        return _error(str(exc), EXIT_CONFIG)
    except BuildError as exc:
        return _error(str(exc), EXIT_FAILED)
    except KeyboardInterrupt:
        return _error("interrupted", EXIT_INTERRUPTED)
    except OSError as exc:
        return _error(f"{exc.filename or ''}: {exc.strerror or exc}", EXIT_FAILED)


if __name__ == "__main__":
    sys.exit(main())
