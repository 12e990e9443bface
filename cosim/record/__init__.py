"""Recording a run: the MCAP log, its metadata, the log reader, the Foxglove view, schemas and image."""
