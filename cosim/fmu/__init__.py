"""Building the component FMUs: the variable spec, C code generation, compilation, pages, model descriptions."""
