"""Where each stage writes, relative to the project root (the only place that knows the layout)."""

from pathlib import Path

DATA = Path("data")
RAW = DATA / "raw"  # the simulated default data; ingest.raw_dir may point elsewhere
TRACKS = DATA / "tracks"
TRAJECTORIES = DATA / "trajectories"
HELD_OUT = DATA / "held_out"  # the trajectories of the recordings each experiment holds out of its sets
SLICES = DATA / "slices"
CONTEXTS = DATA / "contexts"  # each experiment trajectory's interaction context per step
NATSET = DATA / "natset"
LOGS = Path("logs")
REPORTS = Path("reports")
NATSET_SUMMARY = REPORTS / "natset.json"
COVERAGE_REPORT = REPORTS / "coverage.json"  # held-out coverage of the conditioned sets, their area past crosswalks
CONTEXT_REPORT = REPORTS / "context.json"  # the contexts' shares, and their agreement with the twin's stop causes
PROJECTIONS = DATA / "projections"
SOLVES = DATA / "solves.parquet"
RULE_CHECKS = DATA / "rule_checks.parquet"  # the rule monitor on the grid's humans, references and projections
PROJECT_SUMMARY = REPORTS / "project.json"
FIGURES = REPORTS / "figures"
REFRESH = Path("refresh")  # lock, log.jsonl, quarantine/ and the pending marker of natproj refresh
SIMULATE_REPORTS = REPORTS / "simulate"
RULES_REPORT = REPORTS / "rules.json"  # the rule monitor's violation rates of the twin's humans
STOPS = DATA / "stops"  # the twin's full stops with their causes, one table per recording
BENCH_JSON = REPORTS / "bench.json"
BENCH_MD = REPORTS / "bench.md"
