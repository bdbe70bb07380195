//! Prints the `sbppo::nn::bench::measure` report (run with `--ignored --nocapture`).

#[test]
#[ignore = "timing; run explicitly: cargo test --release --test nn_bench_report -- --ignored --nocapture"]
fn print_nn_bench_report() {
    let r = sbppo::nn::bench::measure(&sbppo::nn::bench::NnBenchConfig::default());
    println!("{r}");
    assert!(r.gflops > 0.0 && r.matmul_gflops > 0.0);
}
