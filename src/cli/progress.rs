//! Progress of long commands on standard error (indicatif): one bar per solve phase, or a
//! spinner with the latest message. Off when standard error is not a terminal (logs and
//! pipes stay clean) or with `--quiet`; the commands' results on standard output never
//! mix with it.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

use crate::service::solve::Phase;

/// Progress shown on standard error, or nothing.
pub struct Progress {
    bar: Option<ProgressBar>,
    phase: Mutex<Option<Phase>>,
}

impl Progress {
    /// Progress on standard error unless `quiet` or standard error is not a terminal.
    pub fn new(quiet: bool) -> Progress {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = ProgressBar::new(0);
            b.enable_steady_tick(Duration::from_millis(200));
            b
        });
        Progress {
            bar,
            phase: Mutex::new(None),
        }
    }

    /// Reports `done` of `total` in `phase` (a solve's progress callback).
    pub fn phase(&self, phase: Phase, done: u64, total: u64) {
        let Some(b) = &self.bar else { return };
        let mut current = self.phase.lock().unwrap_or_else(|p| p.into_inner());
        if *current != Some(phase) {
            *current = Some(phase);
            b.set_style(
                ProgressStyle::with_template("{msg:>15} [{bar:40}] {pos}/{len} ({eta})")
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            b.set_message(format!("{phase:?}").to_lowercase());
            b.reset();
        }
        b.set_length(total);
        b.set_position(done);
    }

    /// A spinner with `message` (for work without counts).
    pub fn message(&self, message: &str) {
        let Some(b) = &self.bar else { return };
        b.set_style(
            ProgressStyle::with_template("{spinner} {elapsed} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        b.set_message(message.to_string());
    }

    /// Prints a line on standard error above the bar (or plainly without one).
    pub fn line(&self, line: &str) {
        match &self.bar {
            Some(b) => b.println(line),
            None => eprintln!("{line}"),
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
