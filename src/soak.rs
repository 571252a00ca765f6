//! The soak report: how the loop of separate processes held up over a long accelerated run
//! (`launch-scripts/soak.sh`): resident memory of each node at the start (after warm-up),
//! middle and end, the controller's receive-to-publish latency per tenth of the run, the step
//! statuses, fallbacks and deadline misses, and a verdict against the targets; beside them,
//! the steps that went wrong and the stops of the machine seen over the same run
//! ([`watch_stalls`]), so that a miss of the host is told from a miss of the controller.

use crate::control::StepStatus;
use serde::Deserialize;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// One sample of the nodes' resident memory, as `soak.sh` writes it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct RssSample {
    /// Seconds since the start of the run.
    pub t_s: f64,
    /// Resident memory of the plant node, KiB.
    pub plant_kib: u64,
    /// Resident memory of the controller node, KiB.
    pub controller_kib: u64,
    /// Resident memory of the monitor, KiB.
    pub monitor_kib: u64,
}

#[derive(Debug, Deserialize)]
struct StepRecord {
    t_wall_s: f64,
    step_ms: Option<f64>,
    fallbacks: Option<u64>,
    deadline_misses: Option<u64>,
    status: Option<String>,
}

/// Resident memory of one node, KiB.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NodeMemory {
    /// The node.
    pub node: &'static str,
    /// At the end of the warm-up (the first tenth of the run).
    pub start_kib: u64,
    /// In the middle.
    pub middle_kib: u64,
    /// At the end.
    pub end_kib: u64,
    /// Largest after the warm-up minus the value at its end.
    pub growth_kib: i64,
}

/// A stop of the machine: a thread that sleeps 1 ms woke up `gap_ms` after its last wake-up.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
pub struct Stall {
    /// Seconds since the watcher started.
    pub t_s: f64,
    /// Time between the two wake-ups, ms.
    pub gap_ms: f64,
}

/// A step after the warm-up that went wrong: not answered, or answered with a status other than
/// `converged`, `max_iterations` and `max_time`, or late (the deadline-miss count rose).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StepEvent {
    /// The sample's time of validity, s after the recording's first.
    pub t_wall_s: f64,
    /// Its status (`-` when it was not answered), with `late` when it missed its deadline.
    pub what: String,
}

/// Watches for stops of the whole machine (a virtual machine paused by its host, a stall of the
/// kernel) while a soak runs: a thread sleeps 1 ms at a time on the monotonic clock, and every
/// gap between two wake-ups of at least `min_gap` is appended to `out` as a CSV row (`t_s,
/// gap_ms`), flushed as it is found, until `duration` has passed (`None`: until the process is
/// stopped). Such a stop delays every process, the controller too; no controller setting can
/// keep a deadline through it.
pub fn watch_stalls(
    out: &Path,
    min_gap: Duration,
    duration: Option<Duration>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut file = std::fs::File::create(out)
        .with_context(|| format!("creating the stall record {}", out.display()))?;
    writeln!(file, "t_s,gap_ms")?;
    let start = Instant::now();
    let mut last = start;
    while duration.is_none_or(|d| last - start < d) {
        std::thread::sleep(Duration::from_millis(1));
        let now = Instant::now();
        let gap = now - last;
        if gap >= min_gap {
            writeln!(
                file,
                "{:.3},{:.1}",
                (last - start).as_secs_f64(),
                gap.as_secs_f64() * 1e3
            )?;
        }
        last = now;
    }
    Ok(())
}

/// Reads the stops [`watch_stalls`] wrote (none is a result: a machine that never stopped).
pub fn read_stalls(path: &Path) -> anyhow::Result<Vec<Stall>> {
    crate::records::read_possibly_empty(path, "the stall record")
}

/// Latency of one tenth of the run, ms.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TenthLatency {
    /// Steps in the tenth.
    pub steps: usize,
    /// Median, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Largest, ms.
    pub max_ms: f64,
}

/// What a soak measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SoakReport {
    /// Control steps recorded.
    pub steps: usize,
    /// Steps per status.
    pub statuses: std::collections::BTreeMap<String, usize>,
    /// Steps that ended at the time cap after the warm-up.
    pub max_time_after_warm_up: usize,
    /// Fallbacks over the run (the controller's own count at the last step).
    pub fallbacks: u64,
    /// Deadline misses over the run.
    pub deadline_misses: u64,
    /// Memory of each node.
    pub memory: Vec<NodeMemory>,
    /// Latency per tenth.
    pub tenths: Vec<TenthLatency>,
    /// The steps after the warm-up that went wrong.
    pub events: Vec<StepEvent>,
    /// The stops of the machine over the run, when they were watched.
    pub stalls: Option<Vec<Stall>>,
}

/// The targets of a soak, and whether the report meets them.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// One line per target: what, and whether it was met.
    pub lines: Vec<(String, bool)>,
}

impl Verdict {
    /// Whether every target was met.
    pub fn passed(&self) -> bool {
        self.lines.iter().all(|(_, ok)| *ok)
    }
}

/// Events and stops listed by time in the report; the rest are counted.
const MAX_LISTED: usize = 20;

/// `head: a, b, c …` with the first [`MAX_LISTED`] of `total` items, as a paragraph.
fn listed(head: &str, items: impl Iterator<Item = String>, total: usize) -> String {
    let shown: Vec<String> = items.take(MAX_LISTED).collect();
    let more = if total > MAX_LISTED { " …" } else { "" };
    if shown.is_empty() {
        format!("{head}{more}\n\n")
    } else {
        format!("{head}: {}{more}\n\n", shown.join(", "))
    }
}

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Computes the report from the memory samples, the monitor's recording and, when they were
/// watched, the machine's stops.
pub fn report(
    rss: &[RssSample],
    recording: &Path,
    stalls: Option<Vec<Stall>>,
) -> anyhow::Result<SoakReport> {
    let steps: Vec<StepRecord> = crate::records::read(recording, "the recording")?;
    anyhow::ensure!(
        rss.len() >= 3,
        "too few memory samples ({}) for a report",
        rss.len()
    );
    let mut statuses = std::collections::BTreeMap::new();
    for s in &steps {
        *statuses
            .entry(s.status.clone().unwrap_or_else(|| "-".into()))
            .or_insert(0) += 1;
    }
    let n = steps.len();
    let warm_up = n / 10;
    let max_time_after_warm_up = steps[warm_up..]
        .iter()
        .filter(|s| s.status.as_deref() == Some(StepStatus::MaxTime.as_str()))
        .count();
    let last = |f: fn(&StepRecord) -> Option<u64>| steps.iter().rev().find_map(f).unwrap_or(0);
    let mut misses = steps[..warm_up]
        .iter()
        .rev()
        .find_map(|s| s.deadline_misses)
        .unwrap_or(0);
    let mut events = Vec::new();
    for s in &steps[warm_up..] {
        let status = s.status.as_deref().unwrap_or("-");
        let late = s.deadline_misses.is_some_and(|m| m > misses);
        misses = s.deadline_misses.unwrap_or(misses);
        let nominal = [
            StepStatus::Converged,
            StepStatus::MaxIterations,
            StepStatus::MaxTime,
        ]
        .iter()
        .any(|n| n.as_str() == status);
        if !nominal || late {
            events.push(StepEvent {
                t_wall_s: s.t_wall_s,
                what: if late {
                    format!("{status}, late")
                } else {
                    status.to_string()
                },
            });
        }
    }
    let tenths = (0..10)
        .map(|k| {
            let part = &steps[k * n / 10..(k + 1) * n / 10];
            let mut ms: Vec<f64> = part.iter().filter_map(|s| s.step_ms).collect();
            ms.sort_by(f64::total_cmp);
            TenthLatency {
                steps: ms.len(),
                p50_ms: quantile(&ms, 0.5),
                p99_ms: quantile(&ms, 0.99),
                max_ms: ms.last().copied().unwrap_or(f64::NAN),
            }
        })
        .collect();
    let t_end = rss.last().map_or(0.0, |s| s.t_s);
    let after: Vec<&RssSample> = rss.iter().filter(|s| s.t_s >= 0.1 * t_end).collect();
    let at = |frac: f64| {
        after
            .iter()
            .min_by(|a, b| {
                (a.t_s - frac * t_end)
                    .abs()
                    .total_cmp(&(b.t_s - frac * t_end).abs())
            })
            .copied()
            .copied()
            .unwrap_or(rss[0])
    };
    let memory = [
        (
            "plant",
            (|s: &RssSample| s.plant_kib) as fn(&RssSample) -> u64,
        ),
        ("controller", |s: &RssSample| s.controller_kib),
        ("monitor", |s: &RssSample| s.monitor_kib),
    ]
    .into_iter()
    .map(|(node, f)| {
        let start = f(&at(0.1));
        let peak = after.iter().map(|s| f(s)).max().unwrap_or(start);
        NodeMemory {
            node,
            start_kib: start,
            middle_kib: f(&at(0.5)),
            end_kib: f(&at(1.0)),
            growth_kib: peak as i64 - start as i64,
        }
    })
    .collect();
    Ok(SoakReport {
        steps: n,
        statuses,
        max_time_after_warm_up,
        fallbacks: last(|s| s.fallbacks),
        deadline_misses: last(|s| s.deadline_misses),
        memory,
        tenths,
        events,
        stalls,
    })
}

/// Reads the memory samples `soak.sh` wrote.
pub fn read_rss(path: &Path) -> anyhow::Result<Vec<RssSample>> {
    crate::records::read(path, "the memory samples")
}

impl SoakReport {
    /// The targets of the reliability issue: no fallback and no time-out after warm-up, no
    /// deadline miss, resident memory growth at most 1 MiB per node after warm-up, and the p99
    /// latency of the last tenth within 20 % of the first tenth's (or within 0.2 ms, the
    /// scheduler's resolution at these latencies).
    pub fn verdict(&self) -> Verdict {
        let mut lines = vec![
            (
                format!("fallbacks: {}", self.fallbacks),
                self.fallbacks == 0,
            ),
            (
                format!("time-outs after warm-up: {}", self.max_time_after_warm_up),
                self.max_time_after_warm_up == 0,
            ),
            (
                format!("deadline misses: {}", self.deadline_misses),
                self.deadline_misses == 0,
            ),
        ];
        for m in &self.memory {
            lines.push((
                format!(
                    "{} memory growth after warm-up: {} KiB",
                    m.node, m.growth_kib
                ),
                m.growth_kib <= 1024,
            ));
        }
        if let (Some(first), Some(last)) = (self.tenths.first(), self.tenths.last()) {
            let ok = last.p99_ms <= (first.p99_ms * 1.2).max(first.p99_ms + 0.2);
            lines.push((
                format!(
                    "latency p99, last tenth against first: {:.2} / {:.2} ms",
                    last.p99_ms, first.p99_ms
                ),
                ok,
            ));
        }
        Verdict { lines }
    }

    /// The report as markdown tables, with the verdict.
    pub fn markdown(&self) -> String {
        let mut s = format!("{} control steps; statuses:", self.steps);
        for (k, v) in &self.statuses {
            s += &format!(" {k} {v},");
        }
        s.pop();
        s += "\n\n| node | RSS at warm-up end (KiB) | middle | end | growth after warm-up |\n|---|---|---|---|---|\n";
        for m in &self.memory {
            s += &format!(
                "| {} | {} | {} | {} | {:+} |\n",
                m.node, m.start_kib, m.middle_kib, m.end_kib, m.growth_kib
            );
        }
        s += "\n| tenth | steps | latency p50 ms | p99 ms | max ms |\n|---|---|---|---|---|\n";
        for (k, t) in self.tenths.iter().enumerate() {
            s += &format!(
                "| {} | {} | {:.2} | {:.2} | {:.2} |\n",
                k + 1,
                t.steps,
                t.p50_ms,
                t.p99_ms,
                t.max_ms
            );
        }
        s += "\n";
        if !self.events.is_empty() {
            let head = format!(
                "Steps after the warm-up that went wrong ({})",
                self.events.len()
            );
            let items = self
                .events
                .iter()
                .map(|e| format!("{:.1} s {}", e.t_wall_s, e.what));
            s += &listed(&head, items, self.events.len());
        }
        if let Some(stalls) = &self.stalls {
            let longest = stalls.iter().map(|s| s.gap_ms).fold(0.0, f64::max);
            let head = format!(
                "Stops of the machine (a thread sleeping 1 ms woke late; s since the watcher's start, \
                 shortly before the recording's first sample): {}, longest {longest:.1} ms",
                stalls.len()
            );
            let items = stalls
                .iter()
                .map(|st| format!("{:.1} s {:.0} ms", st.t_s, st.gap_ms));
            s += &listed(&head, items, stalls.len());
        }
        for (line, ok) in self.verdict().lines {
            s += &format!("- {} {line}\n", if ok { "met:" } else { "NOT MET:" });
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn a_soak_report_finds_growth_tails_and_fallbacks() {
        let dir = std::env::temp_dir().join(format!("appj-soak-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let header = crate::node::monitor::CSV_HEADER;
        let mut rec = String::from(header);
        for k in 0..200 {
            // Latency 1 ms, then 3 ms in the last tenth; a fallback at step 150.
            let ms = if k >= 180 { 3.0 } else { 1.0 };
            let fallbacks = u64::from(k >= 150);
            let status = if k == 150 { "fallback" } else { "converged" };
            rec += &format!(
                "\n1,{k},{t},{t},38,60,4,3,3,38,{ms},0.5,2,{fallbacks},0,{status},,,",
                t = 0.5 * f64::from(k)
            );
        }
        let rec = write(&dir, "recording.csv", &rec);
        let mut rss = String::from("t_s,plant_kib,controller_kib,monitor_kib");
        for k in 0..20 {
            // The controller grows 100 KiB per sample after the warm-up: 1.8 MiB.
            rss += &format!("\n{},{},{},{}", k * 5, 9000, 20000 + 100 * k, 7000);
        }
        let rss = read_rss(&write(&dir, "rss.csv", &rss)).unwrap();
        let r = report(&rss, &rec, None).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!((r.steps, r.fallbacks, r.statuses["fallback"]), (200, 1, 1));
        assert_eq!(r.memory[0].growth_kib, 0);
        assert!(r.memory[1].growth_kib >= 1700, "{:?}", r.memory[1]);
        assert_eq!((r.tenths[0].p99_ms, r.tenths[9].p99_ms), (1.0, 3.0));
        let v = r.verdict();
        let failed: Vec<&str> = v
            .lines
            .iter()
            .filter(|(_, ok)| !ok)
            .map(|(l, _)| l.as_str())
            .collect();
        assert_eq!(failed.len(), 3, "{failed:?}");
        assert!(!v.passed());
        assert!(r.markdown().contains("NOT MET: controller memory growth"));
    }

    #[test]
    fn the_report_lists_what_went_wrong_and_the_machine_s_stops() {
        let dir = std::env::temp_dir().join(format!("appj-soak-events-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut rec = String::from(crate::node::monitor::CSV_HEADER);
        for k in 0..100u32 {
            let t = 0.5 * f64::from(k);
            let misses = u64::from(k >= 70);
            let row = match k {
                // In the warm-up: not listed.
                3 => format!("1,{k},{t},{t},38,60,4,3,3,38,0.1,0,0,0,0,waiting,,,"),
                40 => format!("1,{k},{t},{t},38,60,4,3,3,38,0.5,0,0,0,0,stale,,,"),
                55 => format!("1,{k},{t},{t},38,60,4,,,,,,,,,,,,"),
                _ => format!("1,{k},{t},{t},38,60,4,3,3,38,1.0,0.8,1,0,{misses},max_iterations,,,"),
            };
            rec += &format!("\n{row}");
        }
        let rec = write(&dir, "recording.csv", &rec);
        let rss = "t_s,plant_kib,controller_kib,monitor_kib\n0,1,1,1\n5,1,1,1\n10,1,1,1";
        let rss = read_rss(&write(&dir, "rss.csv", rss)).unwrap();
        let stalls = write(&dir, "stalls.csv", "t_s,gap_ms\n21.5,41.0\n");
        let stalls = read_stalls(&stalls).unwrap();
        let r = report(&rss, &rec, Some(stalls)).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let events: Vec<(f64, &str)> = r
            .events
            .iter()
            .map(|e| (e.t_wall_s, e.what.as_str()))
            .collect();
        assert_eq!(
            events,
            [(20.0, "stale"), (27.5, "-"), (35.0, "max_iterations, late")]
        );
        let md = r.markdown();
        assert!(
            md.contains("went wrong (3): 20.0 s stale, 27.5 s -, 35.0 s max_iterations, late"),
            "{md}"
        );
        assert!(
            md.contains("Stops of the machine")
                && md.contains(": 1, longest 41.0 ms: 21.5 s 41 ms"),
            "{md}"
        );
    }

    #[test]
    fn the_stall_watcher_records_gaps_at_least_as_long_as_asked() {
        let dir = std::env::temp_dir().join(format!("appj-stalls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let every = dir.join("every.csv");
        watch_stalls(&every, Duration::ZERO, Some(Duration::from_millis(30))).unwrap();
        let rows = read_stalls(&every).unwrap();
        // Every wake-up is a gap of at least the 1 ms slept.
        assert!(!rows.is_empty() && rows.len() <= 31, "{}", rows.len());
        assert!(rows.iter().all(|r| r.gap_ms >= 1.0), "{rows:?}");
        assert!(rows.windows(2).all(|w| w[0].t_s < w[1].t_s));
        let none = dir.join("none.csv");
        watch_stalls(
            &none,
            Duration::from_secs(10),
            Some(Duration::from_millis(20)),
        )
        .unwrap();
        assert!(read_stalls(&none).unwrap().is_empty());
        let missing = read_stalls(&dir.join("absent.csv")).unwrap_err();
        assert!(
            format!("{missing:#}").contains("stall record"),
            "{missing:#}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
