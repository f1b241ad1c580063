"""The Monte Carlo runner, its resume behaviour, summaries and the collector (no Hydra here)."""

import dataclasses

import equinox as eqx
import numpy as np
import pandas as pd
import pytest

from pdrjax.evaluate.simulated import Metrics
from pdrjax.pdr import PdrParams, Robust
from pdrjax.sim import Scenario
from pdrjax.study import (
    apply_point,
    bootstrap_ci,
    collect,
    grid_points,
    monte_carlo,
    ordering_fraction,
    summarize,
    table_markdown,
)
from pdrjax.study import montecarlo as montecarlo_module
from pdrjax.study.montecarlo import RESULT_CODES
from pdrjax.study.tasks import write_table

TINY = Scenario(calibration_s=10.0, still_s=2.0, walk_s=20.0, max_steps=64)
METRICS = ["closed_loop_percent", "final_error_m", "ate_m", "heading_rmse_rad", "step_f1"]


def test_grid_points_are_the_cartesian_product():
    points = grid_points({"pdr.fusion.alpha": [0.7, 0.9], "sim.drift_std_uT": [1, 2, 3]})
    assert len(points) == 6
    assert points[0] == {"pdr.fusion.alpha": 0.7, "sim.drift_std_uT": 1.0}
    assert grid_points(None) == [{}]
    with pytest.raises(ValueError, match=r"start with one of \['pdr\.'"):
        grid_points({"alpha": [0.7]})
    with pytest.raises(ValueError, match="non-empty list"):
        grid_points({"pdr.fusion.alpha": []})


def test_apply_point_sets_traced_fields_and_refuses_others():
    point = {
        "pdr.fusion.alpha": 0.6,
        "sim.sensors.mag_noise_std": 2.0,
        "pdr.alignment.tilt_gain": 0.1,
        "magnetics.hard_iron_max_uT": 20.0,
    }
    scenario, params = apply_point(TINY, PdrParams(), point)
    assert float(params.fusion.alpha) == 0.6 and float(params.alignment.tilt_gain) == 0.1
    assert float(scenario.sensors.mag_noise_std) == 2.0
    assert float(scenario.error_ranges.hard_iron_max_uT) == 20.0
    with pytest.raises(ValueError, match="static"):
        apply_point(TINY, PdrParams(), {"sim.walk_s": 30.0})
    with pytest.raises(ValueError, match="has no field 'alfa'"):
        apply_point(TINY, PdrParams(), {"pdr.fusion.alfa": 0.6})
    with pytest.raises(ValueError, match="not a scalar parameter"):
        apply_point(TINY, PdrParams(), {"pdr.fusion": 0.6})


@pytest.fixture(scope="module")
def small_table():
    return monte_carlo(
        TINY, num_walks=2, chunk_size=2, grid={"pdr.fusion.alpha": [0.7, 0.9]}, seed=3, progress=False
    )


def test_one_row_per_walk_scheme_and_point_with_metrics_and_provenance(small_table):
    table = small_table
    assert len(table) == 2 * 3 * 2
    assert set(table["scheme"]) == {"uncalibrated", "initial", "online"}
    assert sorted(set(table["pdr.fusion.alpha"])) == [0.7, 0.9]
    # One column per parameter, holding the value used: the swept one and every other, by its path.
    assert table["pdr.length.tau"].eq(0.28).all() and set(table["pdr.fusion"]) == {"eq33"}
    assert not [c for c in table.columns if c.startswith("config.")]
    for column in [*METRICS, "fit_result", "fit_ok", "num_steps", "git_commit", "jax_version", "seed"]:
        assert column in table, column
    assert np.isfinite(table[METRICS].to_numpy(float)).all()
    assert table["fit_ok"].all()


def test_values_shared_by_every_point_stay_unbatched(small_table):
    """`_stack_points` stacks only the values that differ between points, and makes a shared zero tilt
    gain a constant (the pipeline then takes the attitude's prefix product); a sweep over the tilt gain runs the
    attitude's loop, and its zero point gives the rows of the prefix-product run."""
    points = [PdrParams(), eqx.tree_at(lambda p: p.fusion.alpha, PdrParams(), 0.9)]
    values, axes = montecarlo_module._stack_points(points)
    assert axes.count == 2
    assert axes.axes.fusion.alpha == 0 and values.fusion.alpha.shape == (2,)
    assert axes.axes.alignment.tilt_gain is None
    assert values.alignment.tilt_gain == 0.0 and isinstance(values.alignment.tilt_gain, float)  # a constant
    tilted = eqx.tree_at(lambda p: p.alignment.tilt_gain, PdrParams(), 0.05)
    gains = montecarlo_module._stack_points([PdrParams(), tilted])[0].alignment.tilt_gain
    assert not isinstance(gains, float) and gains.shape == (2,)
    swept = monte_carlo(
        TINY,
        num_walks=2,
        chunk_size=2,
        grid={"pdr.fusion.alpha": [0.7], "pdr.alignment.tilt_gain": [0.0, 0.05]},
        seed=3,
        schemes=("initial",),
        progress=False,
    )
    at_zero = swept[swept["pdr.alignment.tilt_gain"] == 0.0].reset_index(drop=True)
    unbatched = small_table[
        (small_table["pdr.fusion.alpha"] == 0.7) & (small_table["scheme"] == "initial")
    ].reset_index(drop=True)
    np.testing.assert_allclose(
        at_zero[METRICS].to_numpy(float), unbatched[METRICS].to_numpy(float), rtol=1e-9
    )
    tilted = swept[swept["pdr.alignment.tilt_gain"] == 0.05]
    assert not np.allclose(tilted["heading_rmse_rad"], at_zero["heading_rmse_rad"], rtol=1e-6)


def test_named_points_run_one_setting_each_and_label_their_rows(small_table):
    """Named points (an ablation) instead of a grid: the same walks as the grid of the same values, each
    point labelled in ``point_name`` and in the summary."""
    named = monte_carlo(
        TINY,
        num_walks=2,
        chunk_size=2,
        points={"slow_gyro": {"pdr.fusion.alpha": 0.7}, "fast_gyro": {"pdr.fusion.alpha": 0.9}},
        seed=3,
        progress=False,
    )
    pd.testing.assert_frame_equal(named[METRICS], small_table[METRICS])
    assert list(named.groupby("point")["point_name"].first()) == ["slow_gyro", "fast_gyro"]
    summary = summarize(named)
    assert "point_name" in summary and "pdr.fusion.alpha" not in summary
    assert "| slow_gyro | uncalibrated |" in table_markdown(summary)
    with pytest.raises(ValueError, match="a grid or named points, not both"):
        monte_carlo(TINY, grid={"pdr.fusion.alpha": [0.7]}, points={"a": {}}, progress=False)
    with pytest.raises(ValueError, match=r"points: a: parameter names start with one of"):
        monte_carlo(TINY, points={"a": {"alpha": 0.7}}, progress=False)
    with pytest.raises(ValueError, match=r"points: a: pdr\.fusion\.alpha must be a number"):
        monte_carlo(TINY, points={"a": {"pdr.fusion.alpha": "high"}}, progress=False)


def test_results_are_deterministic_and_independent_of_the_chunking(small_table, monkeypatch):
    trims = []
    monkeypatch.setattr(montecarlo_module, "release_freed_memory", lambda: trims.append(1) or True)
    again = monte_carlo(
        TINY, num_walks=2, chunk_size=1, grid={"pdr.fusion.alpha": [0.7, 0.9]}, seed=3, progress=False
    )
    pd.testing.assert_frame_equal(small_table[METRICS], again[METRICS])
    assert len(trims) == 2  # freed memory handed back after every chunk (flat RSS over long runs)


def test_release_freed_memory_trims_on_glibc_and_is_a_no_op_elsewhere():
    import platform

    from pdrjax._platform import release_freed_memory

    assert release_freed_memory() is (platform.libc_ver()[0] == "glibc")


def test_an_interrupted_run_resumes_without_repeating_work(tmp_path, monkeypatch, small_table):
    calls = []
    original = montecarlo_module._simulate_batch

    def counting(scenario, keys):
        calls.append(int(keys.shape[0]))
        return original(scenario, keys)

    monkeypatch.setattr(montecarlo_module, "_simulate_batch", counting)

    def stop_after_first_chunk(message):
        raise KeyboardInterrupt(message)

    kwargs = dict(num_walks=2, chunk_size=1, grid={"pdr.fusion.alpha": [0.7, 0.9]}, seed=3, out_dir=tmp_path)
    with pytest.raises(KeyboardInterrupt):
        monte_carlo(TINY, progress=stop_after_first_chunk, **kwargs)
    chunks = sorted((tmp_path / "chunks").glob("*.csv"))
    assert [c.name for c in chunks] == ["walks-0000000-0000001.csv"]
    assert not list((tmp_path / "chunks").glob(".*"))  # no half-written file left behind
    assert calls == [1]
    resumed = monte_carlo(TINY, progress=False, **kwargs)
    assert calls == [1, 1]  # only the second walk was simulated again
    pd.testing.assert_frame_equal(resumed[METRICS], small_table[METRICS], check_exact=False, rtol=1e-12)
    # Walks handed back whole: with every chunk on disk only the kept walk's chunk runs again, and it
    # is the walk the table scored, at each parameter point.
    table, kept = monte_carlo(TINY, progress=False, keep_walks=[1], **kwargs)
    assert calls == [1, 1, 1]
    pd.testing.assert_frame_equal(table[METRICS], resumed[METRICS])
    assert [(k.point, k.walk) for k in kept] == [(0, 1), (1, 1)]
    for k in kept:
        assert set(k.results) == {"uncalibrated", "initial", "online"}
        assert k.recording.mag.shape[0] == k.truth.position_m.shape[0]
        for scheme, result in k.results.items():
            row = table[(table.walk == 1) & (table.point == k.point) & (table.scheme == scheme)]
            np.testing.assert_allclose(float(result.closed_loop_percent), row["closed_loop_percent"].item())
            assert int(np.sum(result.steps.mask)) == row["num_steps"].item()
    # A directory that holds another configuration's results is refused.
    with pytest.raises(ValueError, match="another configuration"):
        monte_carlo(TINY, progress=False, **{**kwargs, "seed": 4})


def test_damaged_chunks_are_computed_again_and_the_table_equals_an_uninterrupted_run(
    tmp_path, monkeypatch, small_table, caplog
):
    """Chunks cut short, corrupted in place, deleted, or left without their sidecar: the rerun recomputes
    exactly those (a logged warning names each) and the table equals the uninterrupted run's."""
    calls = []
    original = montecarlo_module._simulate_batch
    monkeypatch.setattr(
        montecarlo_module,
        "_simulate_batch",
        lambda s, keys: calls.append(int(keys[0][1])) or original(s, keys),
    )
    kwargs = dict(num_walks=2, chunk_size=1, grid={"pdr.fusion.alpha": [0.7, 0.9]}, seed=3, out_dir=tmp_path)
    monte_carlo(TINY, progress=False, **kwargs)
    first, second = sorted((tmp_path / "chunks").glob("walks-*.csv"))
    assert (tmp_path / "chunks" / f"{first.name}.check.json").exists()
    keys = [int(k[1]) for k in montecarlo_module.walk_keys(3, 0, 2)]

    def rerun():
        calls.clear()
        caplog.clear()
        with caplog.at_level("WARNING", logger="pdrjax.study"):
            table = monte_carlo(TINY, progress=False, **kwargs)
        pd.testing.assert_frame_equal(table[METRICS], small_table[METRICS], check_exact=False, rtol=1e-12)
        return [r.getMessage() for r in caplog.records]

    data = first.read_bytes()
    first.write_bytes(data[: len(data) // 2])  # cut to half its bytes
    corrupted = bytearray(second.read_bytes())
    corrupted[len(corrupted) // 2] ^= 0x01  # one bit, same size
    second.write_bytes(bytes(corrupted))
    messages = rerun()
    assert sorted(calls) == sorted(keys)
    assert any(first.name in m and "bytes where" in m for m in messages), messages
    assert any(second.name in m and "SHA-256 mismatch" in m for m in messages), messages

    first.unlink()  # deleted, its sidecar left behind
    (tmp_path / "chunks" / f"{second.name}.check.json").unlink()  # a write that did not finish
    messages = rerun()
    assert sorted(calls) == sorted(keys)
    assert any(first.name in m and "missing" in m for m in messages), messages
    assert any(second.name in m and "no checksum file" in m for m in messages), messages

    # A damaged study.json is written again; the whole chunks of this configuration are kept.
    (tmp_path / "study.json").write_text('{"config_ha')
    messages = rerun()
    assert calls == [] and any("study.json is damaged" in m for m in messages), messages
    assert messages == [m for m in messages if "study.json" in m]
    assert rerun() == [] and calls == []  # now whole: nothing recomputed, nothing said

    # A chunk whose sidecar names another configuration is refused, never overwritten.
    sidecar = tmp_path / "chunks" / f"{first.name}.check.json"
    sidecar.write_text(sidecar.read_text().replace('"config_hash": "', '"config_hash": "x'))
    with pytest.raises(ValueError, match=rf"another configuration \({first.name}.check.json has hash x"):
        monte_carlo(TINY, progress=False, **kwargs)


@pytest.mark.slow
def test_hostile_settings_over_hundreds_of_walks_flag_every_non_finite_metric():
    """200 walk runs under hostile settings (magnetometer noise 10 µT, a calibration tilted by only
    0.05 rad, ×10 residual-bias drift), at the default step threshold and one no step can pass: every
    row with a non-finite metric carries a result code that says why, and none is unexplained."""
    hostile = eqx.tree_at(
        lambda s: (s.sensors.mag_noise_std, s.calibration_tilt_rad, s.drift_std_uT),
        TINY,
        (10.0, 0.05, 20.0),
    )
    grid = {"pdr.steps.threshold_mps2": [float(PdrParams().steps.threshold_mps2), 40.0]}
    table = monte_carlo(hostile, num_walks=100, chunk_size=50, grid=grid, seed=11, progress=False)
    assert len(table) == 100 * 3 * 2
    metrics = [f.name for f in dataclasses.fields(Metrics) if f.name != "steps"]
    metrics += ["step_precision", "step_recall", "step_f1"]
    non_finite = ~np.isfinite(table[metrics].to_numpy(float)).all(axis=1)
    codes = table["result_code"]
    assert (codes[non_finite] != "ok").all() and (codes == "ok").eq(
        ~non_finite & table.fit_ok & (table.num_steps > 0)
    ).all()
    assert not codes.str.contains("non_finite").any(), table[codes.str.contains("non_finite")]
    # Both failure kinds occur (the test exercises them), and every code is a documented one.
    assert codes.str.contains("no_steps").any() and codes.str.contains("fit_").any() and (codes == "ok").any()
    for code in set(codes):
        for part in code.split("+"):
            assert part in RESULT_CODES or (part.startswith("fit_") and "fit_<result>" in RESULT_CODES), part


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="schemes must be"):
        monte_carlo(TINY, schemes=["magic"], num_walks=1, progress=False)
    with pytest.raises(ValueError, match="num_walks"):
        monte_carlo(TINY, num_walks=0, progress=False)
    with pytest.raises(ValueError, match="chunk_size"):
        monte_carlo(TINY, num_walks=1, chunk_size=0, progress=False)
    for bad in ([2], [-1], [0.5], ["0"]):
        with pytest.raises(ValueError, match="keep_walks must be walk indices"):
            monte_carlo(TINY, num_walks=2, keep_walks=bad, progress=False)
    with pytest.raises(ValueError, match=r"grid: pdr\.fusion\.gamma"):
        monte_carlo(TINY, num_walks=1, grid={"pdr.fusion.gamma": [1.0]}, progress=False)


def test_robust_fusion_runs_in_the_batch_and_is_recorded(small_table):
    robust = monte_carlo(TINY, PdrParams(fusion=Robust()), schemes=["online"], num_walks=2, progress=False)
    assert set(robust["pdr.fusion"]) == {"robust"} and set(small_table["pdr.fusion"]) == {"eq33"}
    assert np.isfinite(robust["closed_loop_percent"]).all() and (robust["num_steps"] > 10).all()


def _synthetic_table():
    # Walks 0–3 keep the order uncalibrated > initial > online; walk 4 does not.
    values = {
        "uncalibrated": [6.0, 7.0, 5.0, 8.0, 1.0],
        "initial": [3.0, 3.5, 2.0, 4.0, 2.0],
        "online": [0.3, 0.5, 0.2, 0.4, 0.1],
    }
    rows = [
        {"walk": w, "point": 0, "scheme": s, "closed_loop_percent": v[w]}
        for s, v in values.items()
        for w in range(5)
    ]
    return pd.DataFrame(rows)


def test_summary_statistics_and_ordering_known_answers():
    table = _synthetic_table()
    np.testing.assert_allclose(ordering_fraction(table).loc[0], 0.8)
    summary = summarize(table).set_index("scheme")
    assert list(summary.index) == ["uncalibrated", "initial", "online"]
    np.testing.assert_allclose(summary.loc["uncalibrated", "median"], 6.0)
    np.testing.assert_allclose(summary.loc["initial", "q1"], 2.0)
    np.testing.assert_allclose(summary.loc["initial", "q3"], 3.5)
    np.testing.assert_allclose(summary.loc["online", "mean"], 0.3)
    np.testing.assert_allclose(summary.loc["online", "paper"], 0.34)
    assert (summary["ci_low"] <= summary["median"]).all() and (summary["median"] <= summary["ci_high"]).all()
    markdown = table_markdown(summarize(table))
    assert "| uncalibrated | 5 | 6.00 |" in markdown and "80 %" in markdown and "6.51" in markdown


def test_bootstrap_ci_is_deterministic_and_covers_the_median():
    values = np.random.default_rng(0).normal(size=200)
    low, high = bootstrap_ci(values, seed=1)
    assert (low, high) == bootstrap_ci(values, seed=1)
    assert low < np.median(values) < high and high - low < 0.5


def test_collect_merges_finished_jobs_only(tmp_path):
    for job in ["a=1", "a=2"]:
        (tmp_path / job).mkdir()
        write_table(_synthetic_table(), tmp_path / job / "results.csv")
    (tmp_path / "unfinished" / "chunks").mkdir(parents=True)
    merged = collect(tmp_path)
    assert len(merged) == 30 and set(merged["job"]) == {"a=1", "a=2"}
    with pytest.raises(FileNotFoundError, match="no finished"):
        collect(tmp_path / "unfinished")


def test_collect_refuses_a_damaged_table_or_chunk_naming_it(tmp_path):
    for job in ["a=1", "a=2"]:
        (tmp_path / job).mkdir()
        write_table(_synthetic_table(), tmp_path / job / "results.csv")
    (tmp_path / "unfinished" / "chunks").mkdir(parents=True)
    chunk = write_table(_synthetic_table(), tmp_path / "unfinished" / "chunks" / "walks-0000000-0000005.csv")
    chunk.write_bytes(chunk.read_bytes()[:-40])  # a copy cut short
    with pytest.raises(
        ValueError, match=r"1 damaged file\(s\).*unfinished/chunks/walks-0000000-0000005\.csv: "
    ):
        collect(tmp_path)
    chunk.unlink()
    with pytest.raises(ValueError, match=r"walks-0000000-0000005\.csv: the file is missing"):
        collect(tmp_path)  # deleted: its sidecar says it was written
    (tmp_path / "unfinished" / "chunks" / f"{chunk.name}.check.json").unlink()
    assert len(collect(tmp_path)) == 30
    # Rows replaced in place (same size), then a table never proved whole (no sidecar): refused too.
    path = tmp_path / "a=2" / "results.csv"
    path.write_text(path.read_text().replace("uncalibrated", "uncalibrateD"))
    with pytest.raises(ValueError, match=r"a=2/results\.csv: its contents changed"):
        collect(tmp_path)
    (tmp_path / "a=2" / "results.csv.check.json").unlink()
    with pytest.raises(ValueError, match=r"a=2/results\.csv: it has no checksum file"):
        collect(tmp_path)


def test_collected_jobs_are_named_by_what_differs():
    from pdrjax.study.collect import _short_job_names

    jobs = pd.Series(["reading=a,study.num_walks=100", "reading=b,study.num_walks=100"])
    assert _short_job_names(jobs) == {jobs[0]: "a", jobs[1]: "b"}
    two = pd.Series(["x=1,y=2", "x=1,y=3", "x=2,y=3"])
    assert _short_job_names(two) == {"x=1,y=2": "x=1,y=2", "x=1,y=3": "x=1,y=3", "x=2,y=3": "x=2,y=3"}
