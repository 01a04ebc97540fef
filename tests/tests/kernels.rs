//! `learner bench kernels --json`: the keys users check, with figures that are per-call
//! times of the real kernels (finite, positive, thread CPU within wall) and ratios that
//! are the quotients of the figures beside them.

use integration_tests::learner;

#[test]
fn the_kernel_report_has_every_key_and_consistent_figures() {
    let out = learner(&[
        "bench",
        "kernels",
        "--json",
        "--blocks",
        "2",
        "--block-ms",
        "1",
        "--learner-threads",
        "2",
        "--obs-dims",
        "4,64",
    ]);
    integration_tests::ok(&out);
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    let figure = |key: &str, size: &str| {
        let v = report[key][size]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}.{size} missing: {report}"));
        assert!(v.is_finite() && v > 0.0, "{key}.{size} = {v}");
        v
    };
    assert_eq!(report["learner_threads"], 2, "{report}");
    for size in ["64x64", "128x128", "256x256"] {
        figure("train_step_threads_us", size);
    }
    // The machine's own peaks, and each train step judged against the best of them.
    let peaks = report["peak_gflops"].as_object().expect("peak_gflops");
    assert!(figure("peak_gflops", "sse2_mul_add") > 0.0);
    let best = |op: &str| {
        peaks
            .iter()
            .filter(|(k, _)| k.ends_with(op))
            .filter_map(|(_, v)| v.as_f64())
            .fold(0.0f64, f64::max)
    };
    assert!((figure("train_step_flops", "128x128") / 1e6 - 10.98).abs() < 0.01);
    for size in ["64x64", "128x128", "256x256"] {
        let us = figure("train_step_us", size);
        let flops = figure("train_step_flops", size);
        let over = figure("train_step_over_mul_add_peak", size);
        let at_peak_us = flops / best("_mul_add") / 1e3;
        assert!(
            (over - us / at_peak_us).abs() < 1e-6 * over,
            "{size}: {report}"
        );
        if peaks.keys().any(|k| k.ends_with("_fma")) {
            let over = figure("train_step_over_fma_peak", size);
            assert!((over - us / (flops / best("_fma") / 1e3)).abs() < 1e-6 * over);
        }
    }
    let small = figure("train_step_us", "64x64");
    let big = figure("train_step_us", "256x256");
    assert!(
        big > small,
        "a 256-wide step costs more than a 64-wide one: {report}"
    );
    for size in ["10000", "100000", "1000000", "D4", "D64"] {
        let (per, uniform) = (
            figure("per_sample_update_us", size),
            figure("uniform_sample_us", size),
        );
        let ratio = figure("per_over_uniform", size);
        assert!((ratio - per / uniform).abs() < 1e-9 * ratio, "{report}");
    }
    let detail = report["detail"].as_array().expect("detail");
    assert_eq!(detail.len(), 16, "{report}");
    for d in detail {
        let (wall, cpu) = (&d["timing"]["wall_us"], &d["timing"]["cpu_us"]);
        for s in [wall, cpu] {
            let (lo, mid, hi) = (
                s["min"].as_f64().expect("min"),
                s["median"].as_f64().expect("median"),
                s["max"].as_f64().expect("max"),
            );
            assert!(lo <= mid && mid <= hi, "{d}");
        }
        // One thread cannot use more CPU than the wall time of the same block (clock
        // granularity aside), so neither can the median block; two threads twice that.
        let (w, c) = (
            wall["median"].as_f64().expect("wall"),
            cpu["median"].as_f64().expect("cpu"),
        );
        let threads = if d["kernel"] == "train_step_threads" {
            2.0
        } else {
            1.0
        };
        assert!(c <= threads * w * 1.05 + 1.0, "{d}");
    }
    assert_eq!(
        report["machine"]["cores"].as_u64().map(|c| c > 0),
        Some(true)
    );
}
