"""The benchmark runners' bad input: one clear line and a non-zero exit, before anything heavy runs."""

from benchmarks import bench_compose, run_all


def test_run_all_refuses_an_unknown_benchmark(capsys):
    assert run_all.main(["--only", "bench_priors,bench_nothing"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bench_nothing" in err[0] and "bench_compose" in err[0]


def test_bench_compose_refuses_a_malformed_case(capsys):
    assert bench_compose.main(["--cases", "hang_mug_tree:S2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "FILE:NAME:SEED" in err[0]
