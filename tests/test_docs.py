"""The per-component pages (components/<name>/README.md): committed pages equal what
variables.toml generates, and what they state agrees with the built FMUs' model descriptions."""

import re

import fmpy
import pytest

from cosim import cli

from cosim.fmu import docs
from cosim.errors import SpecError
from cosim.fmu.spec import COMPONENT_FOLDERS, COMPONENTS_DIR, load_component

FOLDERS = {"Plant": "plant", "Camera": "camera", "Target": "target",
           "VisualController": "visual_controller", "Compensator": "compensator"}


def test_committed_pages_are_current():
    """Regenerating gives the committed files byte for byte (run `scara-cosim docs` after
    editing a variables.toml)."""
    assert docs.stale_pages() == []


def _rows(page: str, title: str) -> list[dict]:
    """The table under '## title' as dicts, '\\|' unescaped."""
    section = page.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]
    lines = [l for l in section.splitlines() if l.startswith("|")]
    split = lambda l: [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", l)[1:-1]]  # noqa: E731
    header = split(lines[0])
    return [dict(zip(header, split(l))) for l in lines[2:]]


def _start(v):
    if v.type == "Boolean":
        return v.start == "true"
    return float(v.start) if v.type == "Real" else int(v.start)


@pytest.mark.parametrize("name", list(FOLDERS))
def test_page_agrees_with_the_model_description(fmu_paths, name):
    """Parse the page's tables and check each row against the FMU's XML as fmpy reads it:
    names, value references, causality, variability, units, defaults and bounds."""
    page = (COMPONENTS_DIR / FOLDERS[name] / "README.md").read_text()
    md = fmpy.read_model_description(str(fmu_paths[name]))
    by_name = {v.name: v for v in md.modelVariables}
    seen = set()
    for causality, title in (("parameter", "Parameters"), ("input", "Inputs"), ("output", "Outputs"),
                             ("local", "Logged internals")):
        if not any(v.causality == causality for v in md.modelVariables):
            assert f"## {title}" not in page
            continue
        for row in _rows(page, title):
            base = row["name"].strip("`")
            m = re.fullmatch(r"(\w+)\[1\.\.(\d+)\]", base)
            names = [f"{m.group(1)}[{i}]" for i in range(1, int(m.group(2)) + 1)] if m else [base]
            variables = [by_name[n] for n in names]
            refs = [v.valueReference for v in variables]
            assert row["value refs"] == (f"{refs[0]}-{refs[-1]}" if m else str(refs[0])), base
            assert refs == list(range(refs[0], refs[0] + len(refs)))
            for v in variables:
                assert v.causality == causality and v.variability == row["variability"], v.name
                assert row["type"].split(" /")[0] == v.type
            if variables[0].type == "Real":
                units = [v.unit or "" for v in variables]
                assert row["unit"] in (units[0], "[" + ", ".join(units) + "]"), base
            else:   # FMI has no unit attribute for integers: the page marks a declared one with '*'
                assert all(v.unit is None for v in variables)
                declared = load_component(COMPONENTS_DIR / FOLDERS[name]).variable(base.split("[")[0]).units
                assert row["unit"] == (f"{declared[0]}\\*" if declared else ""), base
            if causality in ("parameter", "input"):
                text = row["default" if causality == "parameter" else "start"].split(" (")[0].strip("[]")
                values = [t.strip() for t in text.split(",")]
                parsed = [(t == "true") if v.type == "Boolean" else float(t) for t, v in zip(values, variables)]
                assert parsed == [_start(v) for v in variables], base
                low = variables[0].min
                if low is not None:
                    assert re.search(rf"(>=|>) {re.escape(row['range'].split(' ')[1].rstrip(','))}", row["range"])
                    assert float(row["range"].split(" ")[1].rstrip(",")) == float(low)
                if variables[0].max is not None:
                    assert float(row["range"].rsplit("<= ", 1)[1]) == float(variables[0].max)
            if causality == "parameter":
                assert re.match(r"(paper|inferred|spec|option): \S", row["source"]), row
            if causality == "output":
                deps = {d.name.split("[")[0] for u in md.outputs if u.variable.name in names
                        for d in (u.dependencies or [])}
                listed = set(re.findall(r"`(\w+)`", row["depends directly on"]))
                assert listed == deps, base
            seen.update(names)
    assert seen == {v.name for v in md.modelVariables}   # every variable is on the page once


def test_every_parameter_declares_a_source():
    for folder in COMPONENT_FOLDERS:
        spec = load_component(COMPONENTS_DIR / folder)
        for v in spec.variables:
            assert (v.source is not None) == (v.causality == "parameter"), (folder, v.name)


@pytest.mark.parametrize("source,message", [
    (None, "a parameter needs source"),
    ('"measured: on the bench"', "kind one of"),
    ('"paper"', "a parameter needs source"),
])
def test_parameter_without_a_valid_source_is_refused(tmp_path, source, message):
    line = "" if source is None else f"source = {source}\n"
    (tmp_path / "variables.toml").write_text(
        'name = "M"\n[[variables]]\nname = "k"\ncausality = "parameter"\nstart = 1.0\n' + line)
    with pytest.raises(SpecError, match=message):
        load_component(tmp_path)


def test_source_on_an_output_is_refused(tmp_path):
    (tmp_path / "variables.toml").write_text(
        'name = "M"\n[[variables]]\nname = "y"\ncausality = "output"\nsource = "paper: x"\n')
    with pytest.raises(SpecError, match="only parameters declare a source"):
        load_component(tmp_path)


def test_docs_command_writes_and_checks(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(docs, "page_path", lambda folder: tmp_path / f"{folder}.md")
    assert cli.main(["docs", "--check"]) == 1   # nothing written yet: all stale
    assert cli.main(["docs"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{f}.md" for f in COMPONENT_FOLDERS)
    assert cli.main(["docs", "--check"]) == 0
    (tmp_path / "camera.md").write_text("edited by hand\n")
    capsys.readouterr()
    assert cli.main(["docs", "--check"]) == 1
    captured = capsys.readouterr()
    assert "camera.md" in captured.out and "out of date" in captured.err
