//! Prints the `sbppo::bench::nn::measure` report (run with `--ignored --nocapture`).

#[test]
#[ignore = "timing; run explicitly: cargo test --release --test nn_bench_report -- --ignored --nocapture"]
fn print_nn_bench_report() {
    let r = sbppo::bench::nn::measure(&sbppo::bench::nn::NnBenchConfig::default());
    println!("{r}");
    assert!(r.gflops > 0.0 && r.matmul_gflops > 0.0);
}
