//! The report's figures and the scenes, parsed: legends name what is drawn, `hover` and
//! `heuristic` are reference lines, the bands say what they are, connectivity is plotted,
//! ablations plot their variants, no empty chart is written; scenes have a title, a legend and
//! a scale bar; `render --frames` draws every step; the marl-eval export has marl-eval's layout.

mod common;

use common::svg::{texts, texts_in, well_formed};
use sbppo::env::EnvConfig;
use sbppo::experiment::{Ablation, plan, run_sweep, write_plan};
use sbppo::nn::Arch;
use sbppo::policy::Random;
use sbppo::ppo::{PpoConfig, TrainConfig};
use sbppo::render::{scene_svg, write_frames};
use sbppo::report::{Options, XAxis, write_report};
use sbppo::trace;
use std::path::Path;

fn base() -> TrainConfig {
    TrainConfig {
        env: EnvConfig {
            scenarios: 2,
            episode_length: 10,
            ..EnvConfig::default()
        },
        ppo: PpoConfig {
            iterations: 12,
            epochs: 1,
            minibatches: 2,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    }
}

/// A sweep of `archs` for 2 seeds (with `ablations`) in a fresh `name` directory, reported
/// with the marl-eval export.
fn reported(
    name: &str,
    archs: &[Arch],
    ablations: &[Ablation],
    x_axis: XAxis,
) -> std::path::PathBuf {
    let d = common::tmp_dir("figures", name);
    let runs = plan(&base(), archs, 2, ablations);
    write_plan(&d, &runs).unwrap();
    run_sweep(&d, &runs, 2, 4, &|_, _| true);
    let options = Options {
        episodes: 2,
        x_axis,
        marl_eval: Some(d.join("marl.json")),
    };
    write_report(&d, &options, &mut |_| {}).unwrap();
    d
}

fn read(dir: &Path, file: &str) -> String {
    let svg = std::fs::read_to_string(dir.join("report").join(file))
        .unwrap_or_else(|e| panic!("{file}: {e}"));
    well_formed(&svg);
    svg
}

const METRICS: [&str; 4] = ["reward", "coverage", "energy", "connectivity"];

#[test]
fn figures_name_their_lines_bands_and_reference_lines_and_none_is_empty() {
    let d = reported(
        "archs",
        &[Arch::GcnShared, Arch::MlpShared],
        &[],
        XAxis::Iterations,
    );
    for metric in METRICS {
        for (group, arch) in [
            ("without-aggregator", "mlp-shared"),
            ("with-aggregator", "gcn-shared"),
        ] {
            let svg = read(&d, &format!("{metric}-{group}.svg"));
            let legend = texts_in(&svg, "legend");
            assert_eq!(
                legend,
                [
                    format!("{arch} (2 seeds)"),
                    "hover (evaluation)".into(),
                    "heuristic (evaluation)".into()
                ],
                "{metric}-{group}"
            );
            assert_eq!(svg.matches("class=\"reference\"").count(), 2);
            assert_eq!(svg.matches("class=\"band\"").count(), 1);
            assert!(
                texts(&svg)
                    .iter()
                    .any(|t| t.contains("bands: min-max over seeds"))
            );
            assert!(!svg.contains("no data"));
            assert!(texts(&svg).iter().any(|t| t == "iteration"));
        }
    }
    // One variant: no ablation figures.
    assert!(!d.join("report/ablations-coverage.svg").exists());
    let summary = std::fs::read_to_string(d.join("report/summary.md")).unwrap();
    assert!(
        summary.contains("connectivity-with-aggregator.svg"),
        "{summary}"
    );
    assert!(
        summary.contains("### Robust aggregates (rliable)"),
        "{summary}"
    );
    // Sampled and greedy rows for every architecture, paired against hover and heuristic;
    // no safety layer here (penalty), so no raw rows.
    for row in [
        "| gcn-shared | 2 |",
        "| gcn-shared greedy | 2 |",
        "| mlp-shared greedy | 2 |",
    ] {
        assert!(summary.contains(row), "{row}: {summary}");
    }
    assert!(!summary.contains("gcn-shared raw"), "{summary}");
    assert!(summary.contains("| coverage - heuristic (paired) | more than heuristic? |"));
    assert!(summary.contains("| P(coverage > heuristic) |"));
    let heuristic_row = summary
        .lines()
        .find(|l| l.starts_with("| heuristic | 2 |") && l.matches('|').count() == 13)
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(heuristic_row.ends_with("| - | - |"), "{heuristic_row}");
    // Greedy and raw rows are not training curves: marl-eval holds the trained algorithms.
    let marl = std::fs::read_to_string(d.join("marl.json")).unwrap();
    assert!(!marl.contains("greedy"), "{marl}");
}

#[test]
fn a_masked_sweep_reports_the_raw_network_and_the_heuristic_held_to_the_mask() {
    let d = common::tmp_dir("figures", "masked");
    let mut cfg = base();
    cfg.env.action_mask = sbppo::env::ActionMask::On;
    cfg.env.connectivity = sbppo::env::Connectivity::SHIELD;
    let runs = plan(&cfg, &[Arch::GcnShared], 2, &[]);
    write_plan(&d, &runs).unwrap();
    run_sweep(&d, &runs, 2, 4, &|_, _| true);
    let options = Options {
        episodes: 2,
        x_axis: XAxis::Iterations,
        marl_eval: Some(d.join("marl.json")),
    };
    write_report(&d, &options, &mut |_| {}).unwrap();
    let summary = std::fs::read_to_string(d.join("report/summary.md")).unwrap();
    let row = |name: &str| -> Vec<String> {
        let line = summary
            .lines()
            .find(|l| l.starts_with(&format!("| {name} | 2 |")) && l.matches('|').count() == 13)
            .unwrap_or_else(|| panic!("no evaluation row {name}: {summary}"));
        line.split('|').map(|c| c.trim().to_string()).collect()
    };
    // Cells: 1 name, 2 seeds, 3 reward, 4 coverage, 5 energy, 6 connectivity, 7 undone,
    // 8 mask hit, then the paired columns.
    for name in ["gcn-shared", "gcn-shared greedy", "heuristic masked"] {
        let r = row(name);
        assert_eq!(r[6], "1.000 ± 0.000", "{name}: {r:?}");
        assert_eq!(
            r[7], "0.000 ± 0.000",
            "{name}: nothing to undo under the mask: {r:?}"
        );
        assert_ne!(
            r[8], "-",
            "{name}: a masked policy has a mask-hit rate: {r:?}"
        );
    }
    // The raw network and the plain heuristic act without the mask.
    assert_eq!(row("gcn-shared raw")[8], "-");
    assert_eq!(row("heuristic")[8], "-");
    let paired = summary
        .lines()
        .find(|l| l.starts_with("Coverage against the heuristic held to the same mask"))
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(
        paired.contains("gcn-shared ") && paired.contains("gcn-shared greedy "),
        "{paired}"
    );
    assert!(!paired.contains("raw"), "{paired}");
    // The masked heuristic is not a training curve: not in marl-eval.
    let marl = std::fs::read_to_string(d.join("marl.json")).unwrap();
    assert!(!marl.contains("masked"), "{marl}");
}

#[test]
fn ablations_plot_their_variants_and_absent_architectures_draw_nothing() {
    let d = reported(
        "ablations",
        &[Arch::GcnShared],
        &[Ablation::Routing],
        XAxis::Episodes,
    );
    for metric in METRICS {
        // No architecture without the aggregator ran: no figure, not an empty one.
        assert!(
            !d.join(format!("report/{metric}-without-aggregator.svg"))
                .exists()
        );
        let svg = read(&d, &format!("ablations-{metric}.svg"));
        let legend = texts_in(&svg, "legend");
        assert_eq!(
            legend,
            [
                "base (2 seeds)",
                "routing-both (2 seeds)",
                "routing-actor (2 seeds)",
                "hover (base)",
                "heuristic (base)"
            ],
            "{metric}"
        );
        assert_eq!(svg.matches("<path class=\"line\"").count(), 3);
        // Episodes on the x axis: 2 per iteration, 12 iterations (ticks up to 25).
        let t = texts(&svg);
        assert!(t.iter().any(|t| t == "episode (2 per iteration)"), "{t:?}");
        assert!(t.iter().any(|t| t == "25"), "{t:?}");
    }
    // The marl-eval layout: environment -> task -> algorithm -> run -> steps, then the
    // absolute metrics last; the same runs for every algorithm of a task.
    let text = std::fs::read_to_string(d.join("marl.json")).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    // marl-eval takes a run's last member as its absolute metrics: every run object ends so.
    let runs = text.matches("\"absolute_metrics\": {").count();
    // `sbppo`: gcn-shared and 3 baselines; `sbppo-ablations`: 3 tasks of those; 2 seeds each.
    assert_eq!(runs, (4 + 3 * 4) * 2, "{runs}");
    for run in text.split("\"seed_").skip(1) {
        let step = run.find("\"step_0\"").unwrap();
        assert!(step < run.find("\"absolute_metrics\"").unwrap());
    }
    let envs = json.as_object().unwrap();
    assert_eq!(
        envs.keys().collect::<Vec<_>>(),
        ["sbppo", "sbppo-ablations"]
    );
    let tasks = envs["sbppo-ablations"].as_object().unwrap();
    assert_eq!(tasks.len(), 3);
    for (task, algorithms) in tasks {
        let algorithms = algorithms.as_object().unwrap();
        let names: Vec<&String> = algorithms.keys().collect();
        assert_eq!(
            names,
            ["gcn-shared", "heuristic", "hover", "random"],
            "{task}"
        );
        for runs in algorithms.values() {
            let runs = runs.as_object().unwrap();
            assert_eq!(runs.keys().collect::<Vec<_>>(), ["seed_0", "seed_1"]);
            for run in runs.values() {
                assert_eq!(run.as_object().unwrap().len(), 2, "{task}");
                assert_eq!(run["step_0"]["step_count"], 10 * 2 * 10);
                assert_eq!(
                    run["absolute_metrics"]["coverage"]
                        .as_array()
                        .unwrap()
                        .len(),
                    2
                );
                assert_eq!(run["step_0"]["episode_return"].as_array().unwrap().len(), 1);
            }
        }
    }
}

#[test]
fn scenes_have_a_title_a_legend_and_a_scale_bar_and_frames_cover_the_episode() {
    let cfg = EnvConfig {
        episode_length: 12,
        ..EnvConfig::default()
    };
    let t = trace::record_episode(&cfg, 5, 3, &mut Random::new(5), "random").unwrap();
    let svg = scene_svg(&t, Some(7)).unwrap();
    well_formed(&svg);
    assert!(texts(&svg).contains(&"random | seed 5 | episode 3 | step 7 of 12".to_string()));
    let legend = texts_in(&svg, "scene-legend");
    assert_eq!(
        legend,
        [
            "covered terminal",
            "uncovered terminal",
            "UAV (its id beside it)",
            "coverage disc (radius 15)",
            "link (distance &lt;= 30)",
            "path so far"
        ]
    );
    assert_eq!(texts_in(&svg, "scale-bar"), ["50 units"]);
    let dir = common::tmp_dir("figures", "frames");
    assert_eq!(write_frames(&t, &dir).unwrap(), 13);
    for s in [0, 7, 12] {
        let frame = std::fs::read_to_string(dir.join(format!("frame-{s:03}.svg"))).unwrap();
        assert_eq!(frame, scene_svg(&t, Some(s)).unwrap());
    }
    assert!(!dir.join("frame-013.svg").exists());
}
