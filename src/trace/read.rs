//! Reading version-3 trace CSV (see the module docs of [`crate::trace`]): the header (through
//! [`Pairs`]), the rows, and the checks that name every problem with its line.

use super::{
    COLUMNS, DIGEST, ENV, FileDigest, MAGIC, META, Trace, TraceMeta, TraceStep, check_swarm,
    off_map, show,
};
use crate::env::{EnvConfig, N_ACTIONS, RewardTerms};
use crate::error::Error;
use crate::flat::{Pairs, keys};

type Parse<T> = std::result::Result<T, String>;

/// Columns of the table, by index into [`COLUMNS`].
const N_COLS: usize = {
    let (b, mut k, mut commas) = (COLUMNS.as_bytes(), 0, 0);
    while k < b.len() {
        commas += (b[k] == b',') as usize;
        k += 1;
    }
    commas + 1
};
const C_KIND: usize = 0;
const C_STEP: usize = 1;
const C_ID: usize = 2;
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
const C_OBSERVATIONS: usize = 14;
const C_UNDONE: usize = 15;
const C_INDIVIDUAL: usize = 16;
const C_GROUP: usize = 17;
const C_LINK: usize = 18;
const C_COMPONENT: usize = 19;

fn column(c: usize) -> &'static str {
    COLUMNS.split(',').nth(c).unwrap_or("?")
}

pub(super) fn parse(bytes: &[u8]) -> Parse<Trace> {
    let text = decode(bytes)?;
    // A last line without a line end is a cut-off line: set it aside.
    let complete = text.rfind('\n').map_or("", |p| &text[..=p]);
    let n_complete = complete.bytes().filter(|&b| b == b'\n').count();
    let cut = (!text[complete.len()..].trim().is_empty()).then_some(n_complete + 1);
    let file_digest = file_digest(complete);
    let mut lines = complete
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l))
        .skip(1);
    let (mut header, columns_line) = match read_header(&mut lines)? {
        (header, Some(line)) => (header, line),
        (_, None) => {
            return Err(match cut {
                Some(l) => format!("truncated file: line {l} is cut off, in the header"),
                None => format!(
                    "truncated file: it ends in the header at line {n_complete} (no column header)"
                ),
            });
        }
    };
    let meta: TraceMeta = header.read(META).map_err(|e| e.0)?;
    let config: EnvConfig = header.read(ENV).map_err(|e| e.0)?;
    header.all_used().map_err(|e| e.0)?;
    config.validate().map_err(|e| {
        // Config errors name the field as `env.<field>`, which is also its header key.
        let line = match &e {
            Error::Config { field, .. } => header.entry(field).and_then(|h| h.line),
            _ => None,
        };
        format!("line {}: {e}", line.unwrap_or(columns_line))
    })?;
    let layout = Layout::of(&config);
    let mut rows = lines
        .filter(|(_, l)| !(l.trim().is_empty() || l.starts_with('#')))
        .map(|(no, l)| parse_row(l, no, &config, &layout))
        .collect::<Parse<Vec<Row>>>()?;
    rows.sort_by_key(|r| r.ord);
    let mut trace = assemble(config, meta, &layout, &rows, cut)?;
    trace.file_digest = file_digest;
    Ok(trace)
}

/// Checks the last line of `complete` (the text up to its last line end) against the digest of
/// every byte before it.
fn file_digest(complete: &str) -> FileDigest {
    let body = complete.strip_suffix('\n').unwrap_or(complete);
    let start = body.rfind('\n').map_or(0, |p| p + 1);
    let digest = body[start..]
        .trim_end_matches('\r')
        .strip_prefix(DIGEST)
        .filter(|h| h.len() == 16)
        .and_then(|h| u64::from_str_radix(h, 16).ok());
    match digest {
        None => FileDigest::Missing,
        Some(d) if d == crate::checkpoint::fnv1a(&complete.as_bytes()[..start]) => {
            FileDigest::Matches
        }
        Some(_) => FileDigest::Differs,
    }
}

/// The text of a trace file: without a byte-order mark, starting with the magic line, UTF-8.
fn decode(bytes: &[u8]) -> Parse<&str> {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    if bytes.iter().all(u8::is_ascii_whitespace) {
        return Err("empty file".into());
    }
    let first = bytes.split(|&b| b == b'\n').next().unwrap_or_default();
    let first = first.strip_suffix(b"\r").unwrap_or(first);
    if first != MAGIC.as_bytes() {
        if let Some(v) = first.strip_prefix(b"# sbppo-trace ") {
            return Err(format!(
                "unsupported trace version {} (this build reads {})",
                show(&String::from_utf8_lossy(v)),
                MAGIC.trim_start_matches("# sbppo-trace ")
            ));
        }
        return Err(format!(
            "not an sbppo trace (the first line must be `{MAGIC}`)"
        ));
    }
    std::str::from_utf8(bytes).map_err(|e| {
        let line = 1 + bytes[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count();
        format!("line {line}: not valid UTF-8")
    })
}

/// The `# key=value` lines up to the column header, and the column header's line (`None` if
/// the file ends before it).
fn read_header<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
) -> Parse<(Pairs, Option<usize>)> {
    let known = [keys::<TraceMeta>(META), keys::<EnvConfig>(ENV)].concat();
    let mut header = Pairs::default();
    for (no, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let Some(body) = line.strip_prefix('#') else {
            if line != COLUMNS {
                return Err(format!(
                    "line {no}: expected the column header `{COLUMNS}`, found {}",
                    show(line)
                ));
            }
            return Ok((header, Some(no)));
        };
        let body = body.trim_start();
        if !(body.starts_with("env.") || body.starts_with("meta.")) {
            continue;
        }
        let (key, value) = body
            .split_once('=')
            .ok_or_else(|| format!("line {no}: header line without `=`: {}", show(line)))?;
        let key = key.trim();
        if !known.iter().any(|k| k == key) {
            return Err(format!("line {no}: unknown header key {}", show(key)));
        }
        header.push(key, value, Some(no)).map_err(|e| e.0)?;
    }
    Ok((header, None))
}

/// The values of one row.
#[derive(Debug, Clone, Copy)]
enum Data {
    Terminal([f64; 2]),
    Initial([f64; 4]),
    Uav(u8, [f64; 6], Explained),
    Step(f64, u32, bool, u32, u64),
}

/// What a uav row of a step adds to explain its reward: undone, the terms, the component.
#[derive(Debug, Clone, Copy)]
struct Explained {
    undone: bool,
    terms: RewardTerms,
    component: u32,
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
    fn of(cfg: &EnvConfig) -> Layout {
        Layout {
            m: cfg.n_terminals as u64,
            n: cfg.n_uavs as u64,
            steps: cfg.episode_length as u64,
        }
    }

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

/// The fields of one table line, with its line number and, once known, what the row
/// describes (e.g. `uav 3 at step 5`), both named in every error.
struct Cells<'a> {
    f: [&'a str; N_COLS],
    no: usize,
    what: String,
}

impl<'a> Cells<'a> {
    fn split(line: &'a str, no: usize) -> Parse<Self> {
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
        Ok(Cells {
            f,
            no,
            what: String::new(),
        })
    }

    /// An error about this row.
    fn err(&self, msg: impl std::fmt::Display) -> String {
        format!("line {}: {}: {msg}", self.no, self.what)
    }

    fn int(&self, c: usize) -> Parse<u64> {
        let (no, v) = (self.no, self.f[c]);
        if v.is_empty() {
            return Err(format!("line {no}: the `{}` field is empty", column(c)));
        }
        v.parse::<u64>().map_err(|_| {
            format!(
                "line {no}: `{}` {} is not a non-negative integer",
                column(c),
                show(v)
            )
        })
    }

    fn num(&self, c: usize) -> Parse<f64> {
        let v = self.f[c];
        if v.is_empty() {
            return Err(self.err(format!("the `{}` field is empty", column(c))));
        }
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            Ok(_) => Err(self.err(format!("`{}` {v} is not finite", column(c)))),
            Err(_) => Err(self.err(format!("`{}` {} is not a number", column(c), show(v)))),
        }
    }

    /// Checks that every field past `id` other than `used` is empty.
    fn only(&self, used: &[usize]) -> Parse<()> {
        match (C_ACTION..N_COLS).find(|c| !used.contains(c) && !self.f[*c].is_empty()) {
            Some(c) => Err(self.err(format!(
                "the `{}` field must be empty in this row",
                column(c)
            ))),
            None => Ok(()),
        }
    }

    /// The `x`, `y` position, on the map.
    fn point(&self, map: f64) -> Parse<[f64; 2]> {
        let p = [self.num(C_X)?, self.num(C_Y)?];
        match off_map(map, p) {
            Some(m) => Err(self.err(format!("position {m}"))),
            None => Ok(p),
        }
    }
}

fn parse_row(line: &str, no: usize, cfg: &EnvConfig, layout: &Layout) -> Parse<Row> {
    let map = cfg.map_size;
    let mut cells = Cells::split(line, no)?;
    let step = cells.int(C_STEP)?;
    let id = match cells.f[C_ID] {
        "" => None,
        _ => Some(cells.int(C_ID)?),
    };
    let kind = cells.f[C_KIND];
    cells.what = match (kind, id) {
        ("terminal", Some(k)) => format!("terminal {k}"),
        ("uav", Some(i)) => format!("uav {i} at step {step}"),
        ("step", None) => format!("step {step}"),
        ("terminal" | "uav", None) => return Err(format!("line {no}: the `id` field is empty")),
        ("step", Some(_)) => {
            return Err(format!(
                "line {no}: the `id` field must be empty in a step row"
            ));
        }
        _ => return Err(format!("line {no}: unknown row kind {}", show(kind))),
    };
    let (slot, data) = match (kind, id) {
        ("terminal", Some(k)) => terminal_row(&cells, step, k, map, layout)?,
        ("uav", Some(i)) => uav_row(&cells, step, i, map, layout)?,
        _ => step_row(&cells, step, cfg)?,
    };
    Ok(Row {
        ord: layout.ord(slot),
        line: no,
        data,
    })
}

fn terminal_row(c: &Cells, step: u64, k: u64, map: f64, layout: &Layout) -> Parse<(Slot, Data)> {
    if step != 0 {
        return Err(c.err("terminal rows have step 0"));
    }
    if k >= layout.m {
        return Err(format!(
            "line {}: terminal id {k} is not in 0..{}",
            c.no, layout.m
        ));
    }
    c.only(&[C_X, C_Y])?;
    Ok((Slot::Terminal(k), Data::Terminal(c.point(map)?)))
}

fn uav_row(c: &Cells, step: u64, i: u64, map: f64, layout: &Layout) -> Parse<(Slot, Data)> {
    if i >= layout.n {
        return Err(format!(
            "line {}: uav id {i} is not in 0..{}",
            c.no, layout.n
        ));
    }
    if step > layout.steps {
        return Err(c.err(format!(
            "step {step} is beyond the episode length {}",
            layout.steps
        )));
    }
    let p = c.point(map)?;
    let (vx, vy) = (c.num(C_VX)?, c.num(C_VY)?);
    if step == 0 {
        c.only(&[C_X, C_Y, C_VX, C_VY])?;
        return Ok((Slot::Initial(i), Data::Initial([p[0], p[1], vx, vy])));
    }
    c.only(&[
        C_ACTION,
        C_X,
        C_Y,
        C_VX,
        C_VY,
        C_REWARD,
        C_ENERGY,
        C_UNDONE,
        C_INDIVIDUAL,
        C_GROUP,
        C_LINK,
        C_COMPONENT,
    ])?;
    let a = c.int(C_ACTION)?;
    if a >= N_ACTIONS as u64 {
        return Err(c.err(format!("action {a} is not in 0..{N_ACTIONS}")));
    }
    let v = [p[0], p[1], vx, vy, c.num(C_REWARD)?, c.num(C_ENERGY)?];
    let undone = match c.f[C_UNDONE] {
        "0" => false,
        "1" => true,
        s => return Err(c.err(format!("undone {} is not 0 or 1", show(s)))),
    };
    let component = c.int(C_COMPONENT)?;
    if component >= layout.n {
        return Err(c.err(format!("component {component} is not in 0..{}", layout.n)));
    }
    let terms = RewardTerms {
        individual: c.num(C_INDIVIDUAL)?,
        group: c.num(C_GROUP)?,
        link: c.num(C_LINK)?,
    };
    let explained = Explained {
        undone,
        terms,
        component: component as u32,
    };
    Ok((Slot::Uav(step, i), Data::Uav(a as u8, v, explained)))
}

fn step_row(c: &Cells, step: u64, cfg: &EnvConfig) -> Parse<(Slot, Data)> {
    if step == 0 || step > cfg.episode_length as u64 {
        return Err(format!(
            "line {}: step rows have steps 1..={}, found {step}",
            c.no, cfg.episode_length
        ));
    }
    c.only(&[
        C_COVERAGE,
        C_COVERED,
        C_CONNECTED,
        C_INTERVENTIONS,
        C_OBSERVATIONS,
    ])?;
    let coverage = c.num(C_COVERAGE)?;
    let covered = c.int(C_COVERED)? as usize;
    let connected = match c.f[C_CONNECTED] {
        "0" => false,
        "1" => true,
        s => return Err(c.err(format!("connected {} is not 0 or 1", show(s)))),
    };
    let interventions = c.int(C_INTERVENTIONS)? as usize;
    check_swarm(cfg, coverage, covered, interventions).map_err(|e| c.err(e))?;
    let o = c.f[C_OBSERVATIONS];
    let observations = (o.len() == 16)
        .then(|| u64::from_str_radix(o, 16).ok())
        .flatten()
        .ok_or_else(|| c.err(format!("observations {} is not 16 hex digits", show(o))))?;
    let data = Data::Step(
        coverage,
        covered as u32,
        connected,
        interventions as u32,
        observations,
    );
    Ok((Slot::Step(step), data))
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
        file_digest: FileDigest::Missing,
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
        add_row(&mut trace, r.data, n);
        prev_line = r.line;
        expected += 1;
    }
    if expected < layout.total() {
        let cut_note = cut
            .map(|l| format!("; line {l} is cut off"))
            .unwrap_or_default();
        let at = ends_at(layout, layout.slot(expected));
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

/// Appends the next row in canonical order.
fn add_row(trace: &mut Trace, data: Data, n: usize) {
    match data {
        Data::Terminal(p) => trace.terminals.push(p),
        Data::Initial([x, y, vx, vy]) => {
            trace.initial_positions.push([x, y]);
            trace.initial_velocities.push([vx, vy]);
        }
        Data::Step(coverage, covered, connected, interventions, observations) => {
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
                observations,
                undone: Vec::with_capacity(n),
                terms: Vec::with_capacity(n),
                components: Vec::with_capacity(n),
            });
        }
        Data::Uav(a, [x, y, vx, vy, reward, energy], e) => {
            // Canonical order puts the step row first, so the step exists.
            if let Some(s) = trace.steps.last_mut() {
                s.actions.push(usize::from(a));
                s.positions.push([x, y]);
                s.velocities.push([vx, vy]);
                s.rewards.push(reward);
                s.energy.push(energy);
                s.undone.push(e.undone);
                s.terms.push(e.terms);
                s.components.push(e.component);
            }
        }
    }
}

/// Where a table that stops before `next` ends.
fn ends_at(layout: &Layout, next: Slot) -> String {
    let (m, n, len) = (layout.m, layout.n, layout.steps);
    match next {
        Slot::Terminal(k) => format!("ends in the terminal rows ({k} of {m} present)"),
        Slot::Initial(i) => format!("ends in step 0 ({i} of {n} uav rows present)"),
        Slot::Step(t) => format!("ends after step {} of {len}", t - 1),
        Slot::Uav(t, i) => format!("ends in step {t} of {len} ({i} of {n} uav rows present)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn columns_are_twenty() {
        assert_eq!(N_COLS, 20);
        assert_eq!(column(C_UNDONE), "undone");
        assert_eq!(column(C_COMPONENT), "component");
        assert_eq!(column(C_INTERVENTIONS), "interventions");
        assert_eq!(column(C_OBSERVATIONS), "observations");
        assert_eq!(column(C_ACTION), "action");
    }
}
