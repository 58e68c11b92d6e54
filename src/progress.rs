//! A progress line for long jobs: done/total, rate, ETA and a caller's note. On a terminal it is
//! an [`indicatif`] bar; otherwise (the log file of a background job, where indicatif draws
//! nothing) a plain line at most every `log_every` seconds, which `tail -f` shows.

use std::io::{IsTerminal, Write};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Progress of a job of known size.
pub struct Progress {
    what: String,
    total: u64,
    done: u64,
    /// Work already done when this run started (a resumed job): not counted in the rate.
    resumed: u64,
    start: Instant,
    last_print: Option<Instant>,
    /// The terminal's bar, `None` when stderr is not a terminal.
    bar: Option<ProgressBar>,
    log_every: f64,
}

/// `h:mm:ss` or `m:ss`.
pub fn format_duration(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

impl Progress {
    /// A job of `total` units of `what`, `resumed` of which were done by an earlier run.
    pub fn new(what: &str, total: u64, resumed: u64) -> Self {
        Progress {
            what: what.into(),
            total,
            done: resumed,
            resumed,
            start: Instant::now(),
            last_print: None,
            bar: std::io::stderr().is_terminal().then(|| {
                let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(5));
                bar.set_style(
                    ProgressStyle::with_template(
                        "{prefix} {bar:30} {pos}/{len} ({percent} %) {per_sec}, elapsed {elapsed}, ETA {eta}  {msg}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
                );
                bar.set_prefix(what.to_string());
                bar.set_position(resumed);
                // The rate and ETA count this run's work only.
                bar.reset_eta();
                bar
            }),
            log_every: 10.0,
        }
    }

    /// Units done per second in this run.
    pub fn rate(&self) -> f64 {
        (self.done - self.resumed) as f64 / self.start.elapsed().as_secs_f64().max(1e-9)
    }

    /// Seconds since this run started.
    pub fn elapsed(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Records `n` more units done and redraws (rate-limited) with `note`.
    pub fn advance(&mut self, n: u64, note: &str) {
        self.done += n;
        if let Some(bar) = &self.bar {
            bar.set_message(note.to_string());
            bar.set_position(self.done);
            if self.done >= self.total {
                bar.finish();
            }
            return;
        }
        let now = Instant::now();
        let due = self.last_print.is_none_or(|t| now.duration_since(t).as_secs_f64() >= self.log_every);
        if due || self.done >= self.total {
            self.last_print = Some(now);
            self.print(note);
        }
    }

    /// The log line.
    fn print(&self, note: &str) {
        let rate = self.rate();
        let eta = if rate > 0.0 { (self.total - self.done.min(self.total)) as f64 / rate } else { f64::INFINITY };
        let pct = 100.0 * self.done as f64 / self.total.max(1) as f64;
        let line = format!(
            "{} {}/{} ({pct:.1} %) {rate:.2}/s, elapsed {}, ETA {}  {note}",
            self.what,
            self.done,
            self.total,
            format_duration(self.elapsed()),
            format_duration(eta)
        );
        let mut err = std::io::stderr().lock();
        let _ = writeln!(err, "{line}");
        let _ = err.flush();
    }
}
