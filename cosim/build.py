"""Build the component FMUs: generate, compile, package.

Each component folder holds ``variables.toml``, ``config.h`` and ``model.c``; the
shared FMI layer lives in ``components/fmi``. A build writes
``fmus/<Model>.fmu`` holding modelDescription.xml, ``binaries/linux64/<Model>.so``
and ``sources/`` (with buildDescription.xml) so other platforms can compile the
same FMU. A component is rebuilt only when a hash of everything that goes into
it changed; zip entries carry fixed timestamps, so an unchanged FMU is
byte-identical and its checksum (recorded in run logs) is stable.
"""

from __future__ import annotations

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

from . import __version__, codegen
from .fmu_spec import COMPONENT_FOLDERS, COMPONENTS_DIR, ComponentSpec, load_component

__all__ = ["BuildError", "BuiltFMU", "build_component", "build_all", "default_fmu_dir",
           "fmu_file", "FRAMEWORK_SOURCES", "CFLAGS"]

FRAMEWORK_DIR = COMPONENTS_DIR / "fmi"
FRAMEWORK_SOURCES = ("fmi_model.h", "fmi2_wrapper.c")
MODEL_SOURCES = ("config.h", "model.c")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-Wpedantic", "-Werror")
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"
PLATFORM = "linux64"


class BuildError(RuntimeError):
    """A component could not be generated or compiled."""


@dataclass(frozen=True)
class BuiltFMU:
    name: str
    path: Path
    rebuilt: bool


def default_fmu_dir() -> Path:
    """fmus/ beside components/, or $SCARA_COSIM_FMU_DIR."""
    env = os.environ.get("SCARA_COSIM_FMU_DIR")
    return Path(env) if env else COMPONENTS_DIR.parent / "fmus"


def fmu_file(model_name: str, fmu_dir: Path | None = None) -> Path:
    return (fmu_dir or default_fmu_dir()) / f"{model_name}.fmu"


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


def _sources(spec: ComponentSpec) -> dict[str, bytes]:
    """Every file that goes into sources/, by name."""
    files = {name: (FRAMEWORK_DIR / name).read_bytes() for name in FRAMEWORK_SOURCES}
    for name in MODEL_SOURCES:
        path = spec.folder / name
        if not path.exists():
            raise BuildError(f"{path} is missing")
        files[name] = path.read_bytes()
    files["variables.h"] = codegen.variables_header(spec).encode()
    files["variables.c"] = codegen.variables_source(spec).encode()
    return files


def _compiler() -> list[str]:
    cc = shlex.split(os.environ.get("CC", "cc"))
    if shutil.which(cc[0]) is None:
        raise BuildError(f"no C compiler: '{cc[0]}' not found (install gcc, or set CC)")
    return cc


def _write_zip(path: Path, entries: dict[str, bytes]) -> None:
    tmp = path.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, entries[name])
    os.replace(tmp, path)


def build_component(folder: str | Path, fmu_dir: Path | None = None, force: bool = False) -> BuiltFMU:
    """Build one component folder into ``fmu_dir/<Model>.fmu`` unless it is up to date."""
    folder = Path(folder)
    if not folder.is_absolute():
        folder = COMPONENTS_DIR / folder
    spec = load_component(folder)
    fmu_dir = Path(fmu_dir or default_fmu_dir())
    fmu_dir.mkdir(parents=True, exist_ok=True)
    sources = _sources(spec)
    c_files = sorted(n for n in sources if n.endswith(".c"))
    xml = codegen.model_description(spec, c_files).encode()
    build_xml = _build_description(spec, c_files).encode()
    cc = _compiler()

    digest = hashlib.sha256()
    for part in ([__version__, " ".join(cc), " ".join(CFLAGS), sys.platform],
                 [f"{k}\0{v!r}" for k, v in sorted(sources.items())], [repr(xml)]):
        for item in part:
            digest.update(item.encode() if isinstance(item, str) else item)
    key = digest.hexdigest()
    target = fmu_dir / f"{spec.name}.fmu"
    stamp = fmu_dir / f".{spec.name}.build-hash"
    if not force and target.exists() and stamp.exists() and stamp.read_text().strip() == key:
        return BuiltFMU(spec.name, target, rebuilt=False)

    with tempfile.TemporaryDirectory(prefix=f"build-{spec.name}-") as tmp:
        tmp = Path(tmp)
        for name, data in sources.items():
            (tmp / name).write_bytes(data)
        library = tmp / f"{spec.name}.so"
        command = [*cc, *CFLAGS, f"-I{tmp}", f"-I{FMI_HEADERS}", *[str(tmp / c) for c in c_files],
                   "-o", str(library), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode != 0:
            raise BuildError(f"compiling {spec.name} failed:\n{result.stderr.strip()}")
        entries = {"modelDescription.xml": xml,
                   f"binaries/{PLATFORM}/{spec.name}.so": library.read_bytes(),
                   "sources/buildDescription.xml": build_xml}
        entries.update({f"sources/{n}": d for n, d in sources.items()})
        _write_zip(target, entries)
    stamp.write_text(key + "\n")
    return BuiltFMU(spec.name, target, rebuilt=True)


def build_all(fmu_dir: Path | None = None, force: bool = False) -> list[BuiltFMU]:
    """Build every component (only what changed, unless `force`)."""
    return [build_component(COMPONENTS_DIR / f, fmu_dir, force) for f in COMPONENT_FOLDERS]
