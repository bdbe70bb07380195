//! What each action mask leaves of the `heuristic` (docs/scenario.md §1.5): the heuristic
//! unmasked and held to mask v1 and to mask v2 (`policy::Masked`: each masked action becomes
//! the nearest allowed one), on the held-out maps `report` evaluates (seeds 1,000,000 + s),
//! with the exclusive individual and component-average group rewards.
//!
//! ```text
//! cargo run --release --example mask_compare
//! cargo run --release --example mask_compare -- --episodes 20 --seeds 0,1,2,3,4
//! ```
//!
//! One line per policy: coverage, connectivity rate and the share of decisions the mask changed
//! (means over the seeds; the worst seed's connectivity beside the mean).

use sbppo::env::{ActionMask, EnvConfig, EpisodeMetrics, GroupReward, IndividualReward};
use sbppo::policy::{Heuristic, Masked, evaluate};
use sbppo::report::EVAL_SEED;

fn main() {
    let mut episodes = 20;
    let mut seeds: Vec<u64> = (0..5).collect();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let value = args.next().expect("a value after the option");
        match a.as_str() {
            "--episodes" => episodes = value.parse().expect("--episodes N"),
            "--seeds" => {
                seeds = value
                    .split(',')
                    .map(|s| s.trim().parse().expect("--seeds a,b,c"))
                    .collect()
            }
            _ => panic!("unknown option `{a}`"),
        }
    }
    let base = EnvConfig {
        individual_reward: IndividualReward::Exclusive,
        group_reward: GroupReward::ComponentAverage,
        ..EnvConfig::default()
    };
    for mask in ActionMask::ALL {
        let cfg = EnvConfig {
            action_mask: mask,
            ..base.clone()
        };
        let (mut coverage, mut connectivity, mut worst, mut hit) = (0.0, 0.0, 1.0f64, 0.0);
        for &s in &seeds {
            let mut p = Masked::new(Heuristic::default());
            let all = evaluate(&cfg, EVAL_SEED + s, episodes, &mut p, |_, _| {}, |_| {})
                .expect("evaluation");
            let m = EpisodeMetrics::mean(&all);
            coverage += m.coverage;
            connectivity += m.connectivity;
            worst = worst.min(m.connectivity);
            hit += p.mask_hit().unwrap_or(0.0);
        }
        let k = seeds.len() as f64;
        println!(
            "heuristic mask {:<3}  coverage {:.4}  connectivity {:.4} (worst seed {:.4})  \
             changed by the mask {:.4}",
            mask.name(),
            coverage / k,
            connectivity / k,
            worst,
            hit / k
        );
    }
}
