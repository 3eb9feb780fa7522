//! A progress line on the terminal for long commands (`zsg synth`): done/total, rate and ETA.
//! Silent when stderr is not a terminal, so logs and CI output stay clean.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Runs `work` while a thread redraws a progress line from `done` (out of `total` `unit`s).
pub fn while_counting<T>(done: &AtomicUsize, total: usize, unit: &str, work: impl FnOnce() -> T) -> T {
    if !std::io::stderr().is_terminal() || total == 0 {
        return work();
    }
    let finished = AtomicBool::new(false);
    let start = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| {
            while !finished.load(Ordering::Relaxed) {
                eprint!("\r{}", line(done.load(Ordering::Relaxed), total, unit, start.elapsed()));
                let _ = std::io::stderr().flush();
                std::thread::sleep(Duration::from_millis(250));
            }
            eprintln!("\r{}", line(done.load(Ordering::Relaxed), total, unit, start.elapsed()));
        });
        let out = work();
        finished.store(true, Ordering::Relaxed);
        out
    })
}

/// One progress line: a bar, the count, the rate and the time left at that rate.
pub(crate) fn line(done: usize, total: usize, unit: &str, elapsed: Duration) -> String {
    const WIDTH: usize = 30;
    let filled = (done * WIDTH / total.max(1)).min(WIDTH);
    let secs = elapsed.as_secs_f64();
    let rate = if secs > 0.0 { done as f64 / secs } else { 0.0 };
    let eta = if rate > 0.0 { format_secs((total.saturating_sub(done)) as f64 / rate) } else { "?".into() };
    format!("[{}{}] {done}/{total} {unit}, {rate:.1} {unit}/s, ETA {eta}   ", "#".repeat(filled), ".".repeat(WIDTH - filled))
}

fn format_secs(s: f64) -> String {
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}h {:02}m", s / 3600, s / 60 % 60)
    } else {
        format!("{}m {:02}s", s / 60, s % 60)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_quarter_done_in_ten_seconds_fills_a_quarter_of_the_bar_and_leaves_thirty_seconds() {
        let l = line(250, 1000, "scenes", Duration::from_secs(10));
        assert!(l.starts_with(&format!("[{}{}]", "#".repeat(7), ".".repeat(23))), "{l}");
        assert!(l.contains("250/1000 scenes, 25.0 scenes/s, ETA 0m 30s"), "{l}");
    }

    #[test]
    fn long_runs_count_their_time_left_in_hours_and_nothing_done_yet_has_no_eta() {
        assert!(line(1, 10_000, "scenes", Duration::from_secs(1)).contains("ETA 2h 46m"));
        assert!(line(0, 10, "scenes", Duration::ZERO).contains("ETA ?"));
    }
}
