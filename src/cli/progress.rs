//! Watching training: on a terminal, a bar that is right from the first instant (its length and,
//! after a resume, its position are known before the first iteration ends) with reward,
//! coverage, connectivity, samples per second and the time left, in 80 columns; without one
//! (`nohup`, a batch log), a plain line every `--log-every` iterations. Both go to stderr,
//! which leaves stdout to the results.
//!
//! The rate and the time left count only this process's iterations, so that a resumed run's
//! estimate is not skewed by the iterations it starts with.
//!
//! Ctrl-C ([`catch_interrupts`]) asks the training to stop after the iteration under way (it
//! then writes a checkpoint); a second Ctrl-C quits at once, which loses at most what the last
//! checkpoint does not hold.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Makes Ctrl-C a request to stop (see [`interrupted`]); a second one exits with status 130.
pub fn catch_interrupts() {
    // Without a handler (it fails only if one is set already), Ctrl-C kills at once, which a
    // run survives too.
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\nstopping after this iteration (Ctrl-C again to quit at once)");
    });
}

/// Whether Ctrl-C asked to stop.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// Ends the process after a stop that Ctrl-C asked for: `message` (where the work stands and
/// how to continue) on stderr, exit status 130 as a shell gives a process ended by SIGINT.
pub fn exit_interrupted(message: &str) -> ! {
    eprintln!("{message}");
    std::process::exit(130)
}

/// The metrics an update shows.
#[derive(Debug, Clone, Copy)]
pub struct Shown {
    /// Episode reward.
    pub reward: f64,
    /// Coverage index.
    pub coverage: f64,
    /// Connectivity rate.
    pub connectivity: f64,
}

/// Progress over `total` iterations (or episodes).
pub struct Progress {
    bar: Option<ProgressBar>,
    total: u64,
    /// What is counted: `iteration` or `episode`.
    unit: &'static str,
    /// Where this process started, and when.
    first: u64,
    started: Instant,
    /// Agent samples one iteration collects.
    samples: u64,
    log_every: Option<u64>,
    state: Mutex<State>,
}

struct State {
    pos: u64,
    last_logged: u64,
}

/// The bar's own columns, brackets included (with the text, a line fits in 80 columns; see the
/// tests).
const BAR: usize = 12;

impl Progress {
    /// Progress from `pos` of `total` `unit`s (`iteration`, `episode`), each of `samples`
    /// agent samples; a bar when stderr is a terminal, else a line every `log_every` units (if
    /// given) and at the end.
    pub fn new(
        unit: &'static str,
        pos: u64,
        total: u64,
        samples: u64,
        log_every: Option<u64>,
    ) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::new(total.max(1)).with_position(pos);
            bar.set_style(
                // The brackets show the bar's extent while it is still empty.
                ProgressStyle::with_template(&format!("[{{bar:{}}}] {{msg}}", BAR - 2))
                    .expect("static template")
                    .progress_chars("=> "),
            );
            bar.enable_steady_tick(Duration::from_millis(500));
            bar
        });
        let p = Progress {
            bar,
            total,
            unit,
            first: pos,
            started: Instant::now(),
            samples,
            log_every: log_every.map(|k| k.max(1)),
            state: Mutex::new(State {
                pos,
                last_logged: pos,
            }),
        };
        if let Some(bar) = &p.bar {
            bar.set_message(format!("{pos}/{total} waiting for the first {unit}"));
        }
        p
    }

    /// Units done so far.
    pub fn position(&self) -> u64 {
        self.lock().pos
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// `done` more iterations, the last showing `shown`.
    pub fn advance(&self, done: u64, shown: Shown) {
        let mut st = self.lock();
        st.pos += done;
        let line = self.line(st.pos, Some(shown));
        match &self.bar {
            Some(bar) => {
                bar.set_position(st.pos);
                bar.set_message(line);
            }
            None => {
                if let Some(k) = self.log_every
                    && (st.pos / k > st.last_logged / k || st.pos == self.total)
                {
                    st.last_logged = st.pos;
                    eprintln!("{}", self.plain(st.pos, shown));
                }
            }
        }
    }

    /// A line above the bar (or a line of the log).
    pub fn println(&self, text: &str) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => eprintln!("{text}"),
        }
    }

    /// Clears the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }

    /// Wall time since this process started.
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }

    /// Units per second of this process, once known.
    fn rate(&self, pos: u64) -> Option<f64> {
        let secs = self.started.elapsed().as_secs_f64();
        let done = pos.saturating_sub(self.first);
        (secs > 0.0 && done > 0).then(|| done as f64 / secs)
    }

    /// The bar's text: `pos/total`, the metrics, samples per second and the time left.
    fn line(&self, pos: u64, shown: Option<Shown>) -> String {
        status_line(pos, self.total, shown, self.rate(pos), self.samples)
    }

    /// A log line without a terminal, where width is no constraint: the same with its units
    /// and the time elapsed.
    fn plain(&self, pos: u64, shown: Shown) -> String {
        plain_line(
            self.unit,
            pos,
            self.total,
            shown,
            self.rate(pos),
            self.samples,
            self.started.elapsed().as_secs_f64(),
        )
    }
}

/// The text of a log line: `pos/total units`, the time elapsed, the metrics, agent samples per
/// second and the time left at `rate` units per second (while known).
pub fn plain_line(
    unit: &str,
    pos: u64,
    total: u64,
    m: Shown,
    rate: Option<f64>,
    samples: u64,
    elapsed: f64,
) -> String {
    let mut s = format!(
        "{pos}/{total} {unit}s, {} elapsed: reward {}, coverage {:.3}, connectivity {:.2}",
        duration(elapsed),
        reward(m.reward),
        m.coverage,
        m.connectivity
    );
    if let Some(r) = rate {
        s.push_str(&format!(
            ", {} samples/s, eta {}",
            si(r * samples as f64),
            duration(total.saturating_sub(pos) as f64 / r)
        ));
    }
    s
}

/// An episode reward in a few columns.
fn reward(x: f64) -> String {
    if x.abs() < 1e4 {
        format!("{x:.1}")
    } else {
        format!("{x:.1e}")
    }
}

/// The text of an update: `pos/total`, then the metrics, samples per second and the time left
/// at `rate` iterations per second (while known).
pub fn status_line(
    pos: u64,
    total: u64,
    shown: Option<Shown>,
    rate: Option<f64>,
    samples: u64,
) -> String {
    let mut s = format!("{pos}/{total}");
    if let Some(m) = shown {
        s.push_str(&format!(
            " reward {} cov {:.3} conn {:.2}",
            reward(m.reward),
            m.coverage,
            m.connectivity
        ));
    }
    if let Some(r) = rate {
        s.push_str(&format!(
            " {}/s eta {}",
            si(r * samples as f64),
            duration(total.saturating_sub(pos) as f64 / r)
        ));
    }
    s
}

/// `x` with a k or M suffix, three significant digits at most.
fn si(x: f64) -> String {
    match x {
        x if x >= 1e9 => format!("{x:.1e}"),
        x if x >= 1e6 => format!("{:.1}M", x / 1e6),
        x if x >= 1e4 => format!("{:.0}k", x / 1e3),
        x if x >= 1e3 => format!("{:.1}k", x / 1e3),
        x => format!("{x:.0}"),
    }
}

/// A duration as `1h02m`, `3m05s` or `12s`.
pub fn duration(secs: f64) -> String {
    let s = if secs.is_finite() {
        secs.round().clamp(0.0, 1e9) as u64
    } else {
        0
    };
    match s {
        s if s >= 3600 => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
        s if s >= 60 => format!("{}m{:02}s", s / 60, s % 60),
        s => format!("{s}s"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns a line may take.
    const WIDTH: usize = 80;

    #[test]
    fn the_widest_line_fits_in_80_columns_with_the_bar() {
        let worst = Shown {
            reward: -9999.9,
            coverage: 0.123,
            connectivity: 0.99,
        };
        let line = status_line(9_999_999, 10_000_000, Some(worst), Some(1e-6), 5_000);
        assert!(
            BAR + 1 + line.len() <= WIDTH,
            "{} columns: {line}",
            BAR + 1 + line.len()
        );
        let huge = Shown {
            reward: -1.5e12,
            ..worst
        };
        let line = status_line(9_999_999, 10_000_000, Some(huge), Some(1e9), 5_000_000);
        assert!(BAR + 1 + line.len() <= WIDTH, "{line}");
        assert_eq!(status_line(0, 30, None, None, 5000), "0/30");
        assert_eq!(duration(3725.0), "1h02m");
        assert_eq!(duration(185.0), "3m05s");
        assert_eq!(si(58_234.0), "58k");
        let plain = plain_line("iteration", 20, 50, worst, Some(0.5), 5_000, 65.0);
        assert_eq!(
            plain,
            "20/50 iterations, 1m05s elapsed: reward -9999.9, coverage 0.123, connectivity \
             0.99, 2.5k samples/s, eta 1m00s"
        );
    }
}
