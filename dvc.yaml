# The experiment grid (README: "What dvc repro does"). Data outputs are persisted: each stage
# replaces them atomically, so a killed run (or refresh) leaves the last good ones in place.
stages:
  simulate:
    cmd: natproj stage simulate
    deps:
      - maps
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - natproj_core/rules/__init__.py
      - natproj_core/rules/monitor.py
      - natproj_core/rules/road_rules.py
      - natproj_core/twin/__init__.py
      - natproj_core/twin/interaction.py
      - natproj_core/twin/parking.py
      - natproj_core/twin/simulate.py
      - natproj_core/twin/sumo_net.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/logs.py
      - pipelines/params/simulate.py
      - pipelines/simulate.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - simulate
      - logs
    outs:
      - data/raw
      - data/stops
      - logs/simulate
    metrics:
      - reports/simulate:
          cache: false
      - reports/rules.json:
          cache: false
  ingest:
    cmd: natproj stage ingest
    deps:
      - ${ingest.raw_dir}
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/ingest.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/ingest.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/ingest.py
      - pipelines/params/logs.py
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
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/experiments.py
      - pipelines/params/ingest.py
      - pipelines/params/logs.py
      - pipelines/params/select.py
      - pipelines/select.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - ingest
      - select
      - experiments
      - logs
    outs:
      - data/trajectories:
          persist: true
      - data/held_out:
          persist: true
      - logs/select
  context:
    cmd: natproj stage context
    deps:
      - data/tracks
      - data/trajectories
      - data/held_out
      - data/stops
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/context.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/context.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/context.py
      - pipelines/params/experiments.py
      - pipelines/params/logs.py
      - pipelines/params/select.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - context
      - experiments
      - logs
    outs:
      - data/contexts:
          persist: true
      - logs/context
    metrics:
      - reports/context.json:
          cache: false
  slice:
    cmd: natproj stage slice
    deps:
      - data/trajectories
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/experiments.py
      - pipelines/params/logs.py
      - pipelines/params/select.py
      - pipelines/slice.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - experiments
      - logs
    outs:
      - data/slices:
          persist: true
      - logs/slice
  natset:
    cmd: natproj stage natset
    deps:
      - data/contexts
      - data/slices
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - natproj_core/sets/__init__.py
      - natproj_core/sets/clustering.py
      - natproj_core/sets/conditioned.py
      - natproj_core/sets/hulls.py
      - natproj_core/sets/natset.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/natset.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/experiments.py
      - pipelines/params/logs.py
      - pipelines/params/natset.py
      - pipelines/params/select.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - experiments
      - natset
      - logs
    outs:
      - data/natset:
          persist: true
      - logs/natset
    metrics:
      - reports/natset.json:
          cache: false
  coverage:
    cmd: natproj stage coverage
    deps:
      - data/tracks
      - data/trajectories
      - data/held_out
      - data/contexts
      - data/natset
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/data/__init__.py
      - natproj_core/data/context.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/status.py
      - natproj_core/sets/__init__.py
      - natproj_core/sets/clustering.py
      - natproj_core/sets/conditioned.py
      - natproj_core/sets/coverage.py
      - natproj_core/sets/hulls.py
      - natproj_core/sets/natset.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/coverage.py
      - pipelines/layout.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/context.py
      - pipelines/params/experiments.py
      - pipelines/params/natset.py
      - pipelines/params/select.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - context
      - experiments
      - natset
    metrics:
      - reports/coverage.json:
          cache: false
  project:
    cmd: natproj stage project
    deps:
      - data/natset
      - data/trajectories
      - maps
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/kept.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/banded.py
      - natproj_core/projection/baseline.py
      - natproj_core/projection/defaults.py
      - natproj_core/projection/dynamics.py
      - natproj_core/projection/engine.py
      - natproj_core/projection/formulation.py
      - natproj_core/projection/grid.py
      - natproj_core/projection/problem.py
      - natproj_core/projection/references.py
      - natproj_core/projection/rules.py
      - natproj_core/projection/scip_host.py
      - natproj_core/projection/solve.py
      - natproj_core/projection/status.py
      - natproj_core/projection/stops.py
      - natproj_core/rules/__init__.py
      - natproj_core/rules/monitor.py
      - natproj_core/rules/road_rules.py
      - natproj_core/sets/__init__.py
      - natproj_core/sets/clustering.py
      - natproj_core/sets/conditioned.py
      - natproj_core/sets/hulls.py
      - natproj_core/sets/natset.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/experiments.py
      - pipelines/params/grid.py
      - pipelines/params/logs.py
      - pipelines/params/natset.py
      - pipelines/params/project.py
      - pipelines/params/select.py
      - pipelines/progress.py
      - pipelines/project.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - experiments
      - natset
      - project
      - logs
    outs:
      - data/projections:
          persist: true
      - data/solves.parquet:
          persist: true
      - data/rule_checks.parquet:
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
      - data/rule_checks.parquet
      - maps
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/faults.py
      - natproj_core/data/__init__.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/rules.py
      - natproj_core/projection/status.py
      - natproj_core/rules/__init__.py
      - natproj_core/rules/road_rules.py
      - natproj_core/sets/__init__.py
      - natproj_core/sets/clustering.py
      - natproj_core/sets/conditioned.py
      - natproj_core/sets/hulls.py
      - natproj_core/sets/natset.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/layout.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/experiments.py
      - pipelines/params/natset.py
      - pipelines/params/select.py
      - pipelines/report.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - experiments
      - natset
    outs:
      - reports/figures
      - reports/runtime.md
      - reports/rules.md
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
      - data/held_out
      - data/contexts
      - data/tracks
      - natproj_core/__init__.py
      - natproj_core/common/__init__.py
      - natproj_core/common/checks.py
      - natproj_core/common/errors.py
      - natproj_core/common/executor.py
      - natproj_core/common/faults.py
      - natproj_core/common/geometry.py
      - natproj_core/common/kept.py
      - natproj_core/common/runlog.py
      - natproj_core/data/__init__.py
      - natproj_core/data/context.py
      - natproj_core/data/lanelet.py
      - natproj_core/data/levelx.py
      - natproj_core/data/tableio.py
      - natproj_core/data/tasks.py
      - natproj_core/projection/__init__.py
      - natproj_core/projection/banded.py
      - natproj_core/projection/baseline.py
      - natproj_core/projection/closed_loop.py
      - natproj_core/projection/defaults.py
      - natproj_core/projection/dynamics.py
      - natproj_core/projection/encounters.py
      - natproj_core/projection/engine.py
      - natproj_core/projection/formulation.py
      - natproj_core/projection/grid.py
      - natproj_core/projection/interaction.py
      - natproj_core/projection/online.py
      - natproj_core/projection/problem.py
      - natproj_core/projection/references.py
      - natproj_core/projection/rules.py
      - natproj_core/projection/scip_host.py
      - natproj_core/projection/solve.py
      - natproj_core/projection/status.py
      - natproj_core/projection/stops.py
      - natproj_core/rules/__init__.py
      - natproj_core/rules/monitor.py
      - natproj_core/rules/road_rules.py
      - natproj_core/sets/__init__.py
      - natproj_core/sets/clustering.py
      - natproj_core/sets/conditioned.py
      - natproj_core/sets/hulls.py
      - natproj_core/sets/natset.py
      - pipelines/__init__.py
      - pipelines/cli.py
      - pipelines/closed_loop.py
      - pipelines/encounters.py
      - pipelines/layout.py
      - pipelines/logs.py
      - pipelines/params/__init__.py
      - pipelines/params/base.py
      - pipelines/params/closed_loop.py
      - pipelines/params/context.py
      - pipelines/params/experiments.py
      - pipelines/params/grid.py
      - pipelines/params/logs.py
      - pipelines/params/natset.py
      - pipelines/params/project.py
      - pipelines/params/select.py
      - pipelines/progress.py
      - pipelines/project.py
      - schemas/__init__.py
      - schemas/tables.py
    params:
      - select
      - context
      - experiments
      - natset
      - project
      - closed_loop
      - logs
    outs:
      - logs/closed_loop
      - reports/closed_loop/encounters.png
    metrics:
      - reports/closed_loop/closed_loop.json:
          cache: false
