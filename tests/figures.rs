//! The report's figures and the scenes, parsed: titles name the experiment and its regime,
//! legends name what is drawn and that the bands are 95% confidence intervals, `hover` and
//! `heuristic` (the masked heuristic for a masked sweep) are reference lines off the frame's
//! edges and outside the legend, the two figures of a pair share their y axis, warm-start
//! phases are marked, a figure of one value everywhere is not written (under the shield the
//! share of undone moves stands for connectivity), ablations plot their variants, no empty
//! chart is written; scenes have a title naming the training and the rollout seed, a legend
//! and a scale bar, readable ids of stacked UAVs and coloured components of a split swarm;
//! `render --frames` draws every step; the marl-eval export has marl-eval's layout.

mod common;

use common::svg::{attr, tags, text_of, texts, texts_in, well_formed};
use sbppo::env::EnvConfig;
use sbppo::experiment::{Ablation, plan, run_sweep, write_plan};
use sbppo::nn::Arch;
use sbppo::policy::{HeuristicParams, Random};
use sbppo::ppo::{PpoConfig, TrainConfig, WarmStart};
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

/// The legend entry of the bands.
const BAND: &str = "shaded: 95% CI of the mean (t, over seeds)";

/// What every report figure shows: its title names the experiment (`dir`'s name) and
/// `regime`; the legend says what its bands are; its lines hold more than one value;
/// reference lines lie inside the plot, off its top and bottom edges, and outside the legend.
fn check_figure(svg: &str, dir: &Path, regime: &str) {
    let experiment = dir.file_name().unwrap().to_str().unwrap();
    let title = text_of(svg, "title").unwrap();
    assert!(
        title.starts_with(&format!("{experiment} (")) && title.contains(regime),
        "{title}"
    );
    let legend = texts_in(svg, "legend");
    if svg.contains("class=\"band\"") {
        assert!(legend.iter().any(|t| t == BAND), "{title}: {legend:?}");
    }
    let mut ys: Vec<String> = Vec::new();
    for line in tags(svg, "path", "line") {
        let d = line
            .split("d=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        ys.extend(d.split_whitespace().skip(1).step_by(2).map(String::from));
    }
    ys.sort();
    ys.dedup();
    assert!(ys.len() > 1, "{title}: its lines hold one value: {ys:?}");
    let axes = tags(svg, "rect", "axes")[0];
    let (top, bottom) = (attr(axes, "y"), attr(axes, "y") + attr(axes, "height"));
    let boxed = tags(svg, "rect", "legend-box")[0];
    let (ly, lh) = (attr(boxed, "y"), attr(boxed, "height"));
    for r in tags(svg, "line", "reference") {
        let y = attr(r, "y1");
        assert!(
            y > top + 2.0 && y < bottom - 2.0,
            "{title}: a reference line at {y} on or beyond the frame [{top}, {bottom}]"
        );
        assert!(
            !(ly..=ly + lh).contains(&y),
            "{title}: a reference line under the legend"
        );
    }
}

/// The y axis of a chart: its tick labels with their positions.
fn y_axis(svg: &str) -> Vec<&str> {
    svg.lines()
        .filter(|l| l.contains("text-anchor=\"end\""))
        .collect()
}

/// Checks every figure of `dir`'s report ([`check_figure`]) and that each pair without and
/// with the aggregator shares its y axis; returns the figures' names.
fn check_report(dir: &Path, regime: &str) -> Vec<String> {
    let mut names = Vec::new();
    for e in std::fs::read_dir(dir.join("report")).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".svg") && !name.starts_with("scene-") {
            check_figure(&read(dir, &name), dir, regime);
            names.push(name);
        }
    }
    for name in &names {
        if let Some(stem) = name.strip_suffix("-without-aggregator.svg") {
            let with = format!("{stem}-with-aggregator.svg");
            if names.contains(&with) {
                let (a, b) = (read(dir, name), read(dir, &with));
                assert_eq!(y_axis(&a), y_axis(&b), "{stem}: the pair's y axes differ");
                assert!(!y_axis(&a).is_empty());
            }
        }
    }
    names.sort();
    names
}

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
            // Both baselines keep the swarm connected: one line for both.
            let references: Vec<String> = if metric == "connectivity" {
                vec!["hover (evaluation) = heuristic (evaluation)".into()]
            } else {
                vec!["hover (evaluation)".into(), "heuristic (evaluation)".into()]
            };
            let mut want = vec![format!("{arch} (2 seeds)"), BAND.into()];
            want.extend(references.iter().cloned());
            assert_eq!(legend, want, "{metric}-{group}");
            assert_eq!(svg.matches("class=\"reference\"").count(), references.len());
            assert_eq!(svg.matches("class=\"band\"").count(), 1);
            assert!(
                texts(&svg)
                    .iter()
                    .any(|t| t.contains("shaded: its 95% t interval over seeds"))
            );
            let energy = texts(&svg).iter().any(|t| t.ends_with("lower is better)"));
            assert_eq!(energy, metric == "energy", "{metric}");
            assert!(!svg.contains("no data"));
            assert!(texts(&svg).iter().any(|t| t == "iteration"));
        }
    }
    assert_eq!(
        check_report(&d, "penalty(5), paper + formula reward").len(),
        8
    );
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
    // Figures: drawn against the heuristic held to the mask. Connectivity is 1 under the
    // shield, and the mask leaves the shield nothing to undo: neither is drawn.
    let names = check_report(&d, "shield(0), paper + formula reward, action mask");
    assert_eq!(
        names,
        [
            "coverage-with-aggregator.svg",
            "energy-with-aggregator.svg",
            "reward-with-aggregator.svg"
        ]
    );
    let legend = texts_in(&read(&d, "coverage-with-aggregator.svg"), "legend");
    assert_eq!(
        legend[2..],
        ["hover (evaluation)", "heuristic masked (evaluation)"]
    );
    assert!(
        summary.contains("- undone-with-aggregator.svg: not drawn, its lines hold one value"),
        "{summary}"
    );
}

#[test]
fn ablations_of_other_settings_say_so_in_their_scenarios_and_figures() {
    let d = reported(
        "settings",
        &[Arch::GcnShared],
        &[Ablation::ActionMask, Ablation::WarmStart, Ablation::Cost],
        XAxis::Iterations,
    );
    let summary = std::fs::read_to_string(d.join("report/summary.md")).unwrap();
    let mut scenarios: Vec<&str> = summary
        .lines()
        .filter(|l| l.starts_with("Scenario: "))
        .collect();
    assert_eq!(scenarios.len(), 5, "{summary}");
    for (variant, says) in [
        ("action-mask", "; action mask on"),
        (
            "warm-start-heuristic",
            "; warm start from the heuristic (20 cloning",
        ),
        ("cost-pid", "; connectivity cost pid(budget 0.005"),
    ] {
        let at = summary.find(&format!("## Variant `{variant}`")).unwrap();
        let line = summary[at..].lines().nth(2).unwrap();
        assert!(line.contains(says), "{variant}: {line}");
    }
    scenarios.sort();
    scenarios.dedup();
    assert_eq!(
        scenarios.len(),
        5,
        "settings that differ give lines that differ"
    );
    check_report(&d, "penalty(5), paper + formula reward");
    // The masked variant's own heuristic beside the base's baselines.
    let legend = texts_in(&read(&d, "ablations-coverage.svg"), "legend");
    assert_eq!(
        legend[legend.len() - 3..],
        [
            "hover (base)",
            "heuristic (base)",
            "heuristic masked (action-mask)"
        ],
        "{legend:?}"
    );
}

#[test]
fn warm_start_phases_are_marked_on_the_curves() {
    let d = common::tmp_dir("figures", "warm");
    let mut cfg = base();
    cfg.warm_start = WarmStart::Heuristic {
        bc_iterations: 2,
        bc_epochs: 1,
        dagger_iterations: 0,
        critic_warmup_iterations: 3,
        ce_weight: 1.0,
        ce_fade_iterations: 2,
        teacher: HeuristicParams::DEFAULT,
    };
    let runs = plan(&cfg, &[Arch::GcnShared], 2, &[]);
    write_plan(&d, &runs).unwrap();
    run_sweep(&d, &runs, 2, 4, &|_, _| true);
    let options = Options {
        episodes: 2,
        ..Options::default()
    };
    write_report(&d, &options, &mut |_| {}).unwrap();
    check_report(
        &d,
        "penalty(5), paper + formula reward, heuristic warm start",
    );
    for metric in ["reward", "coverage"] {
        let svg = read(&d, &format!("{metric}-with-aggregator.svg"));
        // The DAgger phase has no iterations: cloning hands over to the critic's warm-up.
        let markers: Vec<f64> = tags(&svg, "line", "marker")
            .iter()
            .map(|m| attr(m, "x1"))
            .collect();
        assert_eq!(markers.len(), 2, "{metric}");
        assert!(markers[0] < markers[1]);
        let labels: Vec<String> = texts(&svg)
            .into_iter()
            .filter(|t| t.contains('→'))
            .collect();
        assert_eq!(labels, ["clone → critic warm-up", "→ PPO"], "{metric}");
    }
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
        let mut want = vec![
            "base (2 seeds)",
            "routing-both (2 seeds)",
            "routing-actor (2 seeds)",
            BAND,
        ];
        if metric == "connectivity" {
            want.push("hover (base) = heuristic (base)");
        } else {
            want.extend(["hover (base)", "heuristic (base)"]);
        }
        assert_eq!(legend, want, "{metric}");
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
    assert!(
        texts(&svg).contains(&"random | rollout seed 5 | episode 3 | step 7 of 12".to_string())
    );
    let legend = texts_in(&svg, "scene-legend");
    assert_eq!(
        legend,
        [
            "covered terminal",
            "uncovered terminal",
            "UAV (id beside; badge: stacked)",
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

#[test]
fn stacked_uavs_keep_their_ids_readable_and_a_split_swarm_shows_its_components() {
    let cfg = EnvConfig {
        episode_length: 3,
        ..EnvConfig::default()
    };
    let mut t = trace::record_episode(&cfg, 5, 0, &mut Random::new(5), "random").unwrap();
    // UAVs 0, 1 and 2 on one spot, 3 and 4 beside each other far from them, the rest in a
    // row: three components.
    let n = cfg.n_uavs;
    t.initial_positions = (0..n)
        .map(|i| match i {
            0..=2 => [20.0, 20.0],
            3 => [180.0, 180.0],
            4 => [180.5, 180.0],
            _ => [60.0 + 20.0 * (i - 5) as f64, 100.0],
        })
        .collect();
    let svg = scene_svg(&t, Some(0)).unwrap();
    well_formed(&svg);
    let ids: Vec<String> = svg
        .split("<text class=\"uav-id\"")
        .skip(1)
        .map(|s| s[s.find('>').unwrap() + 1..s.find("</text>").unwrap()].to_string())
        .collect();
    assert_eq!(ids[..2], ["0,1,2", "3,4"], "{ids:?}");
    assert_eq!(ids.len(), n - 3);
    let badges: Vec<Vec<String>> = svg
        .split("<g class=\"stack-badge\"")
        .skip(1)
        .map(texts)
        .collect();
    assert_eq!(badges.len(), 2);
    assert_eq!((badges[0][0].as_str(), badges[1][0].as_str()), ("3", "2"));
    // Every UAV ringed in its component's colour: three colours.
    let rings = tags(&svg, "circle", "component");
    assert_eq!(rings.len(), n);
    let mut colours: Vec<&str> = rings
        .iter()
        .map(|r| {
            r.split("stroke=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
        })
        .collect();
    colours.sort();
    colours.dedup();
    assert_eq!(colours.len(), 3);
    let caption = text_of(&svg, "caption").unwrap();
    assert!(
        caption.contains("not connected: 3 components, ringed by colour"),
        "{caption}"
    );
    assert_eq!(
        texts_in(&svg, "scene-legend").last().unwrap(),
        "ring: its connected component"
    );
    // A connected swarm has no rings.
    let connected = scene_svg(&t, Some(3)).unwrap();
    if text_of(&connected, "caption")
        .unwrap()
        .contains("| connected |")
    {
        assert!(tags(&connected, "circle", "component").is_empty());
    }
}
