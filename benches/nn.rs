//! Criterion benchmarks of the network passes (f32, one thread):
//! - `gcn-shared fwd+bwd 1250`: forward plus backward of `gcn-shared` on a PPO minibatch of
//!   125 steps x 10 agents (obs 95), the passes `sbppo::bench::nn::measure` times, with the critic-only backward of the paper's routing;
//! - `gcn-shared fwd 10`: the forward-only rollout batch (one scenario's 10 agents);
//! - `matmul 1024^3`: faer's reference product.
//!
//! Run: `cargo bench --bench nn`.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use sbppo::bench::nn::bench_data;
use sbppo::nn::{SharedReach, Workspace};

fn nn(c: &mut Criterion) {
    let data = bench_data(sbppo::nn::Arch::GcnShared, 125, 10, 95);
    let mut ws = Workspace::new();
    let mut ga = data.model.zero_grads::<f32>();
    let mut gc = data.model.zero_grads::<f32>();
    let mut g = c.benchmark_group("nn");
    g.throughput(Throughput::Elements(1250));
    g.bench_function("gcn-shared fwd+bwd 1250", |b| {
        b.iter(|| {
            data.forward(&mut ws);
            data.backward(&mut ws, SharedReach::CRITIC, &mut ga, &mut gc);
            black_box(&ga);
        })
    });
    let mut rws = Workspace::new();
    g.throughput(Throughput::Elements(10));
    g.bench_function("gcn-shared fwd 10", |b| {
        b.iter(|| {
            data.forward_steps(&mut rws, 1);
            black_box(&rws);
        })
    });
    g.finish();

    let s = 1024;
    let a = Mat::<f32>::from_fn(s, s, |i, j| ((i * 7 + j * 3) % 17) as f32 / 17.0 - 0.5);
    let bm = Mat::<f32>::from_fn(s, s, |i, j| ((i * 5 + j * 11) % 13) as f32 / 13.0 - 0.5);
    let mut out = Mat::<f32>::zeros(s, s);
    let mut g = c.benchmark_group("faer");
    g.sample_size(20);
    g.bench_function("matmul 1024^3 f32 seq", |b| {
        b.iter(|| {
            matmul(
                out.as_mut(),
                Accum::Replace,
                a.as_ref(),
                bm.as_ref(),
                1.0,
                Par::Seq,
            );
            black_box(&out);
        })
    });
    g.finish();
}

criterion_group!(benches, nn);
criterion_main!(benches);
