//! The control for the residual policy's result (docs/results.md, "Residual policy under
//! repair"): the *untrained* residual policy (iteration 0: the heuristic softened into its prior,
//! sampled) against the heuristic on the held-out maps `report` uses, paired by seed.
//!
//! `cargo run --release --example residual_start [SEEDS] [EPISODES]` (defaults 5 and 20): per
//! training seed s, episodes on the maps of seed 1,000,000 + s, actions sampled with the same
//! stream `report` gives the trained policy; prints per seed and the mean ± 95% t interval.

use sbppo::env::{Connectivity, EnvConfig, GroupReward, IndividualReward};
use sbppo::policy::{Heuristic, evaluate};
use sbppo::ppo::{Learned, TrainConfig, WarmStart};
use sbppo::report::EVAL_SEED;

fn main() -> sbppo::Result<()> {
    let mut args = std::env::args().skip(1).map(|a| a.parse::<u64>());
    let seeds = args.next().transpose().ok().flatten().unwrap_or(5);
    let episodes = args.next().transpose().ok().flatten().unwrap_or(20) as usize;
    let mut diffs = Vec::new();
    for s in 0..seeds {
        let cfg = TrainConfig {
            seed: s,
            env: EnvConfig {
                connectivity: Connectivity::REPAIR,
                individual_reward: IndividualReward::Exclusive,
                group_reward: GroupReward::ComponentAverage,
                ..EnvConfig::default()
            },
            warm_start: WarmStart::RESIDUAL,
            ..TrainConfig::default()
        };
        let coverage = |p: &mut dyn sbppo::policy::Policy| -> sbppo::Result<f64> {
            let m = evaluate(&cfg.env, EVAL_SEED + s, episodes, p, |_, _| {}, |_| {})?;
            Ok(m.iter().map(|e| e.coverage).sum::<f64>() / m.len() as f64)
        };
        let start = coverage(&mut Learned::initial(&cfg, EVAL_SEED + s)?)?;
        let heuristic = coverage(&mut Heuristic::default())?;
        println!(
            "seed {s}: untrained residual {start:.4}, heuristic {heuristic:.4}, difference {:+.4}",
            start - heuristic
        );
        diffs.push(start - heuristic);
    }
    let k = diffs.len() as f64;
    let mean = diffs.iter().sum::<f64>() / k;
    let sd = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (k - 1.0).max(1.0)).sqrt();
    // t quantiles for 1-9 degrees of freedom; normal beyond.
    let t = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262,
    ]
    .get(diffs.len().saturating_sub(2))
    .copied()
    .unwrap_or(1.96);
    println!(
        "untrained residual - heuristic (paired): {mean:+.4} ± {:.4}",
        t * sd / k.sqrt()
    );
    Ok(())
}
