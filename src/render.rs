//! Figures as hand-written SVG text: the scene of a trace at one step (like the paper's
//! Figs 10-11) and small line charts for training curves and report figures.
//!
//! * [`scene_svg`] draws the map square, the terminals (filled when covered at that step,
//!   hollow otherwise), each UAV's translucent coverage disc, the communication links between
//!   UAVs within comm range, each UAV's path from the start up to that step, the UAV markers
//!   with their ids, a title (policy, seed, episode, step), a caption (coverage,
//!   connectivity), a legend of these marks and a scale bar. The y axis points up, as in the
//!   paper's plots. The physics comes from the environment: links from
//!   [`CommGraph::of`](crate::env::CommGraph::of), covered terminals from
//!   [`Coverage::of`](crate::env::Coverage::of) of the positions at that step.
//!   [`write_frames`] draws every step of a trace, to watch the whole episode.
//! * [`Chart`] is a generic line chart (title, a note under it, axis labels, round-number
//!   ticks, a legend below the plot, distinct colours, optional shaded bands with a legend
//!   entry saying what they are, dashed horizontal [`Reference`] lines kept off the frame's
//!   edges, dotted vertical [`Marker`]s, a shared y range on request); [`grid_svg`] lays
//!   several charts out in one SVG, e.g. reward,
//!   coverage and energy against iteration for `curves.svg`.
//! * [`moving_average`] smooths a curve with a trailing window, as the paper averages every 10
//!   episodes (§4.3).
//!
//! An output format: it depends on `env` and `trace`, never the reverse. Every function
//! accepts any data without panicking: NaN and infinite values are left out of lines (they
//! break a line into pieces), empty series draw nothing, and an empty chart draws its axes over
//! [0, 1].

use crate::env::{CommGraph, Connectivity, Coverage};
use crate::error::{Error, Result};
use crate::fsutil;
use crate::trace::Trace;
use std::fmt::Write as _;
use std::path::Path;

/// Ten distinct colours (matplotlib's `tab10`), cycled; series beyond ten are dashed.
pub const PALETTE: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// Side of the drawn map in pixels.
const MAP_PX: f64 = 640.0;
/// Margin around the map.
const MARGIN: f64 = 24.0;
/// Height of the title and caption band above the map.
const CAPTION: f64 = 44.0;
/// Height of the legend band below the map.
const LEGEND: f64 = 52.0;

/// The font size, at most `max` and at least 9, at which bold `text` fits `width` pixels
/// (bold sans-serif glyphs average about 0.62 em).
fn fitting_size(text: &str, width: f64, max: f64) -> f64 {
    let chars = text.chars().count().max(1) as f64;
    (width / (0.62 * chars)).clamp(9.0, max)
}

/// Text escaped for XML content and attribute values; control characters, which XML 1.0
/// forbids, become U+FFFD.
fn xml(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if c.is_control() && c != '\t' => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
    out
}

fn svg_open(out: &mut String, w: f64, h: f64) {
    let _ = writeln!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" \
         viewBox=\"0 0 {w:.0} {h:.0}\" font-family=\"sans-serif\" font-size=\"12\">"
    );
}

/// The scene of `trace` at `step` (0 is the initial state; `None` is the last recorded step)
/// as an SVG document. A step beyond the trace is an [`Error::Usage`] naming the valid range;
/// an inconsistent trace is an [`Error::Trace`]. Links and coverage come from the
/// environment's [`CommGraph`] and [`Coverage`] of the positions at that step.
pub fn scene_svg(trace: &Trace, step: Option<usize>) -> Result<String> {
    trace.check(false)?;
    let last = trace.steps.len();
    let s = step.unwrap_or(last);
    if s > last {
        return Err(Error::Usage(format!(
            "step {s} is beyond the trace (valid steps: 0..={last}, 0 being the initial state)"
        )));
    }
    let cfg = &trace.config;
    let pos = trace.positions_at(s).unwrap_or(&trace.initial_positions);
    let graph = CommGraph::of(cfg, pos);
    let coverage = Coverage::of(cfg, &trace.terminals, pos);
    let view = MapView {
        map: cfg.map_size,
        scale: MAP_PX / cfg.map_size,
    };
    let mut out = String::with_capacity(64 * (trace.terminals.len() + 8 * pos.len()) + 4096);
    scene_frame(&mut out, trace, s, &view);
    scene_discs(&mut out, &view, pos, cfg.coverage_radius);
    scene_links(&mut out, &view, pos, &graph);
    scene_trails(&mut out, &view, trace, s);
    scene_terminals(&mut out, &view, &trace.terminals, coverage.counts());
    scene_uavs(&mut out, &view, pos, &graph);
    scene_caption(&mut out, trace, s, &graph, &coverage);
    scene_scale_bar(&mut out, &view);
    scene_legend(&mut out, &view, trace, &graph);
    out.push_str("</svg>\n");
    Ok(out)
}

/// Writes the scene of every step of `trace` (0 to its last) into `dir` (created if needed)
/// as `frame-000.svg`, `frame-001.svg`, ... (as many digits as the last step needs), each
/// atomically; returns how many. A video tool makes a film of them, e.g. `ffmpeg -i
/// frame-%03d.svg` after converting them to PNG.
pub fn write_frames(trace: &Trace, dir: &Path) -> Result<usize> {
    if dir.is_file() {
        return Err(Error::Io(format!(
            "{}: a file, not a directory for frames",
            dir.display()
        )));
    }
    trace.check(false)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let last = trace.steps.len();
    let digits = last.to_string().len().max(3);
    for s in 0..=last {
        let svg = scene_svg(trace, Some(s))?;
        write_svg(&dir.join(format!("frame-{s:0digits$}.svg")), &svg)?;
    }
    Ok(last + 1)
}

/// Map coordinates to pixels: the map square inside the margin, below the caption band, with
/// the y axis pointing up as in the paper's plots.
struct MapView {
    map: f64,
    scale: f64,
}

impl MapView {
    fn px(&self, x: f64) -> f64 {
        MARGIN + x * self.scale
    }

    fn py(&self, y: f64) -> f64 {
        MARGIN + CAPTION + (self.map - y) * self.scale
    }
}

fn uav_colour(i: usize) -> &'static str {
    PALETTE[i % PALETTE.len()]
}

/// The document, its title, the background and the map square.
fn scene_frame(out: &mut String, trace: &Trace, s: usize, view: &MapView) {
    let (w, h) = (
        MAP_PX + 2.0 * MARGIN,
        MAP_PX + 2.0 * MARGIN + CAPTION + LEGEND,
    );
    svg_open(out, w, h);
    let meta = &trace.meta;
    let _ = writeln!(
        out,
        "<title>sbppo scene: policy {}, rollout seed {}, episode {}, step {s}</title>",
        xml(&meta.policy),
        meta.seed,
        meta.episode
    );
    let _ = writeln!(
        out,
        "<rect x=\"0\" y=\"0\" width=\"{w:.0}\" height=\"{h:.0}\" fill=\"white\"/>"
    );
    let _ = writeln!(
        out,
        "<rect class=\"map\" x=\"{:.2}\" y=\"{:.2}\" width=\"{MAP_PX:.2}\" height=\"{MAP_PX:.2}\" \
         fill=\"#fafafa\" stroke=\"#333\" stroke-width=\"1\"/>",
        view.px(0.0),
        view.py(view.map)
    );
}

/// Each UAV's translucent coverage disc.
fn scene_discs(out: &mut String, view: &MapView, pos: &[[f64; 2]], radius: f64) {
    out.push_str("<g class=\"discs\">\n");
    let r = radius * view.scale;
    for (i, p) in pos.iter().enumerate() {
        let _ = writeln!(
            out,
            "<circle class=\"disc\" cx=\"{:.2}\" cy=\"{:.2}\" r=\"{r:.2}\" fill=\"{c}\" \
             fill-opacity=\"0.15\" stroke=\"{c}\" stroke-opacity=\"0.5\"/>",
            view.px(p[0]),
            view.py(p[1]),
            c = uav_colour(i)
        );
    }
    out.push_str("</g>\n");
}

/// Colours of connected components when the swarm is split (ColorBrewer's `Dark2`, apart
/// from the UAVs' own colours), cycled.
const COMPONENT_COLOURS: [&str; 8] = [
    "#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666",
];

/// The colour of UAV `i`'s component when the swarm is split, `None` when it is connected.
fn component_colour(graph: &CommGraph, i: usize) -> Option<&'static str> {
    (!graph.is_connected())
        .then(|| COMPONENT_COLOURS[graph.components()[i] as usize % COMPONENT_COLOURS.len()])
}

/// The communication links, in their component's colour when the swarm is split.
fn scene_links(out: &mut String, view: &MapView, pos: &[[f64; 2]], graph: &CommGraph) {
    out.push_str("<g class=\"links\" stroke=\"#555\" stroke-width=\"1\" stroke-opacity=\"0.6\">\n");
    for (i, j) in graph.links() {
        let colour = component_colour(graph, i).map_or(String::new(), |c| {
            format!(" stroke=\"{c}\" stroke-width=\"2\"")
        });
        let _ = writeln!(
            out,
            "<line class=\"link\" x1=\"{:.2}\" y1=\"{:.2}\" x2=\"{:.2}\" y2=\"{:.2}\"{colour}/>",
            view.px(pos[i][0]),
            view.py(pos[i][1]),
            view.px(pos[j][0]),
            view.py(pos[j][1])
        );
    }
    out.push_str("</g>\n");
}

/// Each UAV's path from the start up to step `s`.
fn scene_trails(out: &mut String, view: &MapView, trace: &Trace, s: usize) {
    out.push_str("<g class=\"paths\" fill=\"none\" stroke-width=\"1.5\">\n");
    for i in 0..trace.config.n_uavs {
        let _ = write!(
            out,
            "<polyline class=\"path\" stroke=\"{}\" points=\"",
            uav_colour(i)
        );
        for t in 0..=s {
            let p = trace.positions_at(t).map_or([0.0; 2], |q| q[i]);
            let sep = if t == 0 { "" } else { " " };
            let _ = write!(out, "{sep}{:.2},{:.2}", view.px(p[0]), view.py(p[1]));
        }
        out.push_str("\"/>\n");
    }
    out.push_str("</g>\n");
}

/// The terminals, filled where covered.
fn scene_terminals(out: &mut String, view: &MapView, terminals: &[[f64; 2]], counts: &[u32]) {
    out.push_str("<g class=\"terminals\">\n");
    for (t, &c) in terminals.iter().zip(counts) {
        let style = if c > 0 {
            "class=\"terminal covered\" fill=\"#222\" stroke=\"#222\""
        } else {
            "class=\"terminal uncovered\" fill=\"white\" stroke=\"#222\""
        };
        let _ = writeln!(
            out,
            "<circle {style} cx=\"{:.2}\" cy=\"{:.2}\" r=\"2.5\" stroke-width=\"1\"/>",
            view.px(t[0]),
            view.py(t[1])
        );
    }
    out.push_str("</g>\n");
}

/// UAVs drawn closer than this (pixels) share one id label: their markers overlap.
const STACKED_PX: f64 = 9.0;

/// The UAV markers with their ids; a ring in its component's colour around each UAV when the
/// swarm is split. UAVs stacked within [`STACKED_PX`] of each other share one label listing
/// their ids and a badge with their count, so that every id stays readable.
fn scene_uavs(out: &mut String, view: &MapView, pos: &[[f64; 2]], graph: &CommGraph) {
    out.push_str("<g class=\"uavs\">\n");
    let px: Vec<(f64, f64)> = pos.iter().map(|p| (view.px(p[0]), view.py(p[1]))).collect();
    for (i, &(x, y)) in px.iter().enumerate() {
        let _ = writeln!(
            out,
            "<circle class=\"uav\" cx=\"{x:.2}\" cy=\"{y:.2}\" r=\"5\" fill=\"{}\" stroke=\"black\" \
             stroke-width=\"1\"/>",
            uav_colour(i)
        );
        if let Some(c) = component_colour(graph, i) {
            let _ = writeln!(
                out,
                "<circle class=\"component\" cx=\"{x:.2}\" cy=\"{y:.2}\" r=\"8.5\" fill=\"none\" \
                 stroke=\"{c}\" stroke-width=\"2.5\"/>"
            );
        }
    }
    for stack in stacks(&px) {
        let (x, y) = px[stack[0]];
        let ids: Vec<String> = stack.iter().map(|i| i.to_string()).collect();
        let _ = writeln!(
            out,
            "<text class=\"uav-id\" x=\"{:.2}\" y=\"{:.2}\" font-size=\"11\">{}</text>",
            x + 7.0,
            y - 7.0,
            ids.join(",")
        );
        if stack.len() > 1 {
            let (bx, by) = (x - 9.0, y - 9.0);
            let _ = writeln!(
                out,
                "<g class=\"stack-badge\"><circle cx=\"{bx:.2}\" cy=\"{by:.2}\" r=\"6.5\" \
                 fill=\"#222\"/><text x=\"{bx:.2}\" y=\"{:.2}\" font-size=\"9\" fill=\"white\" \
                 text-anchor=\"middle\">{}</text></g>",
                by + 3.0,
                stack.len()
            );
        }
    }
    out.push_str("</g>\n");
}

/// The UAVs grouped into stacks: each UAV joins the first stack with a member within
/// [`STACKED_PX`] of it, in id order.
fn stacks(px: &[(f64, f64)]) -> Vec<Vec<usize>> {
    let mut stacks: Vec<Vec<usize>> = Vec::new();
    for (i, &(x, y)) in px.iter().enumerate() {
        let near = |j: &usize| {
            let (u, v) = px[*j];
            (u - x).hypot(v - y) < STACKED_PX
        };
        match stacks.iter_mut().find(|s| s.iter().any(near)) {
            Some(s) => s.push(i),
            None => stacks.push(vec![i]),
        }
    }
    stacks
}

/// The title (policy, seed, episode, step) and the caption (coverage, connectivity, links): the
/// recorded values where the trace has them, the computed ones at step 0.
fn scene_caption(out: &mut String, trace: &Trace, s: usize, graph: &CommGraph, cov: &Coverage) {
    let m = trace.terminals.len();
    let (coverage, covered, connected, interventions) = match s {
        0 => {
            let covered = cov.covered();
            let coverage = covered as f64 / m.max(1) as f64;
            (coverage, covered, graph.is_connected(), None)
        }
        t => {
            let st = &trace.steps[t - 1];
            let (c, k) = (st.coverage, st.covered);
            (c, k, st.connected, Some(st.interventions))
        }
    };
    let meta = &trace.meta;
    let title = format!(
        "{} | rollout seed {} | episode {} | step {s} of {}",
        meta.policy, meta.seed, meta.episode, trace.config.episode_length
    );
    let _ = writeln!(
        out,
        "<text class=\"title\" x=\"{MARGIN:.0}\" y=\"{:.0}\" font-size=\"{:.1}\" \
         font-weight=\"bold\">{}</text>",
        MARGIN + 4.0,
        fitting_size(&title, MAP_PX, 15.0),
        xml(&title)
    );
    let parts = graph
        .components()
        .iter()
        .max()
        .map_or(1, |&c| c as usize + 1);
    let mut caption = format!(
        "coverage {coverage:.3} ({covered}/{m}) | {} | {} links",
        if connected {
            "connected".to_string()
        } else if parts > 1 {
            format!("not connected: {parts} components, ringed by colour")
        } else {
            "not connected".to_string()
        },
        graph.links().count()
    );
    if let (Connectivity::Shield { .. }, Some(k)) = (trace.config.connectivity, interventions) {
        let _ = write!(caption, " | {k} moves undone");
    }
    if let (Connectivity::Repair { .. }, Some(k)) = (trace.config.connectivity, interventions) {
        let _ = write!(caption, " | {k} moves repaired");
    }
    let _ = writeln!(
        out,
        "<text class=\"caption\" x=\"{MARGIN:.0}\" y=\"{:.0}\" font-size=\"13\">{}</text>",
        MARGIN + 26.0,
        xml(&caption)
    );
}

/// A bar of a round length (the largest 1, 2 or 5 x 10^k map units within a quarter of the
/// map) in the map's lower left corner.
fn scene_scale_bar(out: &mut String, view: &MapView) {
    let quarter = view.map / 4.0;
    let mag = 10f64.powf(quarter.log10().floor());
    let len = [5.0, 2.0, 1.0]
        .iter()
        .map(|k| k * mag)
        .find(|&l| l <= quarter)
        .unwrap_or(mag);
    let (x0, y) = (view.px(0.0) + 12.0, view.py(0.0) - 14.0);
    let x1 = x0 + len * view.scale;
    let _ = writeln!(
        out,
        "<g class=\"scale-bar\" stroke=\"#222\" stroke-width=\"2\">\n\
         <line x1=\"{x0:.2}\" y1=\"{y:.2}\" x2=\"{x1:.2}\" y2=\"{y:.2}\"/>\n\
         <line x1=\"{x0:.2}\" y1=\"{:.2}\" x2=\"{x0:.2}\" y2=\"{:.2}\"/>\n\
         <line x1=\"{x1:.2}\" y1=\"{:.2}\" x2=\"{x1:.2}\" y2=\"{:.2}\"/>\n\
         <text x=\"{:.2}\" y=\"{:.2}\" text-anchor=\"middle\" stroke=\"none\" \
         fill=\"#222\" font-size=\"11\">{} units</text>\n</g>",
        y - 4.0,
        y + 4.0,
        y - 4.0,
        y + 4.0,
        (x0 + x1) / 2.0,
        y - 6.0,
        tick_label(len, len)
    );
}

/// What each mark of the scene is, in rows of three below the map; the component ring only
/// when the swarm is split.
fn scene_legend(out: &mut String, view: &MapView, trace: &Trace, graph: &CommGraph) {
    let cfg = &trace.config;
    let (x0, y0) = (view.px(0.0), view.py(0.0) + 20.0);
    let colour = uav_colour(0);
    let mut items: Vec<(String, String)> = vec![
        (
            "<circle cx=\"8\" cy=\"0\" r=\"2.5\" fill=\"#222\" stroke=\"#222\"/>".into(),
            "covered terminal".into(),
        ),
        (
            "<circle cx=\"8\" cy=\"0\" r=\"2.5\" fill=\"white\" stroke=\"#222\"/>".into(),
            "uncovered terminal".into(),
        ),
        (
            format!("<circle cx=\"8\" cy=\"0\" r=\"5\" fill=\"{colour}\" stroke=\"black\"/>"),
            "UAV (id beside; badge: stacked)".into(),
        ),
        (
            format!(
                "<circle cx=\"8\" cy=\"0\" r=\"7\" fill=\"{colour}\" fill-opacity=\"0.15\" \
                 stroke=\"{colour}\" stroke-opacity=\"0.5\"/>"
            ),
            format!("coverage disc (radius {})", cfg.coverage_radius),
        ),
        (
            "<line x1=\"0\" y1=\"0\" x2=\"16\" y2=\"0\" stroke=\"#555\" \
             stroke-opacity=\"0.6\"/>"
                .into(),
            format!("link (distance <= {})", cfg.comm_range),
        ),
        (
            format!(
                "<line x1=\"0\" y1=\"0\" x2=\"16\" y2=\"0\" stroke=\"{colour}\" \
                 stroke-width=\"1.5\"/>"
            ),
            "path so far".into(),
        ),
    ];
    if !graph.is_connected() {
        items.push((
            format!(
                "<circle cx=\"8\" cy=\"0\" r=\"6\" fill=\"none\" stroke=\"{}\" \
                 stroke-width=\"2.5\"/>",
                COMPONENT_COLOURS[0]
            ),
            "ring: its connected component".into(),
        ));
    }
    out.push_str("<g class=\"scene-legend\" font-size=\"11\">\n");
    for (k, (mark, label)) in items.iter().enumerate() {
        let (x, y) = (x0 + (k % 3) as f64 * 215.0, y0 + (k / 3) as f64 * 20.0);
        let _ = writeln!(
            out,
            "<g class=\"legend-item\" transform=\"translate({x:.1} {y:.1})\">{mark}\
             <text x=\"24\" y=\"4\">{}</text></g>",
            xml(label)
        );
    }
    out.push_str("</g>\n");
}

/// Writes an SVG document to `path` atomically.
pub fn write_svg(path: &Path, svg: &str) -> Result<()> {
    fsutil::write_atomic(path, svg.as_bytes())
}

/// Trailing moving average: `out[i]` is the mean of the finite values among
/// `y[i + 1 - window ..= i]` (fewer at the start), NaN if there are none. A window of 0 is
/// treated as 1.
pub fn moving_average(y: &[f64], window: usize) -> Vec<f64> {
    let w = window.max(1);
    let mut out = Vec::with_capacity(y.len());
    let (mut sum, mut count) = (0.0, 0usize);
    for i in 0..y.len() {
        if y[i].is_finite() {
            sum += y[i];
            count += 1;
        }
        if i >= w && y[i - w].is_finite() {
            sum -= y[i - w];
            count -= 1;
        }
        if count == 0 {
            // Reset the running sum whenever the window is empty, so rounding cannot drift.
            sum = 0.0;
            out.push(f64::NAN);
        } else {
            out.push(sum / count as f64);
        }
    }
    out
}

/// Round-number tick positions covering `[lo, hi]`: multiples of 1, 2 or 5 times a power of
/// ten, at most about `max_ticks` of them, the first <= lo and the last >= hi. Non-finite or
/// equal bounds are widened to a sensible range.
pub fn nice_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<f64> {
    const BIG: f64 = 1e300;
    let (lo, hi) = (lo.clamp(-BIG, BIG), hi.clamp(-BIG, BIG));
    let (mut lo, mut hi) = match (lo.is_finite(), hi.is_finite()) {
        (true, true) => (lo.min(hi), lo.max(hi)),
        (true, false) => (lo, lo),
        (false, true) => (hi, hi),
        (false, false) => (0.0, 1.0),
    };
    if hi - lo <= hi.abs().max(lo.abs()) * 1e-12 {
        let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        lo -= d;
        hi += d;
    }
    let intervals = max_ticks.max(2) - 1;
    let raw = (hi - lo) / intervals as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|k| k * mag)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * mag);
    let (first, last) = ((lo / step).floor(), (hi / step).ceil());
    let mut ticks = Vec::new();
    let mut k = first;
    while k <= last && ticks.len() < 64 {
        let v = k * step;
        ticks.push(if v == 0.0 { 0.0 } else { v });
        k += 1.0;
    }
    if ticks.len() < 2 {
        ticks = vec![lo, hi];
    }
    ticks
}

/// A tick label: as many decimals as the tick spacing needs, scientific for extreme scales.
fn tick_label(v: f64, step: f64) -> String {
    let step = step.abs();
    if step >= 1e6 || (step > 0.0 && step < 1e-5) {
        return format!("{v:.2e}");
    }
    // The fewest decimals that show the spacing exactly (0.5 -> 1, 0.25 -> 2, 20 -> 0).
    let decimals = (0..=12)
        .find(|&d| {
            let scaled = step * 10f64.powi(d);
            (scaled - scaled.round()).abs() <= 1e-9 * scaled.max(1.0)
        })
        .unwrap_or(12) as usize;
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        s.trim_start_matches('-').to_string()
    } else {
        s
    }
}

/// One line of a [`Chart`], with an optional shaded band.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend entry (an empty name leaves the series out of the legend).
    pub name: String,
    /// x values.
    pub x: Vec<f64>,
    /// y values (paired with `x`; extra values of the longer vector are ignored).
    pub y: Vec<f64>,
    /// Optional (lower, upper) band around the line, e.g. a min-max or confidence band.
    pub band: Option<(Vec<f64>, Vec<f64>)>,
}

impl Series {
    /// A series without a band.
    pub fn new(name: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Series {
        Series {
            name: name.into(),
            x,
            y,
            band: None,
        }
    }

    /// The same series with a (lower, upper) band.
    pub fn with_band(mut self, lower: Vec<f64>, upper: Vec<f64>) -> Series {
        self.band = Some((lower, upper));
        self
    }
}

/// A dashed horizontal line across a chart at `y`, e.g. a baseline's score.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Reference {
    /// Legend entry.
    pub name: String,
    /// Where it is drawn (left out if not finite).
    pub y: f64,
}

impl Reference {
    /// A reference line `name` at `y`.
    pub fn new(name: impl Into<String>, y: f64) -> Reference {
        Reference {
            name: name.into(),
            y,
        }
    }
}

/// Grey shades and dash patterns of reference lines, cycled.
const REFERENCE_STYLE: [(&str, &str); 3] = [("#444", "7 4"), ("#000", "2 3"), ("#888", "10 3 2 3")];

/// A line chart with a title, axis labels and any number of series.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chart {
    /// Title above the plot.
    pub title: String,
    /// A note under the title (e.g. what the bands are); none if empty.
    pub subtitle: String,
    /// Label of the x axis.
    pub x_label: String,
    /// Label of the y axis.
    pub y_label: String,
    /// The lines, drawn in order with [`PALETTE`] colours.
    pub series: Vec<Series>,
    /// Dashed horizontal lines, in the legend after the series.
    pub references: Vec<Reference>,
    /// What the shaded bands are (e.g. `shaded: 95% CI of the mean over seeds`): a legend
    /// entry with a grey swatch after the lines; none if empty.
    pub band_note: String,
    /// Dotted vertical lines, each labelled at the top of the plot (e.g. training phases).
    pub markers: Vec<Marker>,
    /// A y range the axis covers at least (the data may widen it), so that charts compared
    /// side by side can share one.
    pub y_range: Option<[f64; 2]>,
}

/// A dotted vertical line across a chart at `x`, labelled `label` at its top; drawn when `x`
/// lies strictly inside the x axis.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Marker {
    /// The label beside its top.
    pub label: String,
    /// Where it is drawn (left out if not finite).
    pub x: f64,
}

impl Marker {
    /// A marker `label` at `x`.
    pub fn new(label: impl Into<String>, x: f64) -> Marker {
        Marker {
            label: label.into(),
            x,
        }
    }
}

/// Size of one chart in pixels, without its legend (which goes below).
const CHART_W: f64 = 640.0;
const CHART_H: f64 = 400.0;
/// Height of a legend row below a chart.
const LEGEND_ROW: f64 = 16.0;
/// Plot area margins: left, right, top, bottom.
const PAD: [f64; 4] = [72.0, 20.0, 36.0, 52.0];

fn finite(p: (f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite() && p.0.abs() <= 1e300 && p.1.abs() <= 1e300
}

/// Runs of consecutive finite points, as SVG path data (`M x y L x y ...`), and the isolated
/// single points.
fn path_runs(points: impl Iterator<Item = Option<(f64, f64)>>) -> (String, Vec<(f64, f64)>) {
    let mut d = String::new();
    let mut singles = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut flush = |run: &mut Vec<(f64, f64)>, d: &mut String| {
        match run.len() {
            0 => {}
            1 => singles.push(run[0]),
            _ => {
                for (k, (x, y)) in run.iter().enumerate() {
                    let _ = write!(d, "{}{x:.2} {y:.2} ", if k == 0 { "M" } else { "L" });
                }
            }
        }
        run.clear();
    };
    for p in points {
        match p {
            Some(p) => run.push(p),
            None => flush(&mut run, &mut d),
        }
    }
    flush(&mut run, &mut d);
    (d.trim_end().to_string(), singles)
}

impl Chart {
    /// An empty chart.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Chart {
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            ..Chart::default()
        }
    }

    /// The chart as a standalone SVG document: 640 px wide, 400 px high plus its legend rows.
    pub fn to_svg(&self) -> String {
        let mut out = String::new();
        svg_open(&mut out, CHART_W, self.height());
        self.draw(&mut out, 0);
        out.push_str("</svg>\n");
        out
    }

    /// The height of the chart with its legend below the plot.
    fn height(&self) -> f64 {
        let rows = self.legend_rows();
        if rows == 0 {
            CHART_H
        } else {
            CHART_H + 8.0 + LEGEND_ROW * rows as f64
        }
    }

    /// The y range the axis spans before rounding to ticks: every finite point of the lines
    /// and bands, the reference lines and [`Chart::y_range`]; `None` without finite points.
    pub fn y_extent(&self) -> Option<[f64; 2]> {
        self.ranges().map(|(_, y)| y)
    }

    /// Whether the lines and bands hold two different finite values: a chart whose data is
    /// one value everywhere (e.g. connectivity 1 under a shield) carries no information.
    pub fn varies(&self) -> bool {
        let mut first = None;
        let mut varies = false;
        let mut see = |y: f64| {
            if y.is_finite() {
                match first {
                    None => first = Some(y),
                    Some(f) => varies |= (y - f).abs() > 1e-12 * f.abs().max(1.0),
                }
            }
        };
        for s in &self.series {
            s.y.iter().take(s.x.len()).for_each(|&y| see(y));
            if let Some((lo, hi)) = &s.band {
                lo.iter().chain(hi).for_each(|&y| see(y));
            }
        }
        varies
    }

    /// The data ranges over all finite points of lines and bands (and the reference lines'
    /// heights and `y_range`, when there are points).
    fn ranges(&self) -> Option<([f64; 2], [f64; 2])> {
        let mut xr = [f64::INFINITY, f64::NEG_INFINITY];
        let mut yr = xr;
        let mut any = false;
        let mut add = |p: (f64, f64)| {
            if finite(p) {
                any = true;
                xr = [xr[0].min(p.0), xr[1].max(p.0)];
                yr = [yr[0].min(p.1), yr[1].max(p.1)];
            }
        };
        for s in &self.series {
            s.x.iter().zip(&s.y).for_each(|(&x, &y)| add((x, y)));
            if let Some((lo, hi)) = &s.band {
                s.x.iter().zip(lo).for_each(|(&x, &y)| add((x, y)));
                s.x.iter().zip(hi).for_each(|(&x, &y)| add((x, y)));
            }
        }
        let extra = self.references.iter().map(|r| r.y);
        let extra = extra.chain(self.y_range.iter().flatten().copied());
        for y in extra {
            if finite((0.0, y)) {
                yr = [yr[0].min(y), yr[1].max(y)];
            }
        }
        any.then_some((xr, yr))
    }

    /// Draws the chart into a 640 px wide area at the origin; `id` tells clip paths apart.
    fn draw(&self, out: &mut String, id: usize) {
        let range = self.ranges();
        let top = if self.subtitle.is_empty() { 0.0 } else { 14.0 };
        let refs: Vec<f64> = if range.is_some() {
            self.references.iter().map(|r| r.y).collect()
        } else {
            Vec::new()
        };
        let plot = Plot::new(range.unwrap_or(([0.0, 1.0], [0.0, 1.0])), top, &refs);
        self.draw_frame(out, &plot, id);
        plot.draw_grid(out);
        self.draw_axes(out, &plot, range.is_none());
        let _ = writeln!(out, "<g class=\"data\" clip-path=\"url(#plot{id})\">");
        // Bands under all lines.
        for (k, s) in self.series.iter().enumerate() {
            draw_band(out, &plot, s, k);
        }
        if range.is_some() {
            let xs = [plot.xt[0], plot.xt[plot.xt.len() - 1]];
            let inside = self.markers.iter().filter(|m| m.x > xs[0] && m.x < xs[1]);
            for (k, m) in inside.enumerate() {
                draw_marker(out, &plot, m, k);
            }
        }
        for (k, s) in self.series.iter().enumerate() {
            draw_line(out, &plot, s, k);
        }
        if range.is_some() {
            for (k, r) in self.references.iter().enumerate() {
                draw_reference(out, &plot, r, k);
            }
        }
        out.push_str("</g>\n");
        self.draw_legend(out);
    }

    /// The background, the title and the plot area's clip path. A long title is set smaller
    /// so that it fits the width.
    fn draw_frame(&self, out: &mut String, plot: &Plot, id: usize) {
        let _ = writeln!(
            out,
            "<rect x=\"0\" y=\"0\" width=\"{CHART_W:.0}\" height=\"{:.0}\" fill=\"white\"/>",
            self.height()
        );
        let size = fitting_size(&self.title, CHART_W - 2.0 * PAD[1], 15.0);
        let _ = writeln!(
            out,
            "<text class=\"title\" x=\"{:.1}\" y=\"22\" text-anchor=\"middle\" font-size=\"{size:.1}\" \
             font-weight=\"bold\">{}</text>",
            CHART_W / 2.0,
            xml(&self.title)
        );
        if !self.subtitle.is_empty() {
            let _ = writeln!(
                out,
                "<text class=\"subtitle\" x=\"{:.1}\" y=\"38\" text-anchor=\"middle\" \
                 font-size=\"10\" fill=\"#555\">{}</text>",
                CHART_W / 2.0,
                xml(&self.subtitle)
            );
        }
        let (x0, y0) = (plot.x0, plot.y0);
        let _ = writeln!(
            out,
            "<clipPath id=\"plot{id}\"><rect x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" \
             height=\"{:.1}\"/></clipPath>",
            plot.x1 - x0,
            plot.y1 - y0
        );
    }

    /// The axes box, the axis labels, and `no data` over an empty chart.
    fn draw_axes(&self, out: &mut String, plot: &Plot, empty: bool) {
        let (x0, x1, y0, y1) = (plot.x0, plot.x1, plot.y0, plot.y1);
        let _ = writeln!(
            out,
            "<rect class=\"axes\" x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" height=\"{:.1}\" \
             fill=\"none\" stroke=\"#333\" stroke-width=\"1\"/>",
            x1 - x0,
            y1 - y0
        );
        let _ = writeln!(
            out,
            "<text class=\"x-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            (x0 + x1) / 2.0,
            CHART_H - 12.0,
            xml(&self.x_label)
        );
        let _ = writeln!(
            out,
            "<text class=\"y-label\" x=\"0\" y=\"0\" text-anchor=\"middle\" \
             transform=\"translate(18 {:.1}) rotate(-90)\">{}</text>",
            (y0 + y1) / 2.0,
            xml(&self.y_label)
        );
        if empty {
            let _ = writeln!(
                out,
                "<text class=\"no-data\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" \
                 fill=\"#888\">no data</text>",
                (x0 + x1) / 2.0,
                (y0 + y1) / 2.0
            );
        }
    }

    /// The legend entries: (name, its mark as SVG drawn around the origin).
    fn legend_entries(&self) -> Vec<(&str, String)> {
        let line = |colour: &str, dash: &str| {
            format!(
                "<line x1=\"0\" y1=\"0\" x2=\"22\" y2=\"0\" stroke=\"{colour}\" \
                 stroke-width=\"2\"{dash}/>"
            )
        };
        let mut named: Vec<(&str, String)> = self
            .series
            .iter()
            .enumerate()
            .filter(|(_, s)| !s.name.is_empty())
            .map(|(k, s)| (s.name.as_str(), line(series_colour(k), series_dash(k))))
            .collect();
        if !self.band_note.is_empty() && self.series.iter().any(|s| s.band.is_some()) {
            named.push((
                &self.band_note,
                "<rect x=\"0\" y=\"-5\" width=\"22\" height=\"10\" fill=\"#888\" \
                 fill-opacity=\"0.3\"/>"
                    .into(),
            ));
        }
        if self.ranges().is_some() {
            for (k, r) in self.references.iter().enumerate() {
                let (colour, dash) = REFERENCE_STYLE[k % REFERENCE_STYLE.len()];
                named.push((
                    &r.name,
                    line(colour, &format!(" stroke-dasharray=\"{dash}\"")),
                ));
            }
        }
        named
    }

    /// Legend columns (two when every entry fits half the width) and rows.
    fn legend_layout(&self) -> (usize, usize) {
        let named = self.legend_entries();
        let longest = named
            .iter()
            .map(|(n, _)| n.chars().count())
            .max()
            .unwrap_or(0);
        let cols = if 34.0 + 6.2 * longest as f64 <= (CHART_W - 2.0 * PAD[1]) / 2.0 {
            2
        } else {
            1
        };
        (cols, named.len().div_ceil(cols))
    }

    fn legend_rows(&self) -> usize {
        self.legend_layout().1
    }

    /// The legend of the named series, the bands and the reference lines, below the plot
    /// (where it hides no data and no reference line), in reading order.
    fn draw_legend(&self, out: &mut String) {
        let named = self.legend_entries();
        if named.is_empty() {
            return;
        }
        let (cols, rows) = self.legend_layout();
        let (lx, ly) = (PAD[1], CHART_H);
        let (lw, lh) = (CHART_W - 2.0 * PAD[1], LEGEND_ROW * rows as f64 + 4.0);
        let _ = writeln!(
            out,
            "<g class=\"legend\">\n<rect class=\"legend-box\" x=\"{lx:.1}\" y=\"{ly:.1}\" \
             width=\"{lw:.1}\" height=\"{lh:.1}\" fill=\"white\" stroke=\"#ccc\"/>"
        );
        let col_w = lw / cols as f64;
        for (k, (name, mark)) in named.iter().enumerate() {
            // Column-major, so that the series read down the first column.
            let (col, row) = (k / rows, k % rows);
            let (x, y) = (
                lx + 6.0 + col_w * col as f64,
                ly + 14.0 + LEGEND_ROW * row as f64,
            );
            let _ = writeln!(
                out,
                "<g transform=\"translate({x:.1} {:.1})\">{mark}</g>\n<text x=\"{:.1}\" \
                 y=\"{y:.1}\" font-size=\"11\">{}</text>",
                y - 4.0,
                x + 28.0,
                xml(name)
            );
        }
        out.push_str("</g>\n");
    }
}

fn series_colour(k: usize) -> &'static str {
    PALETTE[k % PALETTE.len()]
}

/// Series beyond the palette are dashed.
fn series_dash(k: usize) -> &'static str {
    if k >= PALETTE.len() {
        " stroke-dasharray=\"6 3\""
    } else {
        ""
    }
}

/// The plot area of a chart (pixels) and its round-number ticks, which span the data.
struct Plot {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    xt: Vec<f64>,
    yt: Vec<f64>,
    /// The y values at the bottom and top of the plot: the outer ticks, or a little beyond.
    y_span: [f64; 2],
}

impl Plot {
    /// The plot area for data ranges `xr` x `yr`, `top` pixels lower than usual. A reference
    /// line at `refs` that would lie on the frame's top or bottom edge gets 4% of the axis as
    /// room on that side, so that it reads as a line of its own.
    fn new((xr, yr): ([f64; 2], [f64; 2]), top: f64, refs: &[f64]) -> Plot {
        let yt = nice_ticks(yr[0], yr[1], 6);
        let (first, last) = (yt[0], yt[yt.len() - 1]);
        let pad = 0.04 * (last - first);
        let near = |edge: f64| refs.iter().any(|&r| (r - edge).abs() <= pad / 2.0);
        let y_span = [
            if near(first) { first - pad } else { first },
            if near(last) { last + pad } else { last },
        ];
        Plot {
            x0: PAD[0],
            x1: CHART_W - PAD[1],
            y0: PAD[2] + top,
            y1: CHART_H - PAD[3],
            xt: nice_ticks(xr[0], xr[1], 7),
            yt,
            y_span,
        }
    }

    /// Pixel x of data x.
    fn sx(&self, x: f64) -> f64 {
        let (xa, xb) = (self.xt[0], self.xt[self.xt.len() - 1]);
        self.x0 + (x - xa) / (xb - xa) * (self.x1 - self.x0)
    }

    /// Pixel y of data y (up).
    fn sy(&self, y: f64) -> f64 {
        let [ya, yb] = self.y_span;
        self.y1 - (y - ya) / (yb - ya) * (self.y1 - self.y0)
    }

    /// Grid lines, ticks and tick labels.
    fn draw_grid(&self, out: &mut String) {
        let (x0, x1, y0, y1) = (self.x0, self.x1, self.y0, self.y1);
        out.push_str("<g class=\"grid\" stroke=\"#e0e0e0\" stroke-width=\"1\">\n");
        for x in self.xt.iter().map(|&t| self.sx(t)) {
            let _ = writeln!(
                out,
                "<line x1=\"{x:.2}\" y1=\"{y0:.1}\" x2=\"{x:.2}\" y2=\"{y1:.1}\"/>"
            );
        }
        for y in self.yt.iter().map(|&t| self.sy(t)) {
            let _ = writeln!(
                out,
                "<line x1=\"{x0:.1}\" y1=\"{y:.2}\" x2=\"{x1:.1}\" y2=\"{y:.2}\"/>"
            );
        }
        out.push_str("</g>\n<g class=\"ticks\" font-size=\"11\" fill=\"#333\">\n");
        let step = |t: &[f64]| if t.len() > 1 { t[1] - t[0] } else { 1.0 };
        let (xstep, ystep) = (step(&self.xt), step(&self.yt));
        for &t in &self.xt {
            let _ = writeln!(
                out,
                "<text x=\"{:.2}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                self.sx(t),
                y1 + 16.0,
                xml(&tick_label(t, xstep))
            );
        }
        for &t in &self.yt {
            let _ = writeln!(
                out,
                "<text x=\"{:.1}\" y=\"{:.2}\" text-anchor=\"end\">{}</text>",
                x0 - 6.0,
                self.sy(t) + 4.0,
                xml(&tick_label(t, ystep))
            );
        }
        out.push_str("</g>\n");
    }
}

/// Series `k`'s shaded band, one polygon per run of finite points.
fn draw_band(out: &mut String, plot: &Plot, s: &Series, k: usize) {
    let Some((lo, hi)) = &s.band else { return };
    let mut run: Vec<(f64, f64, f64)> = Vec::new();
    let mut polys = Vec::new();
    for ((&x, &l), &u) in s.x.iter().zip(lo).zip(hi) {
        if finite((x, l)) && finite((x, u)) {
            run.push((plot.sx(x), plot.sy(l), plot.sy(u)));
        } else if !run.is_empty() {
            polys.push(std::mem::take(&mut run));
        }
    }
    polys.push(run);
    for p in polys.iter().filter(|p| p.len() >= 2) {
        let _ = write!(
            out,
            "<polygon class=\"band\" fill=\"{}\" fill-opacity=\"0.2\" points=\"",
            series_colour(k)
        );
        for &(x, _, u) in p.iter() {
            let _ = write!(out, "{x:.2},{u:.2} ");
        }
        for &(x, l, _) in p.iter().rev() {
            let _ = write!(out, "{x:.2},{l:.2} ");
        }
        out.push_str("\"/>\n");
    }
}

/// Reference line `k` across the plot.
fn draw_reference(out: &mut String, plot: &Plot, r: &Reference, k: usize) {
    if !finite((0.0, r.y)) {
        return;
    }
    let (colour, dash) = REFERENCE_STYLE[k % REFERENCE_STYLE.len()];
    let y = plot.sy(r.y);
    let _ = writeln!(
        out,
        "<line class=\"reference\" x1=\"{:.1}\" y1=\"{y:.2}\" x2=\"{:.1}\" y2=\"{y:.2}\" \
         stroke=\"{colour}\" stroke-width=\"1.5\" stroke-dasharray=\"{dash}\"/>",
        plot.x0, plot.x1
    );
}

/// The `k`-th dotted vertical marker across the plot, its label beside its top (one row
/// lower than the previous marker's, as markers may stand close together).
fn draw_marker(out: &mut String, plot: &Plot, m: &Marker, k: usize) {
    if !finite((m.x, 0.0)) {
        return;
    }
    let x = plot.sx(m.x);
    let _ = writeln!(
        out,
        "<line class=\"marker\" x1=\"{x:.2}\" y1=\"{:.1}\" x2=\"{x:.2}\" y2=\"{:.1}\" \
         stroke=\"#999\" stroke-width=\"1\" stroke-dasharray=\"2 3\"/>\n<text \
         class=\"marker-label\" x=\"{:.2}\" y=\"{:.1}\" font-size=\"10\" fill=\"#555\">{}</text>",
        plot.y0,
        plot.y1,
        x + 3.0,
        plot.y0 + 11.0 * (k % 8 + 1) as f64,
        xml(&m.label)
    );
}

/// Series `k`'s line, broken at non-finite points; isolated points are dots.
fn draw_line(out: &mut String, plot: &Plot, s: &Series, k: usize) {
    let pts =
        s.x.iter()
            .zip(&s.y)
            .map(|(&x, &y)| finite((x, y)).then(|| (plot.sx(x), plot.sy(y))));
    let (d, singles) = path_runs(pts);
    if !d.is_empty() {
        let _ = writeln!(
            out,
            "<path class=\"line\" d=\"{d}\" fill=\"none\" stroke=\"{}\" stroke-width=\"1.8\"{}/>",
            series_colour(k),
            series_dash(k)
        );
    }
    for (x, y) in singles {
        let _ = writeln!(
            out,
            "<circle class=\"point\" cx=\"{x:.2}\" cy=\"{y:.2}\" r=\"2.5\" fill=\"{}\"/>",
            series_colour(k)
        );
    }
}

/// Several charts in one SVG document, `columns` per row (at least 1), each 640 px wide and
/// as high as the highest (400 px plus its legend), in reading order.
pub fn grid_svg(charts: &[Chart], columns: usize) -> String {
    let cols = columns.clamp(1, charts.len().max(1));
    let rows = charts.len().div_ceil(cols).max(1);
    // Every cell as high as the highest chart (legends differ in rows).
    let cell = charts.iter().map(Chart::height).fold(CHART_H, f64::max);
    let (w, h) = (cols as f64 * CHART_W, rows as f64 * cell);
    let mut out = String::new();
    svg_open(&mut out, w, h);
    let _ = writeln!(
        out,
        "<rect x=\"0\" y=\"0\" width=\"{w:.0}\" height=\"{h:.0}\" fill=\"white\"/>"
    );
    for (k, c) in charts.iter().enumerate() {
        let (x, y) = ((k % cols) as f64 * CHART_W, (k / cols) as f64 * cell);
        let _ = writeln!(
            out,
            "<g class=\"chart\" transform=\"translate({x:.0} {y:.0})\">"
        );
        c.draw(&mut out, k);
        out.push_str("</g>\n");
    }
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_round() {
        assert_eq!(tick_label(0.30000000000000004, 0.1), "0.3");
        assert_eq!(tick_label(-0.0, 0.5), "0.0");
        assert_eq!(tick_label(-1e-17, 1.0), "0");
        assert_eq!(tick_label(40.0, 20.0), "40");
        assert_eq!(tick_label(2e7, 1e7), "2.00e7");
    }

    #[test]
    fn xml_escapes() {
        assert_eq!(xml("a<b & \"c\"\n"), "a&lt;b &amp; &quot;c&quot;\u{fffd}");
    }
}
