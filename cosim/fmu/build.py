"""Build the component FMUs: generate, compile, package.

Each component folder holds ``variables.toml``, ``config.h`` and ``model.c``; the
shared FMI layers live in ``components/fmi``. Every component builds twice from
the same sources: FMI 2.0 into ``fmus/<Model>.fmu`` and FMI 3.0 into
``fmus/fmi3/<Model>.fmu`` (same file and model identifier, so a scenario names
the component the same way for either version). Each FMU holds
modelDescription.xml, ``binaries/linux64/<Model>.so`` and ``sources/`` (with
buildDescription.xml) so other platforms can compile the same FMU. A component is rebuilt only when a hash of everything that goes into
it changed; zip entries carry fixed timestamps, so an unchanged FMU is
byte-identical and its checksum (recorded in run logs) is stable.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmpy

from .. import __version__
from ..errors import BuildError
from . import codegen
from .file_version import file_version
from .spec import COMPONENT_FOLDERS, COMPONENTS_DIR, IN_CHECKOUT, ComponentSpec, load_component

__all__ = ["BuildError", "BuiltFMU", "build_component", "build_all", "build_executor", "build_image_encoder", "build_block_encoder", "announce_builds", "default_fmu_dir", "fmu_file",
           "version_dir", "write_zip", "PLATFORMS", "FMI_HEADER_DIRS", "FRAMEWORK_SOURCES", "CFLAGS", "FMI_VERSIONS"]

FRAMEWORK_DIR = COMPONENTS_DIR / "fmi"
FMI_VERSIONS = (2, 3)
_CORE = ("fmi_model.h", "fmi_instance.h", "fmi_instance.c", "solver.h", "solver.c")
FRAMEWORK_SOURCES = {2: _CORE + ("fmi2_wrapper.c",), 3: _CORE + ("fmi3_wrapper.c",)}
"""The shared FMI layer's files, by FMI version: the version-independent core (with the fixed-step
solvers models may use) plus one wrapper."""
MODEL_SOURCES = ("config.h", "model.c")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-Wpedantic", "-Werror")
FMI_HEADER_DIRS = {2: Path(fmpy.__file__).parent / "c-code", 3: FRAMEWORK_DIR / "fmi3_headers"}
"""The FMI headers each version compiles against: fmpy's FMI 2.0 headers, the standard's FMI 3.0
headers (v3.0.2, kept with their licence in components/fmi/fmi3_headers)."""
PLATFORMS = {2: "linux64", 3: "x86_64-linux"}
"""binaries/ folder names of this platform: FMI 2.0 and FMI 3.0 name it differently."""
EXECUTOR_SOURCE = Path(__file__).resolve().parents[1] / "runtime" / "tick_executor.c"
"""The compiled tick executor (`cosim.runtime.executor`): package data, like the components' sources."""
IMAGE_SOURCE = Path(__file__).resolve().parents[1] / "record" / "image_png.c"
BLOCKS_SOURCE = Path(__file__).resolve().parents[1] / "record" / "blocks.c"
"""The camera image's compiled PNG encoder (`cosim.record.image`): package data too."""


@dataclass(frozen=True)
class BuiltFMU:
    name: str
    path: Path
    rebuilt: bool


def default_fmu_dir() -> Path:
    """Where FMUs are built unless the caller names a folder: $SCARA_COSIM_FMU_DIR if set; in a source
    checkout the repository's fmus/; for an installed package a per-user cache,
    ``$XDG_CACHE_HOME/scara-cosim/<version>/fmus`` (``~/.cache`` when XDG_CACHE_HOME is unset)."""
    env = os.environ.get("SCARA_COSIM_FMU_DIR")
    if env:
        return Path(env)
    if IN_CHECKOUT:
        return COMPONENTS_DIR.parent / "fmus"
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "scara-cosim" / __version__ / "fmus"


def version_dir(fmu_dir: Path | None = None, fmi_version: int = 2) -> Path:
    """Where FMUs of `fmi_version` go: ``fmu_dir`` itself for FMI 2.0, ``fmu_dir/fmi3`` for 3.0."""
    if fmi_version not in FMI_VERSIONS:
        raise BuildError(f"FMI version {fmi_version!r} is not one of {FMI_VERSIONS}")
    base = Path(fmu_dir or default_fmu_dir())
    return base if fmi_version == 2 else base / f"fmi{fmi_version}"


def fmu_file(model_name: str, fmu_dir: Path | None = None, fmi_version: int = 2) -> Path:
    return version_dir(fmu_dir, fmi_version) / f"{model_name}.fmu"


def _build_description(spec: ComponentSpec, c_files: list[str]) -> str:
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in c_files)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{spec.name}">\n'
            '    <SourceFileSet language="C99">\n'
            f"{files}\n"
            "    </SourceFileSet>\n"
            "  </BuildConfiguration>\n"
            "</fmiBuildDescription>\n")


def _sources(spec: ComponentSpec, fmi_version: int) -> dict[str, bytes]:
    """Every file that goes into sources/, by name."""
    files = {name: (FRAMEWORK_DIR / name).read_bytes() for name in FRAMEWORK_SOURCES[fmi_version]}
    for name in MODEL_SOURCES:
        path = spec.folder / name
        if not path.exists():
            raise BuildError(f"{path} is missing")
        files[name] = path.read_bytes()
    files["variables.h"] = codegen.variables_header(spec).encode()
    files["variables.c"] = codegen.variables_source(spec).encode()
    return files


def _build_key(cc: list[str], parts) -> str:
    """A hash of everything that goes into a build: when it is unchanged, so is the output."""
    digest = hashlib.sha256()
    for part in ([__version__, " ".join(cc), " ".join(CFLAGS), sys.platform], *parts):
        for item in part:
            digest.update(item.encode() if isinstance(item, str) else item)
    return digest.hexdigest()


def _up_to_date(target: Path, stamp: Path, key: str) -> bool:
    return target.exists() and stamp.exists() and stamp.read_text().strip() == key


def _compiler() -> list[str]:
    cc = shlex.split(os.environ.get("CC", "cc"))
    if shutil.which(cc[0]) is None:
        raise BuildError(f"no C compiler: '{cc[0]}' not found (install gcc, or set CC)")
    return cc


def write_zip(path: Path, entries: dict[str, bytes]) -> None:
    """Write `entries` (archive name -> bytes) as a zip with sorted names and fixed timestamps, so the
    same content gives the same bytes; through a temporary file, so a reader never sees half an archive.
    The temporary name is this process's own: two runs that build the same FMU at once (parallel test
    workers, two terminals) each write a whole archive and the last rename wins."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                z.writestr(info, entries[name])
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# Per process: each component (and the tick executor) found up to date or built, with the
# fingerprint of its inputs and outputs then. The check itself generates the sources and hashes
# them, about 2 ms a component, and a study loads its scenario for every row: before this, a 0.3 s
# row spent a third of its time checking the five FMUs.
_CHECKED: dict[tuple, tuple[tuple, tuple, BuiltFMU]] = {}


def _stats(paths) -> tuple:
    """(path, mtime, size, inode) of each file; () if one is gone (never a fingerprint that passed)."""
    try:
        return tuple(map(file_version, paths))
    except OSError:
        return ()


def _inputs(folder: Path, fmi_version: int) -> tuple:
    """What goes into a component's build, as one stat a file: its folder's files, the shared FMI
    layer, the headers; and the compiler setting and the package version."""
    # os.scandir and plain strings rather than pathlib: a study checks its FMUs for every row
    prefix = f"fmi{fmi_version}"
    return _fingerprint([*sorted(e.path for e in os.scandir(folder)),
                         *(os.path.join(FRAMEWORK_DIR, n) for n in FRAMEWORK_SOURCES[fmi_version]),
                         *sorted(e.path for e in os.scandir(FMI_HEADER_DIRS[fmi_version])
                                 if e.name.startswith(prefix) and e.name.endswith(".h"))])


def _fingerprint(files) -> tuple:
    """The stats of the files a build reads, the compiler setting and the package version; () if a
    file is gone."""
    stats = _stats(files)
    return (os.environ.get("CC", "cc"), __version__, stats) if stats else ()


def _outputs(built: BuiltFMU) -> tuple:
    """The FMU and its build stamp, one stat each."""
    return _stats([built.path, _stamp(built.path.parent, built.name)])


_ANNOUNCE: contextvars.ContextVar = contextvars.ContextVar("cosim_build_announce", default=None)


@contextlib.contextmanager
def announce_builds(callback):
    """Within the block, `callback(name, target)` is called just before each compile (a component FMU
    or the tick executor; nothing when all is up to date): the command line tells a user why the
    first run takes seconds."""
    token = _ANNOUNCE.set(callback)
    try:
        yield
    finally:
        _ANNOUNCE.reset(token)


def _announce(name: str, target: Path) -> None:
    callback = _ANNOUNCE.get()
    if callback is not None:
        callback(name, target)


def _stamp(fmu_dir: Path, name: str) -> Path:
    return fmu_dir / f".{name}.build-hash"


def build_component(folder: str | Path, fmu_dir: Path | None = None, force: bool = False,
                    fmi_version: int = 2) -> BuiltFMU:
    """Build one component folder into ``fmu_file(<Model>, fmu_dir, fmi_version)`` unless it is up to
    date. Once found up to date, a process checks again only when a stat of some file the build
    reads or writes changed (`_inputs`, `_outputs`)."""
    folder = Path(folder)
    if not folder.is_absolute():
        folder = COMPONENTS_DIR / folder
    fmu_dir = version_dir(fmu_dir, fmi_version)
    return _checked_once((str(folder), str(fmu_dir), fmi_version), _inputs(folder, fmi_version), force,
                         lambda: _build_component(folder, fmu_dir, force, fmi_version))


def _checked_once(memo: tuple, inputs: tuple, force: bool, build) -> BuiltFMU:
    """`build()` (which checks, and builds if needed), unless this process already found `memo` up to
    date with the same `inputs` and the same stats of what it built."""
    if not force and memo in _CHECKED:
        was_in, was_out, built = _CHECKED[memo]
        if inputs and inputs == was_in and was_out and _outputs(built) == was_out:
            return BuiltFMU(built.name, built.path, rebuilt=False)
    built = build()
    _CHECKED[memo] = (inputs, _outputs(built), built)   # inputs as they were before the check
    return built


def _build_component(folder: Path, fmu_dir: Path, force: bool, fmi_version: int) -> BuiltFMU:
    spec = load_component(folder)
    fmu_dir.mkdir(parents=True, exist_ok=True)
    sources = _sources(spec, fmi_version)
    c_files = sorted(n for n in sources if n.endswith(".c"))
    xml = codegen.model_description(spec, c_files, fmi_version=fmi_version).encode()
    build_xml = _build_description(spec, c_files).encode()
    cc = _compiler()

    # the FMI headers compiled against count too: a different fmpy or header copy rebuilds
    fmi_headers = sorted(FMI_HEADER_DIRS[fmi_version].glob(f"fmi{fmi_version}*.h"))
    key = _build_key(cc, ([f"{k}\0{v!r}" for k, v in sorted(sources.items())], [repr(xml)],
                          [h.read_bytes() for h in fmi_headers]))
    target = fmu_dir / f"{spec.name}.fmu"
    stamp = _stamp(fmu_dir, spec.name)
    if not force and _up_to_date(target, stamp, key):
        return BuiltFMU(spec.name, target, rebuilt=False)

    _announce(spec.name, target)
    with tempfile.TemporaryDirectory(prefix=f"build-{spec.name}-") as tmp:
        tmp = Path(tmp)
        for name, data in sources.items():
            (tmp / name).write_bytes(data)
        library = tmp / f"{spec.name}.so"
        headers = FMI_HEADER_DIRS[fmi_version]
        command = [*cc, *CFLAGS, f"-I{tmp}", f"-I{headers}", *[str(tmp / c) for c in c_files],
                   "-o", str(library), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise BuildError(f"compiling {spec.name} failed:\n{result.stderr.strip()}")
        entries = {"modelDescription.xml": xml,
                   f"binaries/{PLATFORMS[fmi_version]}/{spec.name}.so": library.read_bytes(),
                   "sources/buildDescription.xml": build_xml}
        entries.update({f"sources/{n}": d for n, d in sources.items()})
        write_zip(target, entries)
    stamp.write_text(key + "\n")
    return BuiltFMU(spec.name, target, rebuilt=True)


def build_all(fmu_dir: Path | None = None, force: bool = False,
              fmi_versions: tuple[int, ...] = (2,)) -> list[BuiltFMU]:
    """Build every component for each of `fmi_versions` (only what changed, unless `force`)."""
    return [build_component(COMPONENTS_DIR / f, fmu_dir, force, v) for v in fmi_versions for f in COMPONENT_FOLDERS]


def build_executor(fmu_dir: Path | None = None, force: bool = False) -> BuiltFMU:
    """Compile the tick executor into ``<fmu_dir>/lib/tick_executor.so`` unless it is up to date.

    It calls FMI 2.0 and FMI 3.0 functions, so it compiles against both versions' headers. The
    library is written through a temporary name: a process that has the old one loaded keeps it."""
    out = Path(fmu_dir or default_fmu_dir()) / "lib"
    headers = [FMI_HEADER_DIRS[3], FMI_HEADER_DIRS[2]]    # the standard's FMI 3.0 headers before fmpy's copy
    header_files = [h for d in headers for h in sorted(d.glob("fmi*.h"))]
    return _checked_once((str(out),), _fingerprint([EXECUTOR_SOURCE, *header_files]), force,
                         lambda: _build_executor(out, headers, header_files, force))


def _build_executor(out: Path, headers: list[Path], header_files: list[Path], force: bool) -> BuiltFMU:
    return _build_library("tick_executor", EXECUTOR_SOURCE, out, headers, header_files, force)


def build_image_encoder(fmu_dir: Path | None = None, force: bool = False) -> BuiltFMU:
    """Compile the camera image's PNG encoder (`cosim.record.image`) into
    ``<fmu_dir>/lib/image_png.so`` unless it is up to date; it links zlib. Built with
    ``-ffp-contract=off``: a fused multiply-add would round the marks' distances differently from
    the NumPy encoder, whose bytes it must give (``-fno-math-errno`` only lets sqrt be inlined)."""
    out = Path(fmu_dir or default_fmu_dir()) / "lib"
    return _checked_once((str(out), "image_png"), _fingerprint([IMAGE_SOURCE]), force,
                         lambda: _build_library("image_png", IMAGE_SOURCE, out, [], [], force,
                                                flags=["-ffp-contract=off", "-fno-math-errno"], libs=["z", "m"]))


def build_block_encoder(fmu_dir: Path | None = None, force: bool = False) -> BuiltFMU:
    """Compile the instance channels' block encoder (`cosim.record.instance_schema`) into
    ``<fmu_dir>/lib/blocks.so`` unless it is up to date."""
    out = Path(fmu_dir or default_fmu_dir()) / "lib"
    return _checked_once((str(out), "blocks"), _fingerprint([BLOCKS_SOURCE]), force,
                         lambda: _build_library("blocks", BLOCKS_SOURCE, out, [], [], force, libs=["m"]))


def _build_library(name: str, source: Path, out: Path, headers: list[Path], header_files: list[Path], force: bool,
                   flags: list[str] = (), libs: list[str] = ()) -> BuiltFMU:
    """Compile the one C file `source` (including from `headers`) into ``<out>/<name>.so`` unless
    its build stamp says the sources, `header_files` and settings are those it was built from."""
    out.mkdir(parents=True, exist_ok=True)
    cc = _compiler()
    key = _build_key(cc, ([source.read_bytes()], [h.read_bytes() for h in header_files], [*flags, *libs]))
    target = out / f"{name}.so"
    stamp = _stamp(out, name)
    if not force and _up_to_date(target, stamp, key):
        return BuiltFMU(name, target, rebuilt=False)
    _announce(name, target)
    tmp = out / f".{name}.{os.getpid()}.so"
    command = [*cc, *CFLAGS, *flags, *[f"-I{d}" for d in headers], str(source), "-o", str(tmp),
               *[f"-l{lib}" for lib in libs]]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise BuildError(f"compiling {source.name} failed:\n{result.stderr.strip()}")
    os.replace(tmp, target)
    stamp.write_text(key + "\n")
    return BuiltFMU(name, target, rebuilt=True)
