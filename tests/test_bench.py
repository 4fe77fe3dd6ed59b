"""``cobt bench --json``: the shape of its figures (never their values: timing is not tested)."""

import json

from cobt.cli import main


def test_bench_json_prints_one_object_with_every_figure_and_its_baseline(capsys):
    assert main(["bench", "--json", "--quick", "--repeats", "1"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 1, "--json prints one JSON object and nothing else"
    figures = json.loads(printed[0])
    for key in (
        "learn_s",
        "learn_naive_s",
        "learn_ratio",
        "learn_cpu_s",
        "learn_naive_cpu_s",
        "learn_cpu_ratio",
        "learn_core_s",
        "learn_naive_core_s",
        "learn_core_ratio",
        "control_cycle_p99_ms",
        "control_cycle_composite_p99_ms",
        "tick_p99_ms",
        "tick_composite_p99_ms",
        "rpc_noop_ms",
        "bare_zenoh_ms",
        "rpc_ratio",
    ):
        assert isinstance(figures[key], float) and figures[key] > 0, key
    assert figures["cores"] >= 1 and isinstance(figures["cores"], int)
    assert "eval_s" not in figures, "the evaluation runs only when asked for (--eval)"
    assert figures["recording"] == {
        "task": "pick_place",
        "seed": 0,
        "samples": 10853,
        "duration_s": 21.7,
    }
    assert figures["control_cycle"]["insert"]["actions"] == 6
    assert figures["control_cycle"]["composite"]["actions"] == 15
    assert set(figures["learn_stages_s"]) >= {"read", "segmentation", "primitives", "store"}
