//! Evaluates the `heuristic` baseline beside `hover` and `random` at paper size, and sweeps its
//! weights (docs/scenario.md §5 publishes them).
//!
//! ```text
//! cargo run --release --example heuristic_tune
//! cargo run --release --example heuristic_tune -- --episodes 20 attract_cap=0.5,1,2 force_min=0.1,0.25
//! ```
//!
//! Without `key=values` arguments it prints the comparison table: reward, coverage, energy and
//! connectivity per policy, layout and seed, then the mean over seeds. With them it evaluates
//! the heuristic for every combination of the listed values (the other weights at their
//! defaults) and prints one line per combination, means over seeds (`min` is the worst seed's
//! connectivity). `--trace` prints every step of the first episode of the first seed (uniform
//! terminals), with the first listed value of each weight. `--episodes N` (default 50) and
//! `--seeds a,b,c` (default 0,1,2) set the evaluation size. Weights: `lookahead`,
//! `attract_gain`, `attract_cap`, `repulse_gain`, `repulse_range`, `spring_gain`,
//! `spring_start`, `spring_scale`, `force_min`, and the 0/1 switches `claim_at_coast` and
//! `idle_brake`.

use sbppo::env::{EnvConfig, EpisodeMetrics, TerminalLayout};
use sbppo::policy::{Heuristic, HeuristicParams, Hover, Policy, Random, evaluate};

fn run(cfg: &EnvConfig, seed: u64, episodes: usize, policy: &mut dyn Policy) -> EpisodeMetrics {
    let all = evaluate(cfg, seed, episodes, policy, |_, _| {}, |_| {}).expect("evaluation");
    EpisodeMetrics::mean(&all)
}

fn layouts() -> [(&'static str, EnvConfig); 2] {
    let uniform = EnvConfig::default();
    let clustered = EnvConfig {
        terminal_layout: TerminalLayout::CLUSTERED,
        ..EnvConfig::default()
    };
    [("uniform", uniform), ("clustered", clustered)]
}

fn set(p: &mut HeuristicParams, key: &str, v: f64) {
    match key {
        "lookahead" => p.lookahead = v,
        "attract_gain" => p.attract_gain = v,
        "attract_cap" => p.attract_cap = v,
        "repulse_gain" => p.repulse_gain = v,
        "repulse_range" => p.repulse_range = v,
        "spring_gain" => p.spring_gain = v,
        "spring_start" => p.spring_start = v,
        "spring_scale" => p.spring_scale = v,
        "force_min" => p.force_min = v,
        "claim_at_coast" => p.claim_at_coast = v != 0.0,
        "idle_brake" => p.idle_brake = v != 0.0,
        _ => panic!("unknown weight `{key}`"),
    }
}

fn line(name: &str, m: &EpisodeMetrics) -> String {
    format!(
        "{name:<10} reward {:>8.1}  coverage {:.4}  energy {:.4}  connectivity {:.4}",
        m.reward, m.coverage, m.energy, m.connectivity
    )
}

fn table(seeds: &[u64], episodes: usize) {
    println!("{} episodes per seed, seeds {seeds:?}", episodes);
    for (layout, cfg) in layouts() {
        let mut sums: [Vec<EpisodeMetrics>; 3] = [vec![], vec![], vec![]];
        for &seed in seeds {
            let h = run(&cfg, seed, episodes, &mut Heuristic::default());
            let o = run(&cfg, seed, episodes, &mut Hover);
            let r = run(&cfg, seed, episodes, &mut Random::new(seed));
            println!("[{layout} seed {seed}]");
            for (k, (name, m)) in [("heuristic", h), ("hover", o), ("random", r)]
                .iter()
                .enumerate()
            {
                println!("  {}", line(name, m));
                sums[k].push(*m);
            }
        }
        let (h, o, r) = (
            EpisodeMetrics::mean(&sums[0]),
            EpisodeMetrics::mean(&sums[1]),
            EpisodeMetrics::mean(&sums[2]),
        );
        println!("[{layout} mean over seeds]");
        println!("  {}", line("heuristic", &h));
        println!("  {}", line("hover", &o));
        println!("  {}", line("random", &r));
        println!(
            "  heuristic / hover coverage {:.2}x, / random {:.2}x",
            h.coverage / o.coverage,
            h.coverage / r.coverage
        );
    }
}

fn sweep(grid: &[(String, Vec<f64>)], seeds: &[u64], episodes: usize) {
    let total: usize = grid.iter().map(|(_, v)| v.len()).product();
    let cfgs = layouts();
    for idx in 0..total {
        let mut p = HeuristicParams::default();
        let mut rest = idx;
        let mut label = String::new();
        for (key, vals) in grid {
            let v = vals[rest % vals.len()];
            rest /= vals.len();
            set(&mut p, key, v);
            label.push_str(&format!("{key}={v} "));
        }
        let mut out = String::new();
        for (layout, cfg) in &cfgs {
            let ms: Vec<EpisodeMetrics> = seeds
                .iter()
                .map(|&s| run(cfg, s, episodes, &mut Heuristic::new(p)))
                .collect();
            let m = EpisodeMetrics::mean(&ms);
            let worst = ms
                .iter()
                .map(|m| m.connectivity)
                .fold(f64::INFINITY, f64::min);
            out.push_str(&format!(
                "| {layout} cov {:.4} conn {:.4} (min {:.3}) rew {:>6.1} en {:.3} ",
                m.coverage, m.connectivity, worst, m.reward, m.energy
            ));
        }
        println!("{label}{out}");
    }
}

/// Per step of the first episode of `seed` (uniform): coverage, mean speed, actions taken.
fn trace_episode(grid: &[(String, Vec<f64>)], seed: u64) {
    let mut p = HeuristicParams::default();
    for (key, vals) in grid {
        set(&mut p, key, vals[0]);
    }
    let cfg = EnvConfig::default();
    let mut h = Heuristic::new(p);
    evaluate(
        &cfg,
        seed,
        1,
        &mut h,
        |_, _| {},
        |v| {
            let n = v.scenario.velocities().len() as f64;
            let speed: f64 = v
                .scenario
                .velocities()
                .iter()
                .map(|u| u[0].hypot(u[1]))
                .sum::<f64>()
                / n;
            println!(
                "t {:>3} coverage {:.3} speed {:.3} connected {} actions {:?}",
                v.scenario.steps(),
                v.info.coverage,
                speed,
                v.info.connected,
                v.actions
            );
        },
    )
    .expect("evaluation");
}

fn main() {
    let mut episodes = 50;
    let mut seeds = vec![0u64, 1, 2];
    let mut grid: Vec<(String, Vec<f64>)> = Vec::new();
    let mut trace = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--episodes" => {
                episodes = args
                    .next()
                    .and_then(|s| s.parse().ok())
                    .expect("--episodes N")
            }
            "--trace" => trace = true,
            "--seeds" => {
                seeds = args
                    .next()
                    .map(|s| s.split(',').map(|x| x.parse().expect("seed")).collect())
                    .expect("--seeds a,b,c")
            }
            kv => {
                let (k, v) = kv.split_once('=').expect("arguments are key=v1,v2,...");
                let vals = v.split(',').map(|x| x.parse().expect("number")).collect();
                grid.push((k.to_string(), vals));
            }
        }
    }
    if trace {
        trace_episode(&grid, seeds[0]);
    } else if grid.is_empty() {
        table(&seeds, episodes);
    } else {
        sweep(&grid, &seeds, episodes);
    }
}
