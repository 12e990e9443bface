"""scara-cosim: the command line. It parses arguments and delegates; nothing else.

Exit codes: 0 success, 1 the run failed (an FMU error, a build failure),
2 a usage or configuration error, 128 + the signal's number when a stop signal
ended a run (130 Ctrl-C/SIGINT, 143 SIGTERM, 129 SIGHUP; the log is finished
first, as a ``.partial`` file marked interrupted), 130 too for Ctrl-C elsewhere.
A reader that closes the pipe early (``scara-cosim validate LOG | head``) ends the
output quietly: nothing on stderr, and the exit status the command would have had
(``validate``: 0 or 1 by its verdict; every other command 0), not 141 or 1: what a
reader did not want to see changes nothing about the command.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import signal
import sys
from pathlib import Path

from .console import BuildNotice, Progress, print_out, size_text, status_for, stdout_closed

__all__ = ["main"]

EXIT_OK, EXIT_FAILED, EXIT_CONFIG, EXIT_INTERRUPTED = 0, 1, 2, 130


def _error(message: str, code: int) -> int:
    """Each line of `message` on stderr as "scara-cosim: error: LINE" (a scenario with three mistakes
    has three lines); `code` back."""
    for line in message.splitlines() or [""]:
        print(f"scara-cosim: error: {line}", file=sys.stderr)
    return code


def _load(args, overrides):
    from .fmu.build import announce_builds
    from .run import prepare_scenario

    args.build_notice = BuildNotice(getattr(args, "quiet", False))
    with announce_builds(args.build_notice):
        return prepare_scenario(args.scenario, overrides, fmu_dir=args.fmu_dir)


def _cmd_run(args) -> int:
    from .run import RunOptions, run_scenario

    overrides = list(args.set or [])
    if args.fmi:
        overrides.append(f"fmi_version={args.fmi}")
    if args.image is not None:
        overrides.append(f"log.image={'true' if args.image else 'false'}")
    if args.no_foxglove:
        overrides.append("log.foxglove=false")
    scenario = _load(args, overrides)
    interactive = sys.stderr.isatty() and not os.environ.get("CI") and not args.quiet
    progress = Progress(scenario.system.stop_ns, interactive, lines=args.progress_lines)
    options = RunOptions(output=args.out, log=not args.no_log, debug_logging=args.debug_logging, force=args.force,
                         realtime=args.realtime, engine=args.engine)
    if args.realtime is not None and not args.realtime > 0:
        return _error(f"--realtime {args.realtime}: the factor must be positive", EXIT_CONFIG)
    step = args.live_image_step
    if step is not None and not (math.isfinite(step) and step >= 0):
        return _error(f"--live-image-step {step}: give 0 (every frame) or a positive number of seconds",
                      EXIT_CONFIG)
    if args.live is not None:
        if args.no_log:
            return _error("--live serves the log's topics: it cannot go with --no-log", EXIT_CONFIG)
        from .record.live import LiveError, LiveServer
        try:   # before anything runs: a taken port is one line, not a simulation thrown away
            thinning = {} if step is None else {"image_step_ns": round(step * 1e9)}
            options.live = LiveServer(args.live, **thinning)
        except LiveError as exc:
            return _error(str(exc), EXIT_CONFIG)
        print(f"live view on {options.live.url} (Foxglove WebSocket)", file=sys.stderr, flush=True)
    from .fmu.build import announce_builds
    try:
        with announce_builds(args.build_notice):     # the tick executor is compiled on first use too
            summary = run_scenario(scenario, options, progress=progress)
    finally:
        if options.live is not None:
            options.live.close()
    progress.done()
    print("\n".join(summary.lines()))
    if args.validate and summary.log_path is not None:
        from .record.reader import read_log
        from .analysis.validate import rules_for, validate_log
        log = read_log(summary.log_path)
        report = validate_log(log, rules_for(log))
        print()
        print(report.table())
        if summary.outcome == "complete" and not report.passed:
            return _error("the run completed but failed validation", EXIT_FAILED)
    if summary.outcome == "interrupted":
        return 128 + summary.stop_signal if summary.stop_signal else EXIT_INTERRUPTED
    if summary.stop_signal:
        print(f"scara-cosim: note: {signal.Signals(summary.stop_signal).name} arrived after the last step; "
              "the run completed", file=sys.stderr)
    if summary.outcome != "complete":
        for m in summary.result.messages:
            print(f"  {summary.result.failed_instance}: {m}", file=sys.stderr)
        code = _error(summary.result.error or "run failed", EXIT_FAILED)
        hint = _divergence_hint(args, scenario, summary.result.error or "")
        if hint:
            print(f"scara-cosim: hint: {hint}", file=sys.stderr)
        return code
    return EXIT_OK


def _divergence_hint(args, scenario, error: str) -> str:
    """For a run that ended on a non-finite value (the loop diverged) of a scenario with a vision loop:
    the `analyze` command, with the run's --set, that predicts its stability; else ""."""
    import shlex

    if "not finite" not in error or not any(i.fmu == "VisualController" for i in scenario.system.instances):
        return ""
    command = ["scara-cosim", "analyze", args.scenario]
    for o in args.set or []:
        command += ["--set", o]
    return f"a value became non-finite; the vision loop's stability with these values: {shlex.join(command)}"


def _cmd_validate(args) -> int:
    import json

    from .record.reader import read_run_log as read_log
    from .analysis.validate import check_compare, rules_for, validate_log

    status = status_for("validate", args)
    try:
        status(f"reading {args.log}{size_text(args.log)}")
        log = read_log(args.log)
        compare = [read_log(p) for p in args.compare or []]
        rules = rules_for(log, args.rules or [], args.set or [])
        check_compare(log, rules, compare)
        report = validate_log(log, rules, compare, progress=status)
    except RecursionError:   # json's decoder recurses once per level of a metadata value
        return _error(_too_deep(args), EXIT_CONFIG)
    finally:
        status.done()
    print_out(report.table())   # the verdict stands even if the reader stops early
    if args.json:
        from .record.files import write_new

        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_new(args.json, (json.dumps(report.as_dict(), indent=2) + "\n").encode(), force=args.force)
    return EXIT_OK if report.passed else EXIT_FAILED


def _cmd_plot(args) -> int:
    from .record.reader import read_run_log as read_log
    from .analysis.compare_plot import compare_figures
    from .analysis.plot import FigureOptions, log_figures, truncation

    if args.dpi <= 0:
        return _error(f"--dpi {args.dpi}: must be positive", EXIT_CONFIG)
    if args.max_points < 0:
        return _error(f"--max-points {args.max_points}: must be 0 (every sample) or more", EXIT_CONFIG)
    options = FigureOptions(fmt=args.format, dpi=args.dpi, max_points=args.max_points)
    status = status_for("plot", args)
    try:
        status(f"reading {args.log}{size_text(args.log)}")
        log = read_log(args.log)
    finally:
        status.done()
    out = args.out or args.log.with_name(args.log.name.split(".")[0] + "-figures")
    if out.exists() and not out.is_dir():
        return _error(f"--out {out}: a file, not a folder for the figures", EXIT_CONFIG)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return _error(f"--out {out}: cannot make the folder: {exc.strerror or exc}", EXIT_CONFIG)
    try:
        status(f"decoding and drawing into {out}")
        paths = log_figures(log, out, options)
        compared = [read_log(p) for p in args.compare or []]
        if compared:
            status(f"drawing {len(compared)} more log(s) over it")
            paths += compare_figures([log] + compared, out, options)
    except (KeyError, ValueError, IndexError, TypeError, ZeroDivisionError, OverflowError, AttributeError) as exc:
        # a log whose metadata is damaged (bad JSON, a step of 0 ns, ...)
        return _error(f"cannot plot {args.log}: {type(exc).__name__}: {exc}", EXIT_CONFIG)
    except RecursionError:
        return _error(_too_deep(args), EXIT_CONFIG)
    finally:
        status.done()
    for note in filter(None, map(truncation, [log, *compared])):
        print(f"warning: {note}", file=sys.stderr)
    for p in paths:
        print(p)
    return EXIT_OK


def _too_deep(args) -> str:
    logs = [args.log, *(args.compare or [])]
    return (f"{' or '.join(map(str, logs))}: a metadata value is JSON nested too deeply to decode "
            "(damaged metadata)")


def _cmd_analyze(args) -> int:
    from .analysis.loop import analyze_scenario

    scenario = _load(args, args.set or [])
    try:
        analysis = analyze_scenario(scenario)
    except ValueError as exc:
        return _error(str(exc), EXIT_CONFIG)
    print("\n".join(analysis.lines()))
    return EXIT_OK


def _cmd_list(args) -> int:
    from .system.scenario import read_scenario_file, shipped_scenarios

    for name, path in shipped_scenarios().items():
        data = read_scenario_file(path)
        print(f"{name:24s} {data.get('stop_time', 0):8.4g} s  {data.get('description', '')}")
    return EXIT_OK


def _cmd_build(args) -> int:
    from .fmu import build

    versions = (args.fmi,) if args.fmi else build.FMI_VERSIONS
    # and the tick executor, which a run of these FMUs loads from the same folder
    for b in [*build.build_all(args.fmu_dir, force=args.force, fmi_versions=versions),
              build.build_executor(args.fmu_dir, force=args.force)]:
        print(f"{'built  ' if b.rebuilt else 'current'} {b.path}")
    return EXIT_OK


def _cmd_info(args) -> int:
    from .fmu import build, model_description

    path = Path(args.fmu)
    if not path.is_file():
        with build.announce_builds(BuildNotice()):
            built = {b.name: b.path for b in build.build_all(args.fmu_dir, fmi_versions=(args.fmi or 2,))}
        if args.fmu not in built:
            return _error(f"{args.fmu}: no such FMU file or component (components: {', '.join(built)})",
                          EXIT_CONFIG)
        path = built[args.fmu]
    try:
        md = model_description.read(path)
    except Exception as exc:   # fmpy raises plain exceptions for files that are not FMUs
        return _error(f"{path}: not a readable FMU: {exc}", EXIT_CONFIG)
    native = {v: k for k, v in model_description.FMI3_TO_FMI2_TYPES.items()} if md.fmiVersion == "3.0" else {}
    print(f"{md.modelName} (FMI {md.fmiVersion}, co-simulation): {md.description or ''}")
    print(f"{'name':16s} {'causality':11s} {'type':8s} {'start':>22s} {'unit':8s} description")
    for v in md.modelVariables:
        start = "" if v.start is None else str(v.start)
        unit = v.unit or (v.declaredType.unit if v.declaredType else "") or ""
        vtype = native.get(v.type, v.type)
        print(f"{v.name:16s} {v.causality:11s} {vtype:8s} {start:>22s} {unit:8s} {v.description or ''}")
    return EXIT_OK


def _cmd_docs(args) -> int:
    from .fmu import docs

    if args.check:
        stale = docs.stale_pages()
        for path in stale:
            print(f"stale   {path}")
        if stale:
            return _error("component pages are out of date: run 'scara-cosim docs'", EXIT_FAILED)
        print("component pages (components/<name>/README.md) are up to date")
        return EXIT_OK
    for path in docs.write_pages():
        print(f"wrote   {path}")
    return EXIT_OK


def _write_exclusive(out: Path, force: bool, write) -> Path:
    """`write(path)` into ``<out>.partial``, created exclusively, then published as `out`
    (never replacing a file there unless `force`: `record.files`)."""
    from .errors import ConfigError
    from .record.files import check_free, create_exclusive, discard, publish

    check_free(out, force)
    tmp = out.with_name(out.name + ".partial")
    try:
        create_exclusive(tmp).close()
    except OSError as exc:
        raise ConfigError(f"cannot write {out}: {exc.strerror or exc}") from None
    try:
        write(tmp)
        publish(tmp, out, force)
    except BaseException:
        discard(tmp)
        raise
    return out


def _cmd_recover(args) -> int:
    from .record.recover import recover_log

    from .fmu.unpack import remove_orphans
    rec = recover_log(args.log, args.out)
    print(f"recovered {rec.messages} messages up to t = {rec.end_ns / 1e9:.9g} s into {rec.path}")
    removed = remove_orphans()
    if removed:
        print(f"removed {len(removed)} folder(s) of FMUs unpacked by killed runs ({removed[0].parent})")
    return EXIT_OK


def _cmd_export(args) -> int:
    from .errors import ConfigError
    from .record.files import check_free

    if args.check is not None:
        from .export.check import check_config

        if args.scenario or args.ssp or args.fmu or args.fmucontainer or args.cofmupy:
            return _error("export --check takes configs only (no scenario, no outputs)", EXIT_CONFIG)
        for path in args.check:
            print(check_config(path))
        return EXIT_OK
    outs = {"ssp": args.ssp, "fmu": args.fmu, "json": args.fmucontainer}
    if args.scenario is None or not (any(outs.values()) or args.cofmupy):
        return _error("export: give a scenario and --ssp, --fmu, --fmucontainer or --cofmupy (or --check CONFIG)",
                      EXIT_CONFIG)
    if args.cofmupy:
        from .export.cofmupy import launcher_path

        outs["cofmupy"], outs["py"] = args.cofmupy, launcher_path(args.cofmupy)
    for ext, out in outs.items():   # all refused before any is written
        if out is not None and out.is_dir():
            raise ConfigError(f"cannot write {out}: it is a folder (give a file name, e.g. {out / args.scenario}.{ext})")
        if out is not None:
            check_free(out, args.force)
    scenario = _load(args, args.set or [])
    texts = {}   # the tool configs, made (or refused: a multi-rate scenario) before anything is written
    if args.ssp or args.fmucontainer:
        from .export.start_values import consistent_inputs

        inputs = consistent_inputs(scenario)   # one initial exchange for both
    if args.fmucontainer:
        from .export.fmucontainer import container_text
        from .export.start_values import start_values

        texts[args.fmucontainer] = ("fmucontainer", container_text(scenario, start_values(scenario, inputs)))
    if args.cofmupy:
        from .export.cofmupy import cofmupy_files

        # on the FMI 3.0 builds, their start values computed on them
        texts.update({p: ("cofmupy", text) for p, text in cofmupy_files(scenario, args.cofmupy).items()})
    if args.ssp:
        from .export.ssp import write_ssp

        print(f"ssp  {_write_exclusive(args.ssp, args.force, lambda p: write_ssp(scenario, p, inputs))}")
    if args.fmu:
        from .export.closed_loop import write_closed_loop_fmu

        print(f"fmu  {_write_exclusive(args.fmu, args.force, lambda p: write_closed_loop_fmu(scenario, p))}")
        if scenario.system.algorithm == "jacobi":
            print("scara-cosim: note: the closed-loop FMU exchanges in Gauss-Seidel order whatever the "
                  "scenario's algorithm (its runtime cannot start a Jacobi run from consistent inputs)",
                  file=sys.stderr)
    for path, (kind, text) in texts.items():
        print(f"{kind}  {_write_exclusive(path, args.force, lambda p, text=text: p.write_text(text))}")
    if args.fmucontainer and scenario.system.algorithm != "jacobi":
        print("scara-cosim: note: an FMT container steps every FMU from the previous communication "
              "point's outputs (Jacobi) whatever the scenario's algorithm", file=sys.stderr)
    return EXIT_OK


class _HelpFormatter(argparse.HelpFormatter):
    """Descriptions wrapped to the terminal as usual; the "examples:" epilog kept line by line."""

    def _fill_text(self, text, width, indent):
        if text.startswith("examples:"):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


class _Parser(argparse.ArgumentParser):
    """A subcommand's parser: `examples` (command lines) become its help's epilog."""

    def __init__(self, *args, examples: tuple[str, ...] = (), **kw):
        kw.setdefault("formatter_class", _HelpFormatter)
        if examples:     # an epilog given too (a list) follows them, kept line by line as well
            kw["epilog"] = "\n\n".join(filter(None, ["examples:\n" + "\n".join(f"  {e}" for e in examples),
                                                      kw.get("epilog")]))
        super().__init__(*args, **kw)


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(prog="scara-cosim", formatter_class=_HelpFormatter, description=(
        "Adaptive 3-D visual servoing of a SCARA robot as an FMI co-simulation "
        "(Sarapura, Roberti, Carelli 2021)."), epilog=(
        "examples:\n  scara-cosim list\n  scara-cosim run tracking-compensated --validate\n"
        "  scara-cosim COMMAND --help    # each command's options and examples"))
    p.add_argument("--version", action="version", version=f"scara-cosim {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    r = sub.add_parser("run", help="run a scenario and write its MCAP log",
                       description="Run a shipped scenario (see 'list') or a scenario TOML file. Ctrl-C (SIGINT), SIGTERM "
                    "and SIGHUP stop the run between two steps; the log is then finished, as <log>.partial "
                    "marked interrupted, and the exit status is 128 + the signal's number (130, 143, 129).",
                       examples=("scara-cosim run tracking-compensated",
                                 "scara-cosim run positioning-dynamic --set stop_time=5 --set camera.delay_frames=2 "
                                 "--out /tmp/pd.mcap --validate",
                                 "scara-cosim run my.toml    # a file saying extends = \"tracking-compensated\": "
                                 "docs/your-own.md"))
    r.add_argument("scenario", help="shipped scenario name or path to a scenario .toml")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key: INSTANCE.PARAMETER=VALUE (e.g. camera.delay_frames=2), "
                        "INSTANCE.step=SECONDS, or a top-level key (stop_time=5, algorithm=jacobi); repeatable")
    r.add_argument("--out", type=Path, help="log file (default: logs/<scenario>-<UTC time>.mcap)")
    r.add_argument("--force", action="store_true",
                   help="replace an existing log at the output path (never a .partial another run may be writing)")
    r.add_argument("--no-log", action="store_true", help="do not write a log (timing runs)")
    r.add_argument("--validate", action="store_true", help="validate the log afterwards (as 'validate' does)")
    image = r.add_mutually_exclusive_group()
    image.add_argument("--image", dest="image", action="store_true", default=None,
                       help="add the rendered camera image and its annotations to the log (--set log.image=true; the "
                            "default, at 50 fps; every frame: --set log.image_step=CAMERA_STEP)")
    image.add_argument("--no-image", dest="image", action="store_false",
                       help="leave the camera image out even if the scenario asks for it (--set log.image=false)")
    r.add_argument("--no-foxglove", action="store_true",
                   help="leave every Foxglove topic (/tf, /scene, camera) out of the log (--set log.foxglove=false)")
    r.add_argument("--live", type=int, nargs="?", const=8765, metavar="PORT",
                   help="also serve the log's topics live over the Foxglove WebSocket protocol on 127.0.0.1:PORT "
                        "(default 8765; needs the 'live' extra; see docs/foxglove.md#live-view)")
    r.add_argument("--live-image-step", type=float, metavar="SECONDS",
                   help="with --live: serve the camera image and its marks at most every SECONDS of simulated "
                        "time (default 0.2: cosim.record.live.DEFAULT_IMAGE_STEP_NS; 0: every frame the log "
                        "gets); the log keeps every frame")
    r.add_argument("--realtime", type=float, nargs="?", const=1.0, metavar="FACTOR",
                   help="pace the run to wall time: FACTOR 1 (the default) real time, 0.5 half speed")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--progress-lines", action="store_true",
                   help="report progress as plain lines on stderr ('progress t = 1.500 s  2.5 %%', every 500 "
                        "base steps), even when stderr is not a terminal; for scripts")
    r.add_argument("--debug-logging", action="store_true", help="turn on the FMUs' debug logging")
    r.add_argument("--engine", choices=("auto", "python", "compiled"), default="auto",
                   help="the master: compiled tick executor or Python (default auto: compiled when it can run "
                        "the components; docs/engines.md)")
    r.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/ in a source checkout, else a per-user cache; see docs/fmus.md)")
    r.add_argument("--fmi", type=int, choices=(2, 3),
                   help="run the components' FMI 2.0 or 3.0 build (the scenario's fmi_version, default 2)")
    r.set_defaults(func=_cmd_run)

    v = sub.add_parser("validate", help="check a log against its scenario's rules",
                       description="Run every validation rule that applies to the run recorded in LOG "
                                   "(integrity, co-simulation semantics, physics, the paper's claims) and "
                                   "print a table. Exit 0 if all pass, 1 if any fails, 2 if the log or a "
                                   "rule cannot be read, or a --compare log is of a scenario that no rule "
                                   "compares with (say, the logs swapped).",
                       examples=("scara-cosim validate /tmp/tc.mcap",
                                 "scara-cosim validate /tmp/tc.mcap --compare /tmp/td.mcap --json /tmp/tc.json",
                                 "scara-cosim validate /tmp/tc.mcap --set tracking.max_px=0.8"))
    v.add_argument("log", type=Path, help="an .mcap log (a .partial one too)")
    v.add_argument("--compare", action="append", type=Path, metavar="LOG",
                   help="another run's log for the rules across logs (e.g. tracking-dynamic vs "
                        "tracking-compensated); repeatable")
    v.add_argument("--rules", action="append", type=Path, metavar="FILE",
                   help="a TOML file of [validation.NAME] tables adding or replacing rules by name; repeatable")
    v.add_argument("--set", action="append", metavar="RULE.PARAM=VALUE",
                   help="change one rule parameter (e.g. rms_error.max_px=2), or RULE.enabled=false")
    v.add_argument("--json", type=Path, metavar="REPORT", help="also write the report as JSON (a new file)")
    v.add_argument("--force", action="store_true", help="replace an existing --json REPORT")
    v.add_argument("--quiet", action="store_true", help="no progress line on stderr (shown only on a terminal)")
    v.set_defaults(func=_cmd_validate)

    f = sub.add_parser("plot", help="write figures of a log (like the paper's figures 3-10)",
                       description="Write the figures of one run (image error, features, image-plane path, "
                                   "estimates, joints, tool path; like the paper's figures 3-10) into a "
                                   "folder, and with --compare the same quantities of several runs overlaid. "
                                   "Prints each file written. Exit 2 if a log cannot be read or the folder "
                                   "cannot be written.",
                       examples=("scara-cosim plot /tmp/tc.mcap      # into /tmp/tc-figures/",
                                 "scara-cosim plot /tmp/tc.mcap --compare /tmp/td.mcap --out /tmp/fig "
                                 "--format pdf"))
    f.add_argument("log", type=Path, help="an .mcap log")
    f.add_argument("--compare", action="append", type=Path, metavar="LOG",
                   help="overlay this log's features, errors, estimates, image and tool paths with LOG's "
                        "(compare_*.FORMAT); repeatable")
    f.add_argument("--out", type=Path, metavar="DIR", help="folder for the figures (default: <log>-figures/)")
    f.add_argument("--format", choices=("png", "pdf", "svg"), default="png", help="file format (default png)")
    f.add_argument("--dpi", type=int, default=110, help="resolution of PNG (and rasters in PDF/SVG); default 110")
    f.add_argument("--max-points", type=int, default=4000, metavar="N",
                   help="decimate each time series to about N points keeping every bucket's min and max; "
                        "image paths are kept within 0.25 px (default 4000; 0 draws every sample)")
    f.add_argument("--quiet", action="store_true", help="no progress line on stderr (shown only on a terminal)")
    f.set_defaults(func=_cmd_plot)

    a = sub.add_parser("analyze", help="stability limit, margins and convergence rate of the vision loop",
                       description="Model each image axis as the discrete loop the co-simulation runs "
                                   "(controller period, frame delay, ideal velocity tracking) and report, "
                                   "with python-control, the largest stable lambda, the margins of the "
                                   "scenario's gains and the predicted convergence rate.",
                       examples=("scara-cosim analyze positioning-kinematic",
                                 "scara-cosim analyze realistic-200fps --set 'visual_controller.lambda=[150,150,20]'"))
    a.add_argument("scenario", help="shipped scenario name or path to a scenario .toml")
    a.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key, as for run")
    a.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/ in a source checkout, else a per-user cache; see docs/fmus.md)")
    a.set_defaults(func=_cmd_analyze)

    s = sub.add_parser("list", help="list the shipped scenarios",
                       description="List the scenarios shipped with the package: name, simulated time and "
                                   "description. Give a name to run, analyze or export, or to extend in "
                                   "your own scenario file.",
                       examples=("scara-cosim list",))
    s.set_defaults(func=_cmd_list)

    b = sub.add_parser("build", help="build the component FMUs and the tick executor (only what changed)",
                       description="Build FMI 2.0 FMUs into fmus/, FMI 3.0 FMUs into fmus/fmi3/ and the tick "
                                   "executor a run of them loads into fmus/lib/.",
                       examples=("scara-cosim build", "scara-cosim build --fmi 3 --force"))
    b.add_argument("--force", action="store_true", help="rebuild everything")
    b.add_argument("--fmi", type=int, choices=(2, 3), help="build only this FMI version (default: both)")
    b.add_argument("--fmu-dir", type=Path, help="output folder (default: fmus/ in a source checkout, else a per-user cache; see docs/fmus.md)")
    b.set_defaults(func=_cmd_build)

    e = sub.add_parser("export", help="write a scenario as an SSP archive or as one closed-loop FMU",
                       description="Export a scenario for other FMI tools: --ssp writes an SSP 1.0 archive "
                                   "(system structure, FMUs, parameter values, steps), --fmu the whole loop "
                                   "as one co-simulation FMU, --fmucontainer and --cofmupy the FMU Manipulation "
                                   "Toolbox's and CoFmuPy's JSON; --check checks such JSON files.",
                       examples=("scara-cosim export positioning-kinematic --ssp /tmp/pk.ssp --fmu /tmp/pk.fmu",))
    e.add_argument("scenario", nargs="?", help="shipped scenario name or path to a scenario .toml")
    e.add_argument("--ssp", type=Path, metavar="OUT.ssp", help="write an SSP archive")
    e.add_argument("--fmu", type=Path, metavar="OUT.fmu", help="write the closed loop as one FMU")
    e.add_argument("--fmucontainer", type=Path, metavar="OUT.json",
                   help="write an FMU Manipulation Toolbox container description (docs/engines.md)")
    e.add_argument("--cofmupy", type=Path, metavar="OUT.json",
                   help="write a CoFmuPy config and its launcher OUT.py beside it (docs/engines.md)")
    e.add_argument("--check", type=Path, nargs="+", metavar="CONFIG.json",
                   help="check written tool configs: every FMU they name on disk, every variable in it")
    e.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key, as for 'run'")
    e.add_argument("--force", action="store_true", help="replace existing output files")
    e.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/ in a source checkout, else a per-user cache; see docs/fmus.md)")
    e.set_defaults(func=_cmd_export)

    rc = sub.add_parser("recover", help="turn the .partial log of a killed run into a finished log",
                        description="Copy every message and metadata record that survived in the torn "
                                    "LOG.partial of a killed run (SIGKILL, a crash) into a finished, indexed "
                                    "MCAP next to it (LOG.recovered.mcap), with an outcome record 'killed' "
                                    "and the time reached. A killed run loses less than 0.1 s of simulated time.",
                        examples=("scara-cosim recover logs/tracking-compensated-20260101T120000.000000Z-4242.mcap"
                                  ".partial",))
    rc.add_argument("log", type=Path, help="the torn log (a .partial file)")
    rc.add_argument("--out", type=Path, help="the recovered log (default: <log>.recovered.mcap; never replaced)")
    rc.set_defaults(func=_cmd_recover)

    i = sub.add_parser("info", help="list an FMU's variables, units and causality",
                       description="Print an FMU's name, FMI version and description and one line per "
                                   "variable: name, causality, type, start value, unit and description. "
                                   "Give an .fmu file or the name of one of the project's components "
                                   "(built first if needed).",
                       examples=("scara-cosim info Camera", "scara-cosim info /tmp/pk.fmu"))
    i.add_argument("fmu", help="an .fmu file or a component name (Plant, Camera, Target, ...)")
    i.add_argument("--fmu-dir", type=Path, help="where built FMUs live (default: fmus/ in a source checkout, else a per-user cache; see docs/fmus.md)")
    i.add_argument("--fmi", type=int, choices=(2, 3), help="for a component name: its FMI 2.0 or 3.0 build")
    i.set_defaults(func=_cmd_info)

    from .study.cli import add_parsers

    add_parsers(sub)    # sweep, sweep-plot

    d = sub.add_parser("docs", help="write each component's page (components/<name>/README.md)",
                       description="Generate one page per component FMU from its variables.toml.",
                       examples=("scara-cosim docs", "scara-cosim docs --check"))
    d.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page is out of date")
    d.set_defaults(func=_cmd_docs)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)      # --help writes to stdout too
        code = _dispatch(args)
        sys.stdout.flush()         # here, not at exit, so that a closed pipe is caught below
        return code
    except BrokenPipeError:
        stdout_closed()
        return EXIT_OK


def program() -> int:
    """`main` as the process runs it (`scara-cosim`, `python -m cosim`): the exit status. Once the
    command has returned, the cyclic garbage collector is frozen: the interpreter's exit would
    otherwise walk every object left (after `plot`, matplotlib's: 0.12 s of its 60 s log's time)
    only to free memory the process is about to give back anyway. Files are closed by the
    commands themselves, never by a collector at exit (which Python does not promise to run)."""
    code = main()
    gc.freeze()
    return code


def _dispatch(args) -> int:
    from .errors import BuildError, UserError

    try:
        return args.func(args)
    except UserError as exc:
        return _error(str(exc), EXIT_CONFIG)
    except BuildError as exc:
        return _error(str(exc), EXIT_FAILED)
    except KeyboardInterrupt:
        return _error("interrupted", EXIT_INTERRUPTED)
    except BrokenPipeError:        # stdout's reader has gone: not a file error (main)
        raise
    except OSError as exc:
        return _error(_os_error_message(exc, args), EXIT_FAILED)


def _os_error_message(exc: OSError, args) -> str:
    """One line naming the file: the error's own, else the command's output or input file."""
    name = exc.filename
    if name is None:
        for attr in ("out", "json", "ssp", "fmu", "log"):
            value = getattr(args, attr, None)
            if value:
                name = f"{value} (or its .partial)" if attr == "out" else value
                break
    what = exc.strerror or str(exc) or type(exc).__name__
    return f"{name}: {what}" if name else what


if __name__ == "__main__":
    sys.exit(program())
