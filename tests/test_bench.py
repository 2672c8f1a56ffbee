"""The benchmark: its table on the pipeline's own data, and the references of its scaling table."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from natproj_core.projection.benchmark import exponent
from natproj_core.projection.references import offset_reference
from tests.conftest import copy_env


def test_offset_reference_moves_left_of_the_heading_and_keeps_it_when_stopped():
    t = np.arange(6) * 0.1
    states = np.column_stack([5 * t, np.full(6, 5.0), np.zeros(6), np.zeros(6)])  # east at 5 m/s
    states[3:, 1] = 0.0  # then standing still
    out = offset_reference(states, 2.0)
    np.testing.assert_allclose(out[:, 2], 2.0)  # left of east is north, also while stopped
    np.testing.assert_allclose(out[:, [0, 1, 3]], states[:, [0, 1, 3]])
    with pytest.raises(ValueError, match="never moves"):
        offset_reference(np.zeros((3, 4)), 1.0)


def test_exponent_reads_the_growth_rate():
    n = np.array([50, 100, 200, 400])
    assert exponent(n, 0.01 * n) == pytest.approx(1.0)
    assert exponent(n, 1e-4 * n**2) == pytest.approx(2.0)


def test_bench_on_the_pipeline_data(project):
    """Engine, scip and the paper formulation side by side on the roundabout cells at frame skip 8."""
    out = subprocess.run(["natproj", "bench", "--frame-skips", "8", "--baseline-time-limit", "1", "--no-scaling",
                          "--no-corpus", "--repeats", "2"],
                         cwd=project, env=copy_env(project), capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((project / "reports" / "bench.json").read_text())
    rows = result["rows"]
    assert result["repeats"] == 2
    free = [r for r in rows if r["rules"] == "none" and r["experiment"] == "roundabout"]
    engine = [r for r in free if r["formulation"] == "engine"]
    paper = [r for r in free if r["formulation"] == "paper"]
    hosted = [r for r in free if r["formulation"] == "scip"]
    assert len(engine) == len(paper) == len(hosted) == 12  # 4 methods x 3 references
    ruled = [r for r in rows if r["rules"] == "road"]
    # the roundabout's 12 cells and the stop-sign experiment's 2, with no paper run
    assert sorted(r["formulation"] for r in ruled) == ["engine"] * 14 + ["scip"] * 14
    assert all(r["status"] == "optimal" and r["gap"] <= 1e-4 for r in ruled)
    # The roundabout's references keep the limit, so its rows never bind: the same optimum with or without them.
    for r in (r for r in ruled if r["experiment"] == "roundabout"):
        twin = next(f for f in free if (f["formulation"], f["method"], f["reference"]) ==
                    (r["formulation"], r["method"], r["reference"]))
        assert abs(r["objective"] - twin["objective"]) <= 2e-4 * twin["objective"]
    assert result["rules"]["cells"] == 14 and result["rules"]["all_within_gap"]
    assert all(r["status"] == "optimal" and r["gap"] <= 1e-4 and r["frame_skip"] == 8 for r in engine + hosted)
    for e, s in zip(engine, hosted):  # both certified within 1e-4: the same optimum
        assert (e["method"], e["reference"]) == (s["method"], s["reference"])
        assert abs(s["objective"] - e["objective"]) <= 2e-4 * e["objective"]
    assert result["scip"]["cells_meeting"]["optimal"] == 12
    for s in hosted:  # SCIP's time split: its model's build, and its solve less the plugins'
        assert 0 < s["model_seconds"] < s["seconds"] and 0 <= s["scip_own_seconds"] < s["seconds"], s
    assert all(e["model_seconds"] is None for e in engine)
    assert result["scip"]["model_seconds_median"] > 0 and result["engine"]["model_seconds_median"] is None
    for e in engine:
        p = next(r for r in paper if (r["method"], r["reference"]) == (e["method"], e["reference"]))
        if p["status"] == "optimal":  # both certified: the same optimum, within the two gaps
            assert abs(p["objective"] - e["objective"]) <= 2e-4 * e["objective"] + 1e-6
        assert p["status"] in ("optimal", "time_limit", "error")
    assert len(result["sequence_qp_floor"]) == 24 + 4
    md = (project / "reports" / "bench.md").read_text()
    assert "| method | frame skip | reference | engine [s] | nodes | scip [s] |" in md
    assert "| engine / floor | scip model [ms] | SCIP own [ms / node] |" in md and "scip's own time: model build" in md
    assert md.count("\n| ") >= 13 + 13 and "paper / engine" in md and "cells meeting each target" in md
    assert "## With the road's rules" in md and "| roundabout | kmeans7 | 8 | left | road |" in md and "| stop_sign | kmeans3 | 1 | through | road |" in md


def test_the_corpus_is_made_from_code_alone_the_same_each_time_and_multimodal():
    from natproj_core.projection.corpus import hard_instances

    a = hard_instances(0.08, 0.1, clusters=(3,), horizons=(30,), references=((1, -4.0), (3, 3.0)))
    b = hard_instances(0.08, 0.1, clusters=(3,), horizons=(30,), references=((1, -4.0), (3, 3.0)))
    assert [i.name for i in a] == ["kmeans3/fs1/30 steps/human 1 -4 m", "kmeans3/fs1/30 steps/human 3 +3 m"]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.problem.reference, y.problem.reference)
        for hx, hy in zip(x.problem.natset.steps, y.problem.natset.steps):
            assert len(hx) == len(hy) == 3, "three clusters at every step"
            for p, q in zip(hx, hy):
                np.testing.assert_array_equal(p.vertices, q.vertices)


def test_the_bench_reports_the_corpus_against_its_targets():
    from pathlib import Path

    from natproj_core.projection.corpus import hard_instances
    from pipelines.bench import _corpus_markdown, corpus
    from pipelines.params.full import load_params

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    small = hard_instances(params.project.dt, params.project.gamma, clusters=(3,), horizons=(40,), references=((2, -4.0),))
    got = corpus(params, 1, small)
    (row,) = got["rows"]
    assert row["engine"]["status"] == row["scip"]["status"] == "optimal"
    assert abs(row["scip"]["objective"] - row["engine"]["objective"]) <= 2e-4 * row["engine"]["objective"]
    assert row["floor_seconds"] > 0 and got["summary"]["instances"] == 1 and got["summary"]["all_within_gap"]
    text = "\n".join(_corpus_markdown(got))
    assert "| kmeans3/fs1/40 steps/human 2 -4 m |" in text and "Corpus: 1 instances" in text
