# The experiment grid (README: "What dvc repro does"). Data outputs are persisted: each stage
# replaces them atomically, so a killed run (or refresh) leaves the last good ones in place.
stages:
  simulate:
    cmd: natproj stage simulate
    deps:
      - maps
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/executor.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/parking.py
      - natproj_core/runlog.py
      - natproj_core/simulate.py
      - natproj_core/sumo_net.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/simulate.py
    params:
      - simulate
      - logs
    outs:
      - data/raw
      - logs/simulate
    metrics:
      - reports/simulate:
          cache: false
  ingest:
    cmd: natproj stage ingest
    deps:
      - ${ingest.raw_dir}
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/ingest.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/runlog.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/ingest.py
      - pipelines/layout.py
      - pipelines/logs.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - ingest
      - logs
    outs:
      - data/tracks:
          persist: true
      - logs/ingest
  select:
    cmd: natproj stage select
    deps:
      - data/tracks
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/runlog.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/select.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - experiments
      - logs
    outs:
      - data/trajectories:
          persist: true
      - logs/select
  slice:
    cmd: natproj stage slice
    deps:
      - data/trajectories
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/runlog.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/slice.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - experiments
      - project.dt
      - logs
    outs:
      - data/slices:
          persist: true
      - logs/slice
  natset:
    cmd: natproj stage natset
    deps:
      - data/slices
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/executor.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/natset.py
      - natproj_core/runlog.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/natset.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - natset
      - logs
    outs:
      - data/natset:
          persist: true
      - logs/natset
    metrics:
      - reports/natset.json:
          cache: false
  project:
    cmd: natproj stage project
    deps:
      - data/natset
      - data/trajectories
      - natproj_core/__init__.py
      - natproj_core/banded.py
      - natproj_core/baseline.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/dynamics.py
      - natproj_core/engine.py
      - natproj_core/errors.py
      - natproj_core/executor.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/grid.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/natset.py
      - natproj_core/projection.py
      - natproj_core/references.py
      - natproj_core/runlog.py
      - natproj_core/scip_host.py
      - natproj_core/solve.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/progress.py
      - pipelines/project.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - project
      - logs
    outs:
      - data/projections:
          persist: true
      - data/solves.parquet:
          persist: true
      - logs/project
    metrics:
      - reports/project.json:
          cache: false
  report:
    cmd: natproj stage report
    deps:
      - data/trajectories
      - data/natset
      - data/projections
      - data/solves.parquet
      - maps
      - natproj_core/__init__.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/errors.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/hulls.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/report.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - experiments
    outs:
      - reports/figures
      - reports/runtime.md
    metrics:
      - reports/metrics.json:
          cache: false
    plots:
      - reports/plots/natset_steps.csv:
          x: step
          y: area
          cache: false
      - reports/plots/distance.csv:
          x: step
          y: distance
          cache: false
      - reports/plots/frame_skip_quality.json:
          x: frame_skip
          y: distance_to_finest
          cache: false
  closed_loop:
    cmd: natproj stage closed_loop
    deps:
      - data/natset
      - data/trajectories
      - natproj_core/__init__.py
      - natproj_core/banded.py
      - natproj_core/baseline.py
      - natproj_core/checks.py
      - natproj_core/closed_loop.py
      - natproj_core/clustering.py
      - natproj_core/dynamics.py
      - natproj_core/engine.py
      - natproj_core/errors.py
      - natproj_core/executor.py
      - natproj_core/faults.py
      - natproj_core/formulation.py
      - natproj_core/grid.py
      - natproj_core/hulls.py
      - natproj_core/interaction.py
      - natproj_core/lanelet.py
      - natproj_core/levelx.py
      - natproj_core/natset.py
      - natproj_core/online.py
      - natproj_core/projection.py
      - natproj_core/references.py
      - natproj_core/runlog.py
      - natproj_core/scip_host.py
      - natproj_core/solve.py
      - natproj_core/tableio.py
      - natproj_core/tasks.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/closed_loop.py
      - pipelines/config.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/progress.py
      - pipelines/project.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - closed_loop
      - project
      - logs
    outs:
      - logs/closed_loop
    metrics:
      - reports/closed_loop/closed_loop.json:
          cache: false
