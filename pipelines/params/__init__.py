"""params.yaml, read by sections: each stage reads and checks only the sections it uses
(`pipelines/<stage>.py`'s `load`), so that its DVC dependencies are only the code of those
checks. `pipelines.params.full.load_params` reads every section, for the commands that span
the grid (bench, refresh, closed-loop) and for a whole check of the file."""
