"""Named values of enumerated parameters and Integer bounds: declared once in variables.toml
(`values`), generated into C constants, the model descriptions, the pages and a Python IntEnum;
the C sources use the names, and the shared layer keeps its state table and solver in one place."""

import enum
import re

import fmpy
import pytest

from cosim.errors import SpecError
from cosim.fmu import codegen, docs
from cosim.fmu.spec import COMPONENT_FOLDERS, COMPONENTS_DIR, load_component, parameter_enum

ENUMERATED = {("plant", "mode"): ("PLANT_MODE", ["kinematic", "dynamic"]),
              ("camera", "rate_mode"): ("CAMERA_RATE_MODE", ["exact", "difference"]),
              ("camera", "field_of_view"): ("CAMERA_FIELD_OF_VIEW", ["image", "unbounded"]),
              ("camera", "unmeasured"): ("CAMERA_UNMEASURED", ["hold", "flag"]),
              ("visual_controller", "law"): ("VISUAL_CONTROLLER_LAW", ["a", "b"]),
              ("target", "shape"): ("TARGET_SHAPE", ["point", "spiral"])}


def test_every_zero_one_integer_parameter_is_named():
    """An Integer parameter with range 0..1 is a mode: it must name its values."""
    found = {}
    for folder in COMPONENT_FOLDERS:
        for v in load_component(COMPONENTS_DIR / folder).variables:
            if v.type == "Integer" and v.causality == "parameter" and (v.min, v.max) == (0, 1):
                found[(folder, v.name)] = list(v.values or [])
    assert found == {k: names for k, (_, names) in ENUMERATED.items()}


@pytest.mark.parametrize("folder,name", list(ENUMERATED))
def test_named_values_become_c_constants_and_a_python_enum(folder, name):
    prefix, names = ENUMERATED[(folder, name)]
    spec = load_component(COMPONENTS_DIR / folder)
    header = codegen.variables_header(spec)
    for i, value in enumerate(names):
        assert re.search(rf"^#define {prefix}_{value.upper()}\s+{i}\b", header, re.M), (prefix, value)
    members = parameter_enum(folder, name)
    assert issubclass(members, enum.IntEnum)
    assert [(m.name, int(m)) for m in members] == [(n.upper(), i) for i, n in enumerate(names)]
    assert members(1) == getattr(members, names[1].upper()) == 1
    assert spec.variable(name).min == 0 and spec.variable(name).max == len(names) - 1


@pytest.mark.parametrize("folder,name", list(ENUMERATED))
def test_model_c_compares_modes_by_name(folder, name):
    prefix, _ = ENUMERATED[(folder, name)]
    text = (COMPONENTS_DIR / folder / "model.c").read_text()
    assert not re.search(rf"m->{name}\s*[!=]=\s*\d", text), "a bare mode literal"
    assert re.search(rf"m->{name}\s*[!=]=\s*{prefix}_[A-Z]+", text)


def test_model_descriptions_list_the_named_values(any_fmu_paths):
    md = fmpy.read_model_description(str(any_fmu_paths["Plant"]))
    mode = next(v for v in md.modelVariables if v.name == "mode")
    assert mode.description.endswith("[values: 0 = kinematic, 1 = dynamic]")
    assert (int(mode.min), int(mode.max)) == (0, 1)


def test_pages_list_the_named_values():
    page = docs.component_page(load_component(COMPONENTS_DIR / "visual_controller"))
    assert "| `law` | 1 | b | `VISUAL_CONTROLLER_LAW_B` | `VisualControllerLaw.B` |" in page


def test_integer_bounds_are_generated():
    header = codegen.variables_header(load_component(COMPONENTS_DIR / "plant"))
    assert re.search(r"^#define PLANT_N_SUB_MAX\s+100000\b", header, re.M)
    assert "PLANT_MODE_MAX" not in header    # an enumerated parameter's bounds are its names


@pytest.mark.parametrize("extra,message", [
    ('type = "Integer"\nstart = 0\nvalues = ["a"]', "two or more"),
    ('type = "Integer"\nstart = 0\nvalues = ["a", "a"]', "distinct"),
    ('type = "Integer"\nstart = 0\nvalues = ["A", "b"]', "lower-case"),
    ('type = "Integer"\nstart = 0\nmax = 2\nvalues = ["a", "b"]', "max = 1"),
    ('type = "Integer"\nstart = 2\nvalues = ["a", "b"]', "not one of the named values"),
    ('start = 0.0\nvalues = ["a", "b"]', "only scalar Integer parameters"),
])
def test_bad_named_values_are_refused(tmp_path, extra, message):
    (tmp_path / "variables.toml").write_text(
        'name = "M"\n[[variables]]\nname = "k"\ncausality = "parameter"\nsource = "option: x"\n' + extra + "\n")
    with pytest.raises(SpecError, match=message):
        load_component(tmp_path)


def test_values_fill_in_min_and_max(tmp_path):
    (tmp_path / "variables.toml").write_text(
        'name = "M"\n[[variables]]\nname = "k"\ncausality = "parameter"\nsource = "option: x"\n'
        'type = "Integer"\nstart = 2\nvalues = ["a", "b", "c"]\n')
    v = load_component(tmp_path).variable("k")
    assert (v.min, v.max, v.values) == (0, 2, ("a", "b", "c"))
    assert load_component(tmp_path).enum("k").__name__ == "MK"


FMI = COMPONENTS_DIR / "fmi"


def test_state_masks_live_in_one_table():
    """Only fmi_instance.c names allowed states, in ALLOWED_STATES (and the three #defines it
    uses); every check passes an operation to the one function instance_allowed."""
    for name in ("fmi2_wrapper.c", "fmi3_wrapper.c"):
        assert not re.search(r"\bST_[A-Z_]+", (FMI / name).read_text()), name
    core = (FMI / "fmi_instance.c").read_text()
    table = core.split("ALLOWED_STATES[N_OPERATIONS] = {", 1)[1].split("};", 1)[0]
    rest = [line for line in core.replace(table, "").splitlines() if not line.startswith("#define ST_")]
    assert [line for line in rest if re.search(r"ST_(ANY|READABLE|SETTABLE)\b|ST_\w+\s*\||\|\s*ST_", line)] == []
    for text in (core, (FMI / "fmi2_wrapper.c").read_text(), (FMI / "fmi3_wrapper.c").read_text()):
        for call in re.findall(r"instance_allowed\(self, (\w+),", text):
            assert call == "op" or call.startswith("OP_"), call


def test_the_plant_leaves_rk4_to_the_shared_solver():
    plant = (COMPONENTS_DIR / "plant" / "model.c").read_text()
    assert "rk4(derivatives" in plant and not re.search(r"\bk[1-4]", plant)


def test_c_sources_cite_docs_model_md():
    for path in COMPONENTS_DIR.glob("*/*"):
        if path.suffix in (".c", ".h"):
            assert "spec section" not in path.read_text(), path
