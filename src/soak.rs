//! The soak report: how the loop of separate processes held up over a long accelerated run
//! (`launch-scripts/soak.sh`): resident memory of each node at the start (after warm-up),
//! middle and end, the controller's receive-to-publish latency per tenth of the run, the step
//! statuses, fallbacks and deadline misses, and a verdict against the targets.

use serde::Deserialize;
use std::path::Path;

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

fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// Computes the report from the memory samples and the monitor's recording.
pub fn report(rss: &[RssSample], recording: &Path) -> anyhow::Result<SoakReport> {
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
        .filter(|s| s.status.as_deref() == Some(crate::control::StepStatus::MaxTime.as_str()))
        .count();
    let last = |f: fn(&StepRecord) -> Option<u64>| steps.iter().rev().find_map(f).unwrap_or(0);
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
            rec += &format!("\n1,{k},0,0,38,60,4,3,3,38,{ms},0.5,2,{fallbacks},0,{status}");
        }
        let rec = write(&dir, "recording.csv", &rec);
        let mut rss = String::from("t_s,plant_kib,controller_kib,monitor_kib");
        for k in 0..20 {
            // The controller grows 100 KiB per sample after the warm-up: 1.8 MiB.
            rss += &format!("\n{},{},{},{}", k * 5, 9000, 20000 + 100 * k, 7000);
        }
        let rss = read_rss(&write(&dir, "rss.csv", &rss)).unwrap();
        let r = report(&rss, &rec).unwrap();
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
}
