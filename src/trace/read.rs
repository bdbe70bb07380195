//! Reading version-1 trace CSV (see the module docs of [`crate::trace`]): the header keys, the
//! rows, and the checks that name every problem with its line.

use super::{COLUMNS, MAGIC, Trace, TraceMeta, TraceStep, fmt_point, on_map, show};
use crate::env::{
    Connectivity, EnvConfig, GroupReward, IndividualReward, N_ACTIONS, TerminalLayout,
};
use crate::error::Error;

const N_COLS: usize = 14;
const C_ACTION: usize = 3;
const C_X: usize = 4;
const C_Y: usize = 5;
const C_VX: usize = 6;
const C_VY: usize = 7;
const C_REWARD: usize = 8;
const C_ENERGY: usize = 9;
const C_COVERAGE: usize = 10;
const C_COVERED: usize = 11;
const C_CONNECTED: usize = 12;
const C_INTERVENTIONS: usize = 13;
const COL_NAMES: [&str; N_COLS] = [
    "kind",
    "step",
    "id",
    "action",
    "x",
    "y",
    "vx",
    "vy",
    "reward",
    "energy",
    "coverage",
    "covered",
    "connected",
    "interventions",
];

/// Every header key a version-1 trace may hold.
const KEYS: [&str; 29] = [
    "meta.policy",
    "meta.seed",
    "meta.episode",
    "env.map_size",
    "env.n_uavs",
    "env.n_terminals",
    "env.terminal_layout",
    "env.terminal_layout.clusters",
    "env.terminal_layout.sigma",
    "env.terminal_layout.separation",
    "env.coverage_radius",
    "env.sensing_radius",
    "env.comm_range",
    "env.episode_length",
    "env.scenarios",
    "env.dt",
    "env.accel_low",
    "env.accel_high",
    "env.v_max",
    "env.drag",
    "env.connectivity",
    "env.connectivity.weight",
    "env.connectivity.undo_penalty",
    "env.individual_reward",
    "env.group_reward",
    "env.sensed_terminals",
    "env.uav_slots",
    "env.min_separation",
    "env.placement_redraws",
];
fn unescape(s: &str) -> std::result::Result<String, String> {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c != '\\' {
            out.push(c);
            continue;
        }
        match it.next() {
            Some('\\') => out.push('\\'),
            Some('n') => out.push('\n'),
            Some('r') => out.push('\r'),
            Some('u') => {
                if it.next() != Some('{') {
                    return Err("`\\u` must be followed by `{hex}`".into());
                }
                let hex: String = it.by_ref().take_while(|&c| c != '}').take(9).collect();
                let ch = u32::from_str_radix(&hex, 16).ok().and_then(char::from_u32);
                out.push(ch.ok_or_else(|| format!("bad escape `\\u{{{}}}`", show(&hex)))?);
            }
            other => {
                return Err(format!(
                    "unknown escape `\\{}`",
                    other.map(String::from).unwrap_or_default().escape_default()
                ));
            }
        }
    }
    Ok(out)
}

/// The header entries of a configuration, in [`EnvConfig`] field order.
type Parse<T> = std::result::Result<T, String>;

/// Header `key=value` entries, each used at most once while building the config.
struct Header {
    entries: Vec<(&'static str, String, usize, bool)>,
}

impl Header {
    fn take(&mut self, key: &str) -> Option<(String, usize)> {
        let e = self.entries.iter_mut().find(|e| e.0 == key)?;
        e.3 = true;
        Some((e.1.clone(), e.2))
    }

    fn req(&mut self, key: &str) -> Parse<(String, usize)> {
        self.take(key)
            .ok_or_else(|| format!("the header lacks the key `{key}`"))
    }

    fn f64(&mut self, key: &str) -> Parse<f64> {
        let (v, line) = self.req(key)?;
        match v.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(format!(
                "line {line}: {key}: {} is not a finite number",
                show(&v)
            )),
        }
    }

    fn uint<T: std::str::FromStr>(&mut self, key: &str) -> Parse<T> {
        let (v, line) = self.req(key)?;
        v.trim().parse::<T>().map_err(|_| {
            format!(
                "line {line}: {key}: {} is not a non-negative integer",
                show(&v)
            )
        })
    }

    fn name(&mut self, key: &str, valid: &[&str]) -> Parse<(String, usize)> {
        let (v, line) = self.req(key)?;
        let v = v.trim().to_string();
        if valid.contains(&v.as_str()) {
            Ok((v, line))
        } else {
            Err(format!(
                "line {line}: {key}: unknown value {} (valid: {})",
                show(&v),
                valid.join(", ")
            ))
        }
    }

    fn meta(&mut self) -> Parse<TraceMeta> {
        let (p, line) = self.req("meta.policy")?;
        let policy = unescape(&p).map_err(|e| format!("line {line}: meta.policy: {e}"))?;
        Ok(TraceMeta {
            policy,
            seed: self.uint("meta.seed")?,
            episode: self.uint("meta.episode")?,
        })
    }

    fn config(&mut self) -> Parse<EnvConfig> {
        let map_size = self.f64("env.map_size")?;
        let n_uavs = self.uint("env.n_uavs")?;
        let n_terminals = self.uint("env.n_terminals")?;
        let terminal_layout = match self
            .name("env.terminal_layout", &["uniform", "clustered"])?
            .0
            .as_str()
        {
            "uniform" => TerminalLayout::Uniform,
            _ => TerminalLayout::Clustered {
                clusters: self.uint("env.terminal_layout.clusters")?,
                sigma: self.f64("env.terminal_layout.sigma")?,
                separation: self.f64("env.terminal_layout.separation")?,
            },
        };
        let coverage_radius = self.f64("env.coverage_radius")?;
        let sensing_radius = self.f64("env.sensing_radius")?;
        let comm_range = self.f64("env.comm_range")?;
        let episode_length = self.uint("env.episode_length")?;
        let scenarios = self.uint("env.scenarios")?;
        let dt = self.f64("env.dt")?;
        let accel_low = self.f64("env.accel_low")?;
        let accel_high = self.f64("env.accel_high")?;
        let v_max = self.f64("env.v_max")?;
        let drag = self.f64("env.drag")?;
        let connectivity = match self
            .name("env.connectivity", &["penalty", "shield", "none"])?
            .0
            .as_str()
        {
            "penalty" => Connectivity::Penalty {
                weight: self.f64("env.connectivity.weight")?,
            },
            "shield" => Connectivity::Shield {
                undo_penalty: self.f64("env.connectivity.undo_penalty")?,
            },
            _ => Connectivity::None,
        };
        let individual_reward = match self
            .name("env.individual_reward", &["paper", "exclusive"])?
            .0
            .as_str()
        {
            "paper" => IndividualReward::Paper,
            _ => IndividualReward::Exclusive,
        };
        let group_reward = match self
            .name("env.group_reward", &["formula", "component-average"])?
            .0
            .as_str()
        {
            "formula" => GroupReward::Formula,
            _ => GroupReward::ComponentAverage,
        };
        let sensed_terminals = self.uint("env.sensed_terminals")?;
        let uav_slots = {
            let (v, line) = self.req("env.uav_slots")?;
            match v.trim() {
                "none" => None,
                s => Some(s.parse::<usize>().map_err(|_| {
                    format!(
                        "line {line}: env.uav_slots: {} is neither `none` nor a non-negative integer",
                        show(&v)
                    )
                })?),
            }
        };
        let min_separation = self.f64("env.min_separation")?;
        let placement_redraws = self.uint("env.placement_redraws")?;
        Ok(EnvConfig {
            map_size,
            n_uavs,
            n_terminals,
            terminal_layout,
            coverage_radius,
            sensing_radius,
            comm_range,
            episode_length,
            scenarios,
            dt,
            accel_low,
            accel_high,
            v_max,
            drag,
            connectivity,
            individual_reward,
            group_reward,
            sensed_terminals,
            uav_slots,
            min_separation,
            placement_redraws,
        })
    }
}

/// The values of one row.
#[derive(Debug, Clone, Copy)]
enum Data {
    Terminal([f64; 2]),
    Initial([f64; 4]),
    Uav(u8, [f64; 6]),
    Step(f64, u32, bool, u32),
}

#[derive(Debug, Clone, Copy)]
struct Row {
    /// Position of the row in the canonical order (see [`Layout`]).
    ord: u64,
    line: usize,
    data: Data,
}

/// The canonical row order: terminals, initial UAVs, then per step its step row and UAV rows.
#[derive(Debug, Clone, Copy)]
struct Layout {
    m: u64,
    n: u64,
    steps: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Slot {
    Terminal(u64),
    Initial(u64),
    Step(u64),
    Uav(u64, u64),
}

impl Layout {
    fn total(&self) -> u64 {
        self.m + self.n + self.steps * (self.n + 1)
    }

    fn ord(&self, s: Slot) -> u64 {
        let base = self.m + self.n;
        match s {
            Slot::Terminal(k) => k,
            Slot::Initial(i) => self.m + i,
            Slot::Step(t) => base + (t - 1) * (self.n + 1),
            Slot::Uav(t, i) => base + (t - 1) * (self.n + 1) + 1 + i,
        }
    }

    fn slot(&self, ord: u64) -> Slot {
        if ord < self.m {
            Slot::Terminal(ord)
        } else if ord < self.m + self.n {
            Slot::Initial(ord - self.m)
        } else {
            let r = ord - self.m - self.n;
            let (t, j) = (r / (self.n + 1) + 1, r % (self.n + 1));
            if j == 0 {
                Slot::Step(t)
            } else {
                Slot::Uav(t, j - 1)
            }
        }
    }
}

fn describe(s: Slot) -> String {
    match s {
        Slot::Terminal(k) => format!("the terminal row of terminal {k}"),
        Slot::Initial(i) => format!("the uav row of uav {i} at step 0"),
        Slot::Step(t) => format!("the step row of step {t}"),
        Slot::Uav(t, i) => format!("the uav row of uav {i} at step {t}"),
    }
}

pub(super) fn parse(bytes: &[u8]) -> Parse<Trace> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err("empty file".into());
    }
    let first = bytes.split(|&b| b == b'\n').next().unwrap_or_default();
    let first = first.strip_suffix(b"\r").unwrap_or(first);
    if first != MAGIC.as_bytes() {
        if let Some(v) = first.strip_prefix(b"# sbppo-trace ") {
            return Err(format!(
                "unsupported trace version {} (this build reads v1)",
                show(&String::from_utf8_lossy(v))
            ));
        }
        return Err(format!(
            "not an sbppo trace (the first line must be `{MAGIC}`)"
        ));
    }
    let text = std::str::from_utf8(bytes).map_err(|e| {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        format!("line {line}: not valid UTF-8")
    })?;
    // A last line without a line end is a cut-off line: set it aside.
    let complete = text.rfind('\n').map_or("", |p| &text[..=p]);
    let partial = &text[complete.len()..];
    let n_complete = complete.bytes().filter(|&b| b == b'\n').count();
    let cut = (!partial.trim().is_empty()).then_some(n_complete + 1);

    let mut lines = complete
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l))
        .skip(1);
    let mut header = Header {
        entries: Vec::new(),
    };
    let mut columns_line = None;
    for (no, line) in lines.by_ref() {
        if line.trim().is_empty() {
            continue;
        }
        if let Some(body) = line.strip_prefix('#') {
            let body = body.trim_start();
            if !(body.starts_with("env.") || body.starts_with("meta.")) {
                continue;
            }
            let (key, value) = body
                .split_once('=')
                .ok_or_else(|| format!("line {no}: header line without `=`: {}", show(line)))?;
            let key = key.trim();
            let Some(&key) = KEYS.iter().find(|&&k| k == key) else {
                return Err(format!("line {no}: unknown header key {}", show(key)));
            };
            if let Some(e) = header.entries.iter().find(|e| e.0 == key) {
                return Err(format!(
                    "line {no}: duplicate header key `{key}` (first on line {})",
                    e.2
                ));
            }
            header.entries.push((key, value.to_string(), no, false));
            continue;
        }
        if line != COLUMNS {
            return Err(format!(
                "line {no}: expected the column header `{COLUMNS}`, found {}",
                show(line)
            ));
        }
        columns_line = Some(no);
        break;
    }
    let Some(columns_line) = columns_line else {
        return Err(match cut {
            Some(l) => format!("truncated file: line {l} is cut off, in the header"),
            None => format!(
                "truncated file: it ends in the header at line {n_complete} (no column header)"
            ),
        });
    };
    let meta = header.meta()?;
    let config = header.config()?;
    if let Some(e) = header.entries.iter().find(|e| !e.3) {
        return Err(format!(
            "line {}: header key `{}` does not apply to this configuration",
            e.2, e.0
        ));
    }
    config.validate().map_err(|e| {
        // Config errors name the field as `env.<field>`, which is also its header key.
        let line = match &e {
            Error::Config { field, .. } => {
                header.entries.iter().find(|h| h.0 == *field).map(|h| h.2)
            }
            _ => None,
        };
        format!("line {}: {e}", line.unwrap_or(columns_line))
    })?;
    let layout = Layout {
        m: config.n_terminals as u64,
        n: config.n_uavs as u64,
        steps: config.episode_length as u64,
    };

    let mut rows = Vec::new();
    for (no, line) in lines {
        if line.trim().is_empty() || line.starts_with('#') {
            continue;
        }
        rows.push(parse_row(line, no, &config, &layout)?);
    }
    rows.sort_by_key(|r| r.ord);
    assemble(config, meta, &layout, &rows, cut)
}

fn parse_row(line: &str, no: usize, cfg: &EnvConfig, layout: &Layout) -> Parse<Row> {
    let mut f = [""; N_COLS];
    let mut count = 0;
    for part in line.split(',') {
        if count < N_COLS {
            f[count] = part;
        }
        count += 1;
    }
    if count != N_COLS {
        return Err(format!(
            "line {no}: {count} fields, the table has {N_COLS} columns"
        ));
    }
    let int = |c: usize| -> Parse<u64> {
        if f[c].is_empty() {
            return Err(format!("line {no}: the `{}` field is empty", COL_NAMES[c]));
        }
        f[c].parse::<u64>().map_err(|_| {
            format!(
                "line {no}: `{}` {} is not a non-negative integer",
                COL_NAMES[c],
                show(f[c])
            )
        })
    };
    let kind = f[0];
    let (step, id) = (int(1)?, if f[2].is_empty() { None } else { Some(int(2)?) });
    let what = match (kind, id) {
        ("terminal", Some(k)) => format!("terminal {k}"),
        ("uav", Some(i)) => format!("uav {i} at step {step}"),
        ("step", None) => format!("step {step}"),
        ("terminal" | "uav", None) => {
            return Err(format!("line {no}: the `id` field is empty"));
        }
        ("step", Some(_)) => {
            return Err(format!(
                "line {no}: the `id` field must be empty in a step row"
            ));
        }
        _ => return Err(format!("line {no}: unknown row kind {}", show(kind))),
    };
    let num = |c: usize| -> Parse<f64> {
        if f[c].is_empty() {
            return Err(format!(
                "line {no}: {what}: the `{}` field is empty",
                COL_NAMES[c]
            ));
        }
        match f[c].parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            Ok(_) => Err(format!(
                "line {no}: {what}: `{}` {} is not finite",
                COL_NAMES[c], f[c]
            )),
            Err(_) => Err(format!(
                "line {no}: {what}: `{}` {} is not a number",
                COL_NAMES[c],
                show(f[c])
            )),
        }
    };
    let only = |used: &[usize]| -> Parse<()> {
        match (3..N_COLS).find(|c| !used.contains(c) && !f[*c].is_empty()) {
            Some(c) => Err(format!(
                "line {no}: {what}: the `{}` field must be empty in this row",
                COL_NAMES[c]
            )),
            None => Ok(()),
        }
    };
    let map = cfg.map_size;
    let point = |cx: usize, cy: usize| -> Parse<[f64; 2]> {
        let p = [num(cx)?, num(cy)?];
        if on_map(map, p) {
            Ok(p)
        } else {
            Err(format!(
                "line {no}: {what}: position {} is off the map [0, {map}]",
                fmt_point(p)
            ))
        }
    };
    let (slot, data) = match kind {
        "terminal" => {
            let k = id.unwrap_or_default();
            if step != 0 {
                return Err(format!("line {no}: {what}: terminal rows have step 0"));
            }
            if k >= layout.m {
                return Err(format!(
                    "line {no}: terminal id {k} is not in 0..{}",
                    layout.m
                ));
            }
            only(&[C_X, C_Y])?;
            (Slot::Terminal(k), Data::Terminal(point(C_X, C_Y)?))
        }
        "uav" => {
            let i = id.unwrap_or_default();
            if i >= layout.n {
                return Err(format!("line {no}: uav id {i} is not in 0..{}", layout.n));
            }
            if step > layout.steps {
                return Err(format!(
                    "line {no}: {what}: step {step} is beyond the episode length {}",
                    layout.steps
                ));
            }
            let p = point(C_X, C_Y)?;
            let (vx, vy) = (num(C_VX)?, num(C_VY)?);
            if step == 0 {
                only(&[C_X, C_Y, C_VX, C_VY])?;
                (Slot::Initial(i), Data::Initial([p[0], p[1], vx, vy]))
            } else {
                only(&[C_ACTION, C_X, C_Y, C_VX, C_VY, C_REWARD, C_ENERGY])?;
                let a = int(C_ACTION)?;
                if a >= N_ACTIONS as u64 {
                    return Err(format!(
                        "line {no}: {what}: action {a} is not in 0..{N_ACTIONS}"
                    ));
                }
                let v = [p[0], p[1], vx, vy, num(C_REWARD)?, num(C_ENERGY)?];
                (Slot::Uav(step, i), Data::Uav(a as u8, v))
            }
        }
        _ => {
            if step == 0 || step > layout.steps {
                return Err(format!(
                    "line {no}: step rows have steps 1..={}, found {step}",
                    layout.steps
                ));
            }
            only(&[C_COVERAGE, C_COVERED, C_CONNECTED, C_INTERVENTIONS])?;
            let coverage = num(C_COVERAGE)?;
            if !(0.0..=1.0).contains(&coverage) {
                return Err(format!(
                    "line {no}: {what}: coverage {coverage} is not in [0, 1]"
                ));
            }
            let covered = int(C_COVERED)?;
            if covered > layout.m {
                return Err(format!(
                    "line {no}: {what}: {covered} covered terminals of {}",
                    layout.m
                ));
            }
            let connected = match f[C_CONNECTED] {
                "0" => false,
                "1" => true,
                s => {
                    return Err(format!(
                        "line {no}: {what}: connected {} is not 0 or 1",
                        show(s)
                    ));
                }
            };
            let interventions = int(C_INTERVENTIONS)?;
            if interventions > layout.n {
                return Err(format!(
                    "line {no}: {what}: {interventions} interventions for {} UAVs",
                    layout.n
                ));
            }
            (
                Slot::Step(step),
                Data::Step(coverage, covered as u32, connected, interventions as u32),
            )
        }
    };
    Ok(Row {
        ord: layout.ord(slot),
        line: no,
        data,
    })
}

/// Builds the trace from rows sorted in canonical order, naming the first duplicate or missing
/// row, or where a truncated file ends.
fn assemble(
    config: EnvConfig,
    meta: TraceMeta,
    layout: &Layout,
    rows: &[Row],
    cut: Option<usize>,
) -> Parse<Trace> {
    let n = config.n_uavs;
    let mut trace = Trace {
        meta,
        terminals: Vec::new(),
        initial_positions: Vec::new(),
        initial_velocities: Vec::new(),
        steps: Vec::new(),
        config,
    };
    let mut expected = 0u64;
    let mut prev_line = 0;
    for r in rows {
        if r.ord < expected {
            return Err(format!(
                "line {}: duplicate row: {} is also on line {prev_line}",
                r.line,
                describe(layout.slot(r.ord))
            ));
        }
        if r.ord > expected {
            return Err(format!(
                "missing row: {} (line {} holds the next row)",
                describe(layout.slot(expected)),
                r.line
            ));
        }
        match r.data {
            Data::Terminal(p) => trace.terminals.push(p),
            Data::Initial([x, y, vx, vy]) => {
                trace.initial_positions.push([x, y]);
                trace.initial_velocities.push([vx, vy]);
            }
            Data::Step(coverage, covered, connected, interventions) => {
                trace.steps.push(TraceStep {
                    actions: Vec::with_capacity(n),
                    positions: Vec::with_capacity(n),
                    velocities: Vec::with_capacity(n),
                    rewards: Vec::with_capacity(n),
                    energy: Vec::with_capacity(n),
                    coverage,
                    covered: covered as usize,
                    connected,
                    interventions: interventions as usize,
                });
            }
            Data::Uav(a, [x, y, vx, vy, reward, energy]) => {
                // Canonical order puts the step row first, so the step exists.
                if let Some(s) = trace.steps.last_mut() {
                    s.actions.push(usize::from(a));
                    s.positions.push([x, y]);
                    s.velocities.push([vx, vy]);
                    s.rewards.push(reward);
                    s.energy.push(energy);
                }
            }
        }
        prev_line = r.line;
        expected += 1;
    }
    let total = layout.total();
    let cut_note = cut
        .map(|l| format!("; line {l} is cut off"))
        .unwrap_or_default();
    if expected < total {
        let len = layout.steps;
        let at = match layout.slot(expected) {
            Slot::Terminal(k) => {
                format!("ends in the terminal rows ({k} of {} present)", layout.m)
            }
            Slot::Initial(i) => {
                format!("ends in step 0 ({i} of {} uav rows present)", layout.n)
            }
            Slot::Step(t) => format!("ends after step {} of {len}", t - 1),
            Slot::Uav(t, i) => {
                format!(
                    "ends in step {t} of {len} ({i} of {} uav rows present)",
                    layout.n
                )
            }
        };
        return Err(format!("truncated file: the table {at}{cut_note}"));
    }
    if let Some(l) = cut {
        return Err(format!("truncated file: line {l} is cut off (no line end)"));
    }
    trace.validate().map_err(|e| match e {
        Error::Trace(m) => m,
        e => e.to_string(),
    })?;
    Ok(trace)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::escape;

    #[test]
    fn escape_round_trips() {
        for s in ["random", "a\\b", "x\ny\r\u{1}z", "ckpt:/tmp/ü.bin", ""] {
            assert_eq!(unescape(&escape(s)).unwrap(), s);
            assert!(!escape(s).contains('\n'));
        }
        assert!(unescape("\\q").is_err());
        assert!(unescape("\\u{zz}").is_err());
        assert!(unescape("\\u{110000}").is_err());
    }

    #[test]
    fn layout_ord_and_slot_are_inverse() {
        let l = Layout {
            m: 5,
            n: 3,
            steps: 4,
        };
        for ord in 0..l.total() {
            assert_eq!(l.ord(l.slot(ord)), ord);
        }
        assert_eq!(l.slot(5), Slot::Initial(0));
        assert_eq!(l.slot(8), Slot::Step(1));
        assert_eq!(l.slot(9), Slot::Uav(1, 0));
    }
}
