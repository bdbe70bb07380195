//! SVG output: the scene of a trace (well-formed, one mark per terminal and UAV, paths, range
//! errors) and the line charts (no panics on empty or non-finite data), plus the moving average.

use sbppo::Error;
use sbppo::env::{Connectivity, EnvConfig};
use sbppo::policy::Random;
use sbppo::render::{
    self, Chart, Marker, Reference, Series, grid_svg, moving_average, nice_ticks, scene_svg,
};
use sbppo::trace::{self, Trace};
use std::path::Path;

mod common;
use common::svg::{attr, tags, texts_in, well_formed};

fn random_trace(cfg: &EnvConfig) -> Trace {
    trace::record_episode(cfg, 21, 0, &mut Random::new(21), "random <&> \"x\"").unwrap()
}

#[test]
fn scene_has_one_mark_per_terminal_and_uav() {
    let cfg = EnvConfig::default();
    let t = random_trace(&cfg);
    for step in [Some(0), Some(1), Some(50), None] {
        let svg = scene_svg(&t, step).unwrap();
        well_formed(&svg);
        assert_eq!(svg.matches("class=\"terminal ").count(), 120);
        assert_eq!(svg.matches("class=\"disc\"").count(), 10);
        assert_eq!(svg.matches("class=\"uav\"").count(), 10);
        // One id label per stack of UAVs: every id once.
        let mut ids: Vec<usize> = svg
            .split("<text class=\"uav-id\"")
            .skip(1)
            .flat_map(|l| {
                let label = &l[l.find('>').unwrap() + 1..l.find("</text>").unwrap()];
                label
                    .split(',')
                    .map(|i| i.parse::<usize>().unwrap())
                    .collect::<Vec<_>>()
            })
            .collect();
        ids.sort();
        assert_eq!(ids, (0..10).collect::<Vec<_>>());
        assert_eq!(svg.matches("<polyline class=\"path\"").count(), 10);
        assert_eq!(svg.matches("<rect class=\"map\"").count(), 1);
        assert!(svg.contains("class=\"caption\""));
        let s = step.unwrap_or(100);
        assert!(
            svg.contains(&format!("| episode 0 | step {s} of 100</text>")),
            "title of step {s}"
        );
        assert!(svg.contains("class=\"caption\""));
        if s > 0 {
            // Filled terminals are the recorded covered count; paths have s + 1 points.
            let st = &t.steps[s - 1];
            assert_eq!(
                svg.matches("class=\"terminal covered\"").count(),
                st.covered
            );
            let path = svg.split("<polyline class=\"path\"").nth(1).unwrap();
            let points = path
                .split("points=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap();
            assert_eq!(points.split(' ').count(), s + 1);
            assert!(svg.contains(if st.connected {
                ") | connected |"
            } else {
                ") | not connected: "
            }));
        }
        // Links: one per pair of UAVs within comm range.
        let pos = t.positions_at(s).unwrap();
        let mut links = 0;
        for i in 0..pos.len() {
            for j in i + 1..pos.len() {
                let (dx, dy) = (pos[j][0] - pos[i][0], pos[j][1] - pos[i][1]);
                links += usize::from(dx * dx + dy * dy <= 900.0);
            }
        }
        assert_eq!(svg.matches("class=\"link\"").count(), links);
    }
    // The policy name is escaped in the title.
    let svg = scene_svg(&t, None).unwrap();
    assert!(svg.contains("policy random &lt;&amp;&gt; &quot;x&quot;"));
}

#[test]
fn scene_y_axis_points_up() {
    let t = random_trace(&EnvConfig::default());
    let svg = scene_svg(&t, Some(0)).unwrap();
    // The UAV with the largest y is drawn with the smallest cy.
    let pos = t.positions_at(0).unwrap();
    let top = (0..pos.len())
        .max_by(|&a, &b| pos[a][1].total_cmp(&pos[b][1]))
        .unwrap();
    let cys: Vec<f64> = svg
        .lines()
        .filter(|l| l.starts_with("<circle class=\"uav\""))
        .map(|l| {
            l.split("cy=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
                .parse()
                .unwrap()
        })
        .collect();
    let min = (0..cys.len())
        .min_by(|&a, &b| cys[a].total_cmp(&cys[b]))
        .unwrap();
    assert_eq!(min, top);
}

#[test]
fn scene_step_out_of_range_is_a_usage_error() {
    let cfg = EnvConfig {
        episode_length: 20,
        ..EnvConfig::default()
    };
    let t = random_trace(&cfg);
    let e = scene_svg(&t, Some(21)).unwrap_err();
    assert!(matches!(e, Error::Usage(_)), "{e:?}");
    let s = e.to_string();
    assert!(
        s.contains("step 21") && s.contains("0..=20") && !s.contains('\n'),
        "{s}"
    );
    assert!(scene_svg(&t, Some(20)).is_ok());
    assert!(scene_svg(&t, Some(usize::MAX)).is_err());
}

#[test]
fn shield_scene_and_fixture_scene_render() {
    let cfg = EnvConfig {
        connectivity: Connectivity::Shield { undo_penalty: 0.0 },
        ..EnvConfig::default()
    };
    let svg = scene_svg(&random_trace(&cfg), None).unwrap();
    well_formed(&svg);
    assert!(svg.contains("moves undone"));
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_trace.csv");
    let t = Trace::read_csv(&golden).unwrap();
    let svg = scene_svg(&t, Some(42)).unwrap();
    well_formed(&svg);
    let path = std::env::temp_dir().join(format!("sbppo-render-{}.svg", std::process::id()));
    render::write_svg(&path, &svg).unwrap();
    assert_eq!(std::fs::read_to_string(&path).unwrap(), svg);
    let _ = std::fs::remove_file(&path);
    assert!(matches!(
        render::write_svg(Path::new("/nonexistent/dir/x.svg"), &svg),
        Err(Error::Io(_))
    ));
}

#[test]
fn charts_survive_empty_and_non_finite_data() {
    let nan = f64::NAN;
    let cases = vec![
        Chart::default(),
        Chart::new("empty series", "x", "y"),
        Chart {
            series: vec![
                Series::new("", vec![], vec![]),
                Series::new("nan", vec![nan], vec![nan]),
            ],
            ..Chart::new("t", "x", "y")
        },
        Chart {
            series: vec![
                Series::new(
                    "gap",
                    vec![0.0, 1.0, 2.0, 3.0, 4.0],
                    vec![1.0, 2.0, nan, 3.0, 4.0],
                ),
                Series::new("single", vec![2.0], vec![2.5]),
                Series::new("mismatched", vec![0.0, 1.0, 2.0], vec![5.0]),
                Series::new(
                    "inf",
                    vec![0.0, f64::INFINITY, 2.0],
                    vec![f64::NEG_INFINITY, 1.0, 1.0],
                ),
                Series::new("huge", vec![0.0, 1.0], vec![1e308, -1e308]),
                Series::new("band", vec![0.0, 1.0, 2.0], vec![1.0, 1.0, 1.0])
                    .with_band(vec![0.5, 0.6, nan, 0.5], vec![1.5, 1.5]),
            ],
            ..Chart::new("mixed <&>", "iteration", "value")
        },
        Chart {
            series: vec![Series::new("constant", vec![3.0; 4], vec![7.0; 4])],
            ..Chart::new("constant", "x", "y")
        },
        Chart {
            series: vec![Series::new("tiny", vec![0.0, 1e-12], vec![1e-12, 2e-12])],
            ..Chart::new("tiny", "x", "y")
        },
        Chart {
            series: vec![Series::new(
                "subnormal",
                vec![0.0, 1e-320],
                vec![5e-324, 0.0],
            )],
            ..Chart::new("subnormal", "x", "y")
        },
    ];
    for c in &cases {
        let svg = c.to_svg();
        well_formed(&svg);
    }
    assert!(cases[0].to_svg().contains("no data"));
    assert!(cases[2].to_svg().contains("no data"));
    let mixed = cases[3].to_svg();
    assert!(mixed.contains("mixed &lt;&amp;&gt;"));
    // The NaN splits the line in two pieces.
    let gap = mixed
        .lines()
        .find(|l| l.starts_with("<path class=\"line\""))
        .unwrap();
    assert_eq!(gap.matches('M').count(), 2);
    assert!(
        mixed.contains("class=\"point\""),
        "a single point is drawn as a dot"
    );
    assert!(mixed.contains("class=\"band\""));
    // Six legend entries.
    assert_eq!(texts_in(&mixed, "legend").len(), 6);
}

#[test]
fn charts_have_distinct_colours_round_ticks_and_a_legend() {
    let x: Vec<f64> = (0..200).map(f64::from).collect();
    let series: Vec<Series> = (0..3)
        .map(|k| {
            let y: Vec<f64> = x
                .iter()
                .map(|&v| (v * 0.05 + k as f64).sin() * 40.0 + 300.0)
                .collect();
            let (lo, hi) = (
                y.iter().map(|v| v - 5.0).collect(),
                y.iter().map(|v| v + 5.0).collect(),
            );
            Series::new(format!("seed {k}"), x.clone(), y).with_band(lo, hi)
        })
        .collect();
    let c = Chart {
        series,
        ..Chart::new("episode reward", "iteration", "reward")
    };
    let svg = c.to_svg();
    well_formed(&svg);
    let colours: Vec<&str> = svg
        .lines()
        .filter(|l| l.starts_with("<path class=\"line\""))
        .map(|l| {
            l.split("stroke=\"")
                .nth(1)
                .unwrap()
                .split('"')
                .next()
                .unwrap()
        })
        .collect();
    assert_eq!(colours.len(), 3);
    assert!(colours[0] != colours[1] && colours[1] != colours[2] && colours[0] != colours[2]);
    for name in [
        "seed 0",
        "seed 1",
        "seed 2",
        "episode reward",
        "iteration",
        ">reward<",
    ] {
        assert!(svg.contains(name), "{name}");
    }
    // x ticks 0, 50, ..., 200 (the data ends at 199).
    for t in ["0", "50", "100", "150", "200"] {
        assert!(
            svg.contains(&format!("text-anchor=\"middle\">{t}</text>")),
            "x tick {t}"
        );
    }
}

#[test]
fn nice_ticks_are_round_numbers() {
    assert_eq!(
        nice_ticks(0.0, 97.0, 6),
        vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]
    );
    let t = nice_ticks(0.013, 0.187, 6);
    let want = [0.0, 0.05, 0.1, 0.15, 0.2];
    assert_eq!(t.len(), want.len());
    for (a, b) in t.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{t:?}");
    }
    let t = nice_ticks(-3.0, 3.0, 7);
    assert_eq!(t, vec![-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0]);
    let t = nice_ticks(5.0, 5.0, 6);
    assert!(t[0] <= 5.0 && *t.last().unwrap() >= 5.0 && t.len() >= 2);
    for (lo, hi) in [
        (f64::NAN, 1.0),
        (f64::NAN, f64::NAN),
        (-1e308, 1e308),
        (1.0, 0.0),
    ] {
        let t = nice_ticks(lo, hi, 6);
        assert!(
            t.len() >= 2 && t.len() <= 64 && t.iter().all(|v| v.is_finite()),
            "{t:?}"
        );
    }
}

#[test]
fn grid_lays_out_charts() {
    let chart = |name: &str| Chart {
        series: vec![Series::new(name, vec![0.0, 1.0, 2.0], vec![1.0, 3.0, 2.0])],
        ..Chart::new(name, "iteration", name)
    };
    let charts = [chart("reward"), chart("coverage"), chart("energy")];
    let svg = grid_svg(&charts, 2);
    well_formed(&svg);
    // Each chart 400 px high plus its legend's one row (16 px) and margin (8 px).
    assert!(svg.contains("width=\"1280\" height=\"848\""));
    assert_eq!(svg.matches("<g class=\"chart\"").count(), 3);
    assert!(svg.contains("translate(640 0)") && svg.contains("translate(0 424)"));
    // Clip paths stay distinct between charts.
    for k in 0..3 {
        assert_eq!(svg.matches(&format!("id=\"plot{k}\"")).count(), 1);
    }
    let one_row = grid_svg(&charts, 10);
    assert!(one_row.contains("width=\"1920\" height=\"424\""));
    well_formed(&grid_svg(&charts, 0));
    well_formed(&grid_svg(&[], 3));
}

#[test]
fn moving_average_by_hand() {
    let y = [1.0, 2.0, 3.0, 4.0, 5.0];
    assert_eq!(moving_average(&y, 1), y.to_vec());
    assert_eq!(moving_average(&y, 0), y.to_vec());
    assert_eq!(moving_average(&y, 2), vec![1.0, 1.5, 2.5, 3.5, 4.5]);
    assert_eq!(moving_average(&y, 3), vec![1.0, 1.5, 2.0, 3.0, 4.0]);
    assert_eq!(moving_average(&y, 10), vec![1.0, 1.5, 2.0, 2.5, 3.0]);
    assert!(moving_average(&[], 10).is_empty());
    // Non-finite values are left out of the mean; a window of nothing but them is NaN.
    let m = moving_average(&[2.0, f64::NAN, 4.0, f64::NAN, f64::NAN, 8.0], 2);
    assert_eq!(m[..3], [2.0, 2.0, 4.0]);
    assert_eq!(m[3], 4.0);
    assert!(m[4].is_nan());
    assert_eq!(m[5], 8.0);
    // The paper's smoothing: every 10 episodes.
    let ramp: Vec<f64> = (0..30).map(f64::from).collect();
    let m = moving_average(&ramp, 10);
    assert_eq!(m[9], 4.5);
    assert_eq!(m[29], 24.5);
}

#[test]
fn reference_lines_stay_off_the_frame_and_out_of_the_legend_and_ranges_can_be_shared() {
    // Data from 0 to 1, reference lines at both round ends: without room they would lie on
    // the frame's edges.
    let x: Vec<f64> = (0..50).map(f64::from).collect();
    let y: Vec<f64> = x.iter().map(|v| v / 49.0).collect();
    let mut c = Chart {
        series: vec![Series::new("ramp", x.clone(), y.clone())],
        references: vec![Reference::new("top", 1.0), Reference::new("bottom", 0.0)],
        markers: vec![Marker::new("here", 20.0), Marker::new("outside", 500.0)],
        ..Chart::new("t", "x", "y")
    };
    let svg = c.to_svg();
    well_formed(&svg);
    let axes = tags(&svg, "rect", "axes")[0];
    let (top, bottom) = (attr(axes, "y"), attr(axes, "y") + attr(axes, "height"));
    let legend = tags(&svg, "rect", "legend-box")[0];
    assert!(
        attr(legend, "y") >= bottom,
        "the legend lies below the plot"
    );
    let refs: Vec<f64> = tags(&svg, "line", "reference")
        .iter()
        .map(|r| attr(r, "y1"))
        .collect();
    assert_eq!(refs.len(), 2);
    for y in refs {
        assert!(
            y > top + 5.0 && y < bottom - 5.0,
            "{y} in [{top}, {bottom}]"
        );
    }
    // Only the marker inside the x axis is drawn.
    assert_eq!(tags(&svg, "line", "marker").len(), 1);
    // A shared y range: the axis covers it, whatever the data.
    assert!(c.varies());
    c.y_range = Some([-2.0, 3.0]);
    assert_eq!(c.y_extent(), Some([-2.0, 3.0]));
    let svg = c.to_svg();
    assert!(svg.contains("text-anchor=\"end\">-2</text>") && svg.contains(">3</text>"));
    // A constant chart carries no information.
    let flat = Chart {
        series: vec![Series::new("flat", x, vec![1.0; 50])],
        ..Chart::default()
    };
    assert!(!flat.varies());
}
