"""eval.studies / eval.study_plots: the cells of each study, and a tiny resumable sweep on the simulator."""

import json

import numpy as np
import pytest

from eval.cli import main
from eval.studies import build_cells, load_study, run_study
from eval.toy_flow import ChunkFlowPolicy


def toy():
    """A chunked flow policy of horizon 8 that nudges the arm (module:factory spec for the runs)."""

    def mean(obs):
        chunk = np.zeros((8, 7), np.float32)
        chunk[:, 0] = 0.2
        chunk[:, 6] = -1
        return chunk

    return ChunkFlowPolicy(mean, 8, sigma=0.1)


def test_the_cells_of_each_study():
    cells, dropped = build_cells("latency", ("libero_spatial", "libero_10"), 16)
    # the rows of schemes that need a policy trained for them (rtc_trained, legato x 2, vlash) are left out
    assert len(cells) == 2 * 7 * 5 and len(dropped) == 2 * 4 * 5
    assert all("gives the policy a committed prefix" in d for d in dropped)

    class Trained:  # a flow policy trained for every continuation scheme, D = 8
        horizon, trained_max_delay, trained_max_ramp, vlash_max_offset = 16, 8, 2, 8

        def flow_sampler(self, obs):  # pragma: no cover - never called
            raise NotImplementedError

        def infer_prefixed(self, obs, committed, known=None, ramp=0):  # pragma: no cover
            raise NotImplementedError

        def infer_ahead(self, obs, committed):  # pragma: no cover
            raise NotImplementedError

    trained, dropped = build_cells("latency", ("libero_spatial",), 16, policy=Trained())
    assert len(trained) == 11 * 5 and not dropped
    by = {c.key: c.execution for c in trained}
    assert by["libero_spatial__legato__d4"] == "legato:execute=4"  # ramp 2 (retain), the default
    assert by["libero_spatial__legato_release__d8"] == "legato:execute=8,ramp=0"
    assert by["libero_spatial__vlash__d2"] == "vlash:execute=4"
    by = {c.key: c for c in cells}
    assert by["libero_10__rtc__d8"].execution == "rtc:execute=8"  # s = min(max(d, 4), H - d); canonical
    assert by["libero_spatial__rtc_zero__d1"].execution == "rtc:execute=4,schedule=zeros"
    assert (
        by["libero_spatial__sync__d2"].delay == 2 and by["libero_spatial__temporal_ensemble__d0"].delay == 0
    )
    cells, dropped = build_cells("latency", ("libero_spatial",), 8)
    assert len(cells) == 7 * 4
    assert sum("delay d=8 >= chunk horizon H=8" in d for d in dropped) == 7
    cells, _ = build_cells("continuation", ("libero_10",), 16)
    assert [c.execution for c in cells] == [
        "rtc:execute=6",
        "rtc:execute=6,schedule=zeros",
        "naive_async:execute=6",
    ] and {c.delay for c in cells} == {4}
    cells, _ = build_cells("staleness", ("libero_spatial", "libero_object"), 8)
    assert len(cells) == 2 * 9 * 8 and {c.execution for c in cells if c.labels["k"] == 3} == {
        "decoupled:offset=3"  # canonical: count=1 is the default
    }
    cells, _ = build_cells("matched_budget", ("libero_spatial",), 8)
    pairs = {(c.labels["e"], c.labels["S"], c.labels["protocol"]): c.execution for c in cells}
    assert pairs[(2, 1, "chunk")] == "decoupled:count=2,offset=6"  # k = H - e
    assert pairs[(2, 7, "decoupled")] == "decoupled:count=2,offset=4"  # k = min(S, 4)
    assert {c.staleness for c in cells if c.labels["S"] == 5} == {5}


def test_cells_a_policy_cannot_run_are_left_out_and_named():
    class NoVelocity:
        horizon = 16

    cells, dropped = build_cells("continuation", ("libero_10",), 16, policy=NoVelocity())
    assert [c.execution for c in cells] == ["naive_async:execute=6"]
    assert len(dropped) == 2 and "no flow_sampler" in dropped[0]

    class Live(NoVelocity):
        def attach(self, env):
            pass

    cells, dropped = build_cells("staleness", ("libero_spatial",), 16, policy=Live())
    assert all(c.staleness == 0 for c in cells)
    assert len(cells) == 8 and all("live simulator" in d for d in dropped)
    with pytest.raises(ValueError, match="unknown study 'speed'"):
        build_cells("speed", ("libero_spatial",), 8)


@pytest.mark.sim
def test_a_study_runs_cell_by_cell_resumes_and_plots(tmp_path, capsys):
    kw = dict(
        suites=("libero_spatial",), tasks=(0,), trials=1, only="__(naive_async|rtc)__d[02]$", max_steps=6
    )
    docs = run_study("latency", "test_studies:toy", tmp_path, show_progress=False, **kw)
    assert sorted(docs) == [
        "libero_spatial__naive_async__d0",
        "libero_spatial__naive_async__d2",
        "libero_spatial__rtc__d0",
        "libero_spatial__rtc__d2",
    ]
    manifest, loaded = load_study(tmp_path)
    assert manifest["horizon"] == 8 and len(manifest["cells"]) == 28 and sorted(loaded) == sorted(docs)
    cell = json.loads((tmp_path / "libero_spatial__rtc__d2" / "metrics.json").read_text())
    assert cell["config"]["execution"] == "rtc:execute=2" and cell["config"]["delay"] == 2
    before = (tmp_path / "libero_spatial__rtc__d2" / "metrics.json").read_text()
    run_study("latency", "test_studies:toy", tmp_path, show_progress=False, **kw)  # a rerun does nothing
    assert (tmp_path / "libero_spatial__rtc__d2" / "metrics.json").read_text() == before
    args = ["study", "latency", "--policy", "test_studies:toy", "--out", str(tmp_path), "--plot-only"]
    assert main(args) == 0
    assert (tmp_path / "latency.png").stat().st_size > 1000
    md = (tmp_path / "study.md").read_text()
    assert "4 of 28 cells have results" in md and "| libero_spatial__rtc__d2 | rtc:execute=2 | 2 | 0 |" in md
    capsys.readouterr()
    assert (
        main(
            ["study", "staleness", "--policy", "test_studies:toy", "--out", str(tmp_path / "s"), "--dry-run"]
        )
        == 0
    )
    assert "144 cells x 3 tasks x 2 trials = 864 episodes" in capsys.readouterr().out


def test_matched_budget_adds_the_papers_chunk_offset_for_longer_chunks():
    cells, _ = build_cells("matched_budget", ("libero_spatial",), 16)
    pairs = {(c.labels["e"], c.labels["S"], c.labels["protocol"]): c.execution for c in cells}
    assert len(cells) == 8 * 3
    assert pairs[(2, 7, "chunk")] == "decoupled:count=2,offset=14"  # k = H - e
    assert pairs[(2, 7, "chunk_paper")] == "decoupled:count=2,offset=6"  # k = 8 - e, [Staleness]'s K
    assert pairs[(3, 0, "decoupled")] == "decoupled:count=3"  # k = min(S, 4) = 0
    cells8, _ = build_cells("matched_budget", ("libero_spatial",), 8)
    assert {c.labels["protocol"] for c in cells8} == {"chunk", "decoupled"}  # k = 8 - e is "chunk"


def test_matched_budget_table_puts_the_papers_offset_beside_ours():
    from dataclasses import asdict

    from eval.study_plots import matched_budget_table

    cells, _ = build_cells("matched_budget", ("libero_spatial",), 16)
    rate = {"chunk": 0.0, "chunk_paper": 0.25, "decoupled": 0.75}
    docs = {
        c.key: {
            "suites": {
                "libero_spatial": {
                    "success_rate": rate[c.labels["protocol"]],
                    "overall_mean_progress": 0.5,
                    "n_episodes": 8,
                }
            }
        }
        for c in cells
        if (c.labels["e"], c.labels["S"]) == (2, 7)
    }
    table = matched_budget_table({"cells": [asdict(c) for c in cells]}, docs)
    head, _, row = table.splitlines()
    assert "chunk (paper K = 8) k" in head and "gap (decoupled - chunk (paper K = 8))" in head
    # chunk k = 14: 0 %, [Staleness]'s k = 6: 25 %, decoupled k = 4: 75 %, gap +50, [Staleness] Table 2's
    # 85.4 / 90.8
    assert row == "| SPATIAL | (2, 7) | 14 | 0.0 | 6 | 25.0 | 4 | 75.0 | +50.0 | 85.4 / 90.8 / +5.4 |"
