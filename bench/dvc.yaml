# The engine benchmark, on demand and outside the default `dvc repro` (its baseline solves run
# into their time limits): `dvc repro bench/dvc.yaml`, or `natproj bench` with options.
stages:
  bench:
    wdir: ..
    cmd: natproj stage bench
    deps:
      - data/natset
      - data/trajectories
      - natproj_core/engine.py
      - natproj_core/banded.py
      - natproj_core/references.py
      - pipelines/bench.py
      - natproj_core/baseline.py
      - natproj_core/projection.py
      - natproj_core/benchmark.py
    params:
      - project
    outs:
      - reports/bench.md:
          cache: false
    metrics:
      - reports/bench.json:
          cache: false
