"""The FMI bindings on fmpy (cosim/runtime/fmpy_binding.py): the slave classes that work out the C
signatures of the FMI functions once per process give every instance's functions exactly what fmpy's
own classes give them."""

from fmpy import extract, fmi2, fmi3, read_model_description

from cosim.runtime import fmpy_binding


def _signatures(fmu):
    return {name: (list(f.argnames), tuple(f.argtypes or ()), f.restype) for name, f in fmu._functions.items()}


def _slave(cls, path, unzip_dir, name):
    md = read_model_description(path)
    return cls(guid=md.guid, unzipDirectory=unzip_dir, modelIdentifier=md.coSimulation.modelIdentifier,
               instanceName=name)


def test_a_slave_made_after_the_first_has_fmpys_own_signatures_on_its_own_library(any_fmu_paths, tmp_path,
                                                                                  monkeypatch):
    path = any_fmu_paths["Camera"]
    unzip_dir = extract(path, str(tmp_path / "unzipped"))
    fmpy_cls, once_cls = {"2.0": (fmi2.FMU2Slave, fmpy_binding.FMU2SlaveOnce),
                          "3.0": (fmi3.FMU3Slave, fmpy_binding.FMU3SlaveOnce)}[read_model_description(path).fmiVersion]
    monkeypatch.setattr(fmpy_binding, "_SIGNATURES", {})
    reference = _slave(fmpy_cls, path, unzip_dir, "a")
    first, second = (_slave(once_cls, path, unzip_dir, n) for n in ("b", "c"))
    try:
        assert once_cls in fmpy_binding._SIGNATURES             # the second came from the table
        expected = _signatures(reference)
        assert len(expected) > 30 and any(args for args, _, _ in expected.values())
        for slave in (first, second):
            assert _signatures(slave) == expected
            for name, f in slave._functions.items():        # each instance calls into its own library
                assert f is getattr(slave.dll, name) and f is not reference._functions[name]
    finally:
        for slave in (reference, first, second):
            slave.freeLibrary()
